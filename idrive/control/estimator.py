"""The pose estimator: an extended Kalman filter over the interlock drive's own motion (pure).

State ``[x, y, ψ, b, k]``: the reference point in the total station's grid (m), the heading (rad,
counter-clockwise, unwrapped), the gyro's yaw-rate bias (rad/s), and ``k``, the fraction of the
slide's speed at which the frame moves along its axis (0 while the spikes slip or are out of the
soil, 1 while both grip). Everything the robot does comes from the slide pushing against the
spikes, and the model says so:

- **Prediction** at each IMU sample. While the slide moves: ``ψ' = ω − b`` from the IMU's rate,
  and the reference point moves along the frame's axis, ``−k·u̇·(cos ψ, sin ψ)`` with the slide's
  speed ``u̇``, and turns about the gripping spike, ``ψ'·J·(p − s)``: a frame turns only with one
  spike gripping (equation (1)); which one follows from the signs of the turn and the stroke (a
  contraction turning left pulls on the right spike), and where it is from the slide's position
  (``RobotGeometry.spike_x``). Noise across the axis, per metre of slide travel, and about the
  pivot, per radian turned, covers what the model does not know. While the slide stands, or no
  spike is in the soil (``spikes``: the actuators' measured positions), the frame cannot move or
  turn: the position is held and the gyro's reading *is* its bias (a zero-rate update) — that is
  how the bias is learned before a turn on the spot. Each stroke starts with ``k`` unknown (the
  spikes slip first, then grip): it is re-drawn at the start of every stroke and free over its
  first ``grip_travel_m``.
- **Correction** with each prism fix through the lever arm, ``z = p + R(ψ, θ, φ)·lever`` (the
  horizontal part; roll and pitch from the IMU, which measures them against gravity). Driving
  straight makes ψ observable through the motion (the frame moves along its axis); turning on the
  spot, through the lever arm and the pivot, both off the rotation's centre.
- **The IMU's own yaw** only seeds the heading, with ``initial_heading_sigma_deg``: it drifts with
  the bias and points to the IMU's north, not the grid's.
- **Time alignment**: a fix was measured ``prism_latency_s`` before it arrived. IMU samples are
  held for that long (and ``hold_s`` more), so the update happens at the measurement's time; the
  pose published is the filter's state carried forward through the held samples.
- **Gating**: a fix whose Mahalanobis distance² exceeds ``gate_chi2`` is not used (counted); after
  ``reset_after_gated`` gated fixes in a row the filter admits it is lost and re-initialises the
  position from the fixes, with its heading doubt widened.
- **Dropouts**: without fixes the filter dead-reckons and its covariance grows; the supervisor
  reads ``drift_sigma_m`` and pauses through the failsafe table past the configured bound.

Pure: no clock, no bus. Inputs carry their own time (``imu``, ``slide``, ``fix``), so the tests
step it through constructed trajectories.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from hal.config import RobotGeometry
from idrive.control.motion import FREE, IB, IK, IPSI, IX, IY, MOVING, STILL, Chunk, Matrix, Motion, N, Sample, propagate


@dataclass(frozen=True, slots=True)
class FilterParams:
    """The filter's noise figures and rules (``idrive.config.EstimatorConfig`` fills them in)."""

    prism_latency_s: float = 0.0
    hold_s: float = 0.25  # IMU samples kept beyond the latency: a fix may arrive that much late
    prism_sigma_min_m: float = 0.003
    gate_chi2: float = 13.8  # 99.9 % of good fixes pass (2 degrees of freedom)
    reset_after_gated: int = 10
    gyro_noise_dps_rthz: float = 0.0035  # VN-100 rate noise density
    gyro_bias_sigma_dps: float = 0.02  # prior spread of the bias
    gyro_bias_walk_dps_rts: float = 5e-5
    zero_rate_floor_dps: float = 0.002  # a standing frame is still to this much (vibration)
    zero_rate_max_dps: float = 0.5  # a larger rate with the slide still: something turned it after all
    initial_heading_sigma_deg: float = 30.0
    lever_heading_sigma_deg: float = 10.0  # above this, the lever arm's pull on ψ is noise, not information
    tilt_sigma_deg: float = 0.05  # the IMU's roll and pitch noise: the lever arm is known to this
    reset_heading_sigma_deg: float = 5.0
    grip_travel_m: float = 0.3  # the part of a stroke in which the spikes may still be slipping
    k_sigma0: float = 0.5  # k's spread at a stroke's start (slipping or gripping)
    k_walk_slip: float = 4.0  # k's variance per metre of slide travel while it may still slip
    k_walk_grip: float = 0.05  # ... and once the spikes should grip
    lateral_m_per_rtm: float = 0.001  # sideways noise per sqrt(metre of slide travel)
    pivot_m_per_rtrad: float = 0.01  # how wrong the pivot may be, per sqrt(radian turned)
    free_turn_radius_m: float = 1.0  # no slide telemetry: the pivot may be this far
    still_m_per_rts: float = 5e-5  # a standing frame settles this much per sqrt(s) (0.3 mm was too much doubt)
    still_speed_mps: float = 0.001  # a slide slower than this stands
    slide_timeout_s: float = 0.5  # no slide telemetry for this long: its speed is unknown
    free_mps: float = 0.05  # without slide telemetry the frame may move this fast in any direction
    chunk_s: float = 0.2  # held samples are folded into the covariance this much at a time


class FixResult(NamedTuple):
    """What one prism epoch did to the filter."""

    t: float  # when it arrived
    t_meas: float  # when it was measured (arrival minus latency)
    outcome: str  # used | gated | invalid | early (no heading yet) | init | reset
    d2: float  # Mahalanobis distance squared of the innovation (nan when not computed)
    innovation_m: float  # its horizontal length


def _zeros() -> Matrix:
    return [[0.0] * N for _ in range(N)]


class PoseFilter:
    """Feed ``imu``, ``slide`` and ``fix`` in time order; read ``pose()`` and the σ's."""

    def __init__(self, geometry: RobotGeometry, params: FilterParams | None = None) -> None:
        self.geo = geometry
        self.mount = geometry.prism
        self.p = params or FilterParams()
        pr = self.p
        self.motion = Motion(geometry, gyro_noise_dps_rthz=pr.gyro_noise_dps_rthz,
                             bias_walk_dps_rts=pr.gyro_bias_walk_dps_rts, still_m_per_rts=pr.still_m_per_rts,
                             lateral_m_per_rtm=pr.lateral_m_per_rtm, pivot_m_per_rtrad=pr.pivot_m_per_rtrad,
                             free_mps=pr.free_mps, free_turn_radius_m=pr.free_turn_radius_m,
                             k_walk_slip=pr.k_walk_slip, k_walk_grip=pr.k_walk_grip, grip_travel_m=pr.grip_travel_m)
        self.q_gyro = self.motion.q_gyro
        self.r_zero_floor = math.radians(pr.zero_rate_floor_dps) ** 2
        self.lever_var = math.radians(pr.lever_heading_sigma_deg) ** 2
        self.zero_max = math.radians(pr.zero_rate_max_dps)
        # the filter at time t_f
        self.s = [math.nan, math.nan, 0.0, 0.0, 0.0]
        self.P = _zeros()
        self.t_f: float | None = None
        self.heading_ok = False  # ψ seeded from the IMU
        self.position_ok = False  # x, y from a fix
        self._travel = 0.0  # slide travel since the stroke began (for k's noise)
        self._buf: deque[Sample] = deque()
        # the head: the filter carried through the held samples (mean only)
        self.head_t = -math.inf
        self.head = [math.nan, math.nan, 0.0, 0.0, 0.0]
        self.head_rate = 0.0  # ω − b of the last sample (rad/s)
        # the slide, as last reported
        self._slide_t = -math.inf
        self._slide_speed = 0.0
        self._slide_m = 0.0
        self._slide_moving = False
        self._in_soil = True  # a spike may grip (until the supervisor says the spikes are all out)
        self._last_mode = STILL
        self.roll = self.pitch = 0.0
        # counters
        self.used = self.gated = self.invalid = self.missing = self.resets = self.late = 0
        self.consecutive_gated = 0
        self._last_fix_t: float | None = None
        self._p_at_fix = (0.0, 0.0, 0.0)  # Pxx, Pyy, Pxy right after the last fix used
        self._r_at_fix = 0.0
        self._drift = math.inf
        self._intervals: deque[float] = deque(maxlen=21)
        self._early: tuple[float, float, float] | None = None  # a fix before the first IMU sample

    # ---- inputs ----------------------------------------------------------------------------------
    def slide(self, t: float, position_m: float, speed_mps: float) -> None:
        moving = abs(speed_mps) >= self.p.still_speed_mps
        self._slide_moving = moving
        self._slide_t, self._slide_speed, self._slide_m = t, speed_mps if moving else 0.0, position_m

    def imu(self, t: float, rate_z: float, roll: float, pitch: float, yaw: float) -> None:
        """One IMU sample (rad, rad/s); its rate covers the time since the previous sample."""
        if not self.heading_ok:
            self._seed_heading(t, yaw)
            self.roll, self.pitch = roll, pitch
            if self._early is not None:  # a fix came first: the frame stands at start, it is where it was
                self._init_position(*self._early)
                self._mark_fix(self._early[2])
                self._refresh_head()
                self._early = None
        if t <= self.head_t:
            return  # out of order or repeated: the time it covers is already accounted for
        if t - self._slide_t > self.p.slide_timeout_s:
            mode, speed = FREE, 0.0
        elif self._slide_moving and self._in_soil:
            mode, speed = MOVING, self._slide_speed
        else:
            mode, speed = STILL, 0.0  # nothing pushes: the slide stands, or no spike is in the soil
        if mode == STILL and abs(rate_z - self.head[IB]) > self.zero_max:
            mode = FREE  # the frame turns although nothing pushes it: pushed by hand? do not learn from it
        u = self._slide_m + self._slide_speed * max(0.0, t - self._slide_t)
        sample = Sample(t, rate_z, speed, u, roll, pitch, mode, mode == MOVING and self._last_mode != MOVING)
        self._last_mode = mode
        self.roll, self.pitch = roll, pitch
        self._buf.append(sample)
        start = self.head_t if math.isfinite(self.head_t) else t
        self.motion.step_mean(self.head, sample, t - start)
        self.head_t = t
        self.head_rate = 0.0 if mode == STILL else rate_z - self.head[IB]
        limit = t - self.p.prism_latency_s - self.p.hold_s
        if self._buf and self._buf[0].t < limit - self.p.chunk_s:
            self._advance(limit)

    def spikes(self, in_soil: bool) -> None:
        """Whether any spike is in the soil (from the actuators' measured positions): with both out
        the slide's travel moves the slide alone, and the frame stands."""
        self._in_soil = in_soil

    def fix(self, t: float, x: float, y: float, sigma_m: float, valid: bool) -> FixResult:
        """One prism epoch that arrived at ``t`` (``valid`` False: the instrument has no fix)."""
        self._count_gap(t)
        t_meas = t - self.p.prism_latency_s
        if not valid or not (math.isfinite(x) and math.isfinite(y)):
            self.invalid += 1
            return FixResult(t, t_meas, "invalid", math.nan, math.nan)
        if not self.heading_ok:
            # before the first IMU sample: no heading for the lever arm yet; the first sample uses it
            self._early = (x, y, max(sigma_m if math.isfinite(sigma_m) else 0.0, self.p.prism_sigma_min_m) ** 2)
            return FixResult(t, t_meas, "early", math.nan, math.nan)
        if self.t_f is not None and t_meas < self.t_f:
            self.late += 1  # older than the samples already folded in: used at the filter's time
        # measured after the newest IMU sample (in the same tick, or the IMU is late): used at its time
        t_use = min(max(t_meas, self.t_f if self.t_f is not None else t_meas), self.head_t)
        self._advance(t_use)
        r = max(sigma_m if math.isfinite(sigma_m) else 0.0, self.p.prism_sigma_min_m) ** 2
        if not self.position_ok:
            self._init_position(x, y, r)
            self._mark_fix(r)
            self._refresh_head()
            return FixResult(t, t_meas, "init", math.nan, 0.0)
        ox, oy = self._offset(self.s[IPSI])
        nu = (x - self.s[IX] - ox, y - self.s[IY] - oy)
        r_fix = r
        r += (self.mount.z_m * math.radians(self.p.tilt_sigma_deg)) ** 2
        if self.P[IPSI][IPSI] > self.lever_var:
            # the heading too uncertain for the lever arm's linearisation: its effect is noise
            r += (ox * ox + oy * oy) * self.P[IPSI][IPSI]
            ox = oy = 0.0
            jx = jy = 0.0
        else:
            jx, jy = -oy, ox
        d2, update = self._innovation(nu, jx, jy, r)
        if d2 > self.p.gate_chi2:
            self.gated += 1
            self.consecutive_gated += 1
            if self.consecutive_gated >= self.p.reset_after_gated:
                self._reset(x, y, r_fix)
                return FixResult(t, t_meas, "reset", d2, math.hypot(*nu))
            return FixResult(t, t_meas, "gated", d2, math.hypot(*nu))
        update()
        self._mark_fix(r_fix)
        self.used += 1
        self.consecutive_gated = 0
        self._refresh_head()
        return FixResult(t, t_meas, "used", d2, math.hypot(*nu))

    # ---- outputs ---------------------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float, float]:
        """(t, x, y, ψ) now: the filter carried through the samples it still holds."""
        return self.head_t, self.head[IX], self.head[IY], self.head[IPSI]

    @property
    def initialised(self) -> bool:
        return self.position_ok

    @property
    def position_sigma_m(self) -> float:
        """The largest horizontal standard deviation (the ellipse's major axis); inf before a fix."""
        if not self.position_ok:
            return math.inf
        a, b, c = self.P[IX][IX], self.P[IY][IY], self.P[IX][IY]
        return math.sqrt(max(0.0, 0.5 * (a + b) + math.sqrt(0.25 * (a - b) ** 2 + c * c)))

    @property
    def drift_sigma_m(self) -> float:
        """How uncertain the position has become by dead reckoning since the last fix used (the
        growth of the error ellipse's major axis, with that fix's own sigma): what the failsafe
        bounds. The heading's share through the lever arm before the first strokes is not in it —
        only driving removes that, so it must not keep the robot from driving. (Kept up to date
        where P changes: it is read at every IMU sample.)"""
        return self._drift

    def _update_drift(self) -> None:
        if not self.position_ok:
            self._drift = math.inf
            return
        P, Q = self.P, self._p_at_fix
        a, b, c = P[IX][IX] - Q[0], P[IY][IY] - Q[1], P[IX][IY] - Q[2]
        grown = max(0.0, 0.5 * (a + b) + math.sqrt(0.25 * (a - b) ** 2 + c * c))
        self._drift = math.sqrt(grown + self._r_at_fix)

    @property
    def heading_sigma_deg(self) -> float:
        return math.degrees(math.sqrt(max(0.0, self.P[IPSI][IPSI])))

    @property
    def bias_dps(self) -> float:
        return math.degrees(self.head[IB])

    @property
    def bias_sigma_dps(self) -> float:
        return math.degrees(math.sqrt(max(0.0, self.P[IB][IB])))

    @property
    def k(self) -> float:
        return self.head[IK]

    def missing_now(self, t: float) -> int:
        """Missing epochs counted so far, with the gap still open at ``t``."""
        if self._last_fix_t is None:
            return self.missing
        return self.missing + max(0, int((t - self._last_fix_t) / self.fix_period_s + 0.5) - 1)

    @property
    def fix_period_s(self) -> float:
        if not self._intervals:
            return 0.2
        return sorted(self._intervals)[len(self._intervals) // 2]

    def pose_covariance(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                       tuple[float, float, float]]:
        """The 3 × 3 covariance of (x, y, ψ) at the filter's time (m², m·rad, rad²)."""
        P = self.P
        return ((P[0][0], P[0][1], P[0][2]), (P[1][0], P[1][1], P[1][2]), (P[2][0], P[2][1], P[2][2]))

    # ---- set-up ----------------------------------------------------------------------------------
    def _seed_heading(self, t: float, yaw: float) -> None:
        self.s[IPSI] = self.head[IPSI] = yaw
        self.s[IB] = self.head[IB] = 0.0
        self.s[IK] = self.head[IK] = 0.0
        self.P = _zeros()
        self.P[IPSI][IPSI] = math.radians(self.p.initial_heading_sigma_deg) ** 2
        self.P[IB][IB] = math.radians(self.p.gyro_bias_sigma_dps) ** 2
        self.P[IK][IK] = self.p.k_sigma0 ** 2
        self.t_f = t
        self.head_t = t
        self.heading_ok = True

    def _offset(self, psi: float) -> tuple[float, float]:
        ox, oy, _ = self.mount.offset_world(psi, self.pitch, self.roll)
        return ox, oy

    def _init_position(self, x: float, y: float, r: float) -> None:
        """p = z − o(ψ): its covariance carries ψ's through the lever arm."""
        ox, oy = self._offset(self.s[IPSI])
        self.s[IX], self.s[IY] = x - ox, y - oy
        j = (-oy, ox)  # ∂o/∂ψ (horizontal)
        pp = self.P[IPSI][IPSI]
        P = self.P
        for i in (IX, IY):
            for m in range(N):
                P[i][m] = P[m][i] = 0.0
        linear = pp <= self.lever_var  # else the lever arm's heading term is noise (see fix)
        for a, ja in ((IX, j[0]), (IY, j[1])):
            P[a][IPSI] = P[IPSI][a] = -ja * pp if linear else 0.0
            for b, jb in ((IX, j[0]), (IY, j[1])):
                P[a][b] = (ja * jb * pp if linear or a == b else 0.0) + (r if a == b else 0.0)
        self.position_ok = True
        self.consecutive_gated = 0

    def _reset(self, x: float, y: float, r: float) -> None:
        """The fixes disagree with the estimate for good (the frame was pushed, or slipped away):
        start the position again from them, and doubt the heading."""
        self.resets += 1
        floor = math.radians(self.p.reset_heading_sigma_deg) ** 2
        if self.P[IPSI][IPSI] < floor:
            scale = math.sqrt(floor / self.P[IPSI][IPSI]) if self.P[IPSI][IPSI] > 0 else 0.0
            for m in range(N):
                if m != IPSI:
                    self.P[IPSI][m] *= scale
                    self.P[m][IPSI] *= scale
            self.P[IPSI][IPSI] = floor
        self._init_position(x, y, r)
        self._mark_fix(r)
        self._refresh_head()

    def _mark_fix(self, r: float) -> None:
        P = self.P
        self._p_at_fix = (P[IX][IX], P[IY][IY], P[IX][IY])
        self._r_at_fix = r
        self._update_drift()

    def _count_gap(self, t: float) -> None:
        last = self._last_fix_t
        if last is not None and t > last:
            gap = t - last
            period = self.fix_period_s
            if gap < 1.5 * period or len(self._intervals) < 3:
                self._intervals.append(gap)
            self.missing += max(0, int(gap / period + 0.5) - 1)
        self._last_fix_t = t if last is None else max(t, last)

    # ---- prediction ------------------------------------------------------------------------------
    def _advance(self, t_to: float) -> None:
        """Fold the held samples up to ``t_to`` into the filter: mean and covariance."""
        assert self.t_f is not None
        if t_to <= self.t_f:
            return
        pr = self.p
        s = self.s
        acc = Chunk(self._travel)
        t_cur = self.t_f
        while self._buf and t_cur < t_to:
            smp = self._buf[0]
            end = min(smp.t, t_to)
            dt = end - t_cur
            if smp.stroke_start and t_cur < smp.t:
                # a new stroke: fold what came before, then k starts again (slipping or gripping?)
                self._fold(acc)
                acc = Chunk(0.0)
                s[IK] = 0.0
                for m in range(N):
                    self.P[IK][m] = self.P[m][IK] = 0.0
                self.P[IK][IK] = pr.k_sigma0 ** 2
                smp = smp._replace(stroke_start=False)
                self._buf[0] = smp
            if dt > 0.0:
                acc.add(self.motion, s, smp, dt)
            t_cur = end
            if end >= smp.t:
                self._buf.popleft()
        self._fold(acc)
        self.t_f = t_cur

    def _fold(self, acc: Chunk) -> None:
        """P ← F P Fᵀ + Q for the chunk (F is the identity plus the couplings the motion made),
        then the zero-rate update of the bias from the samples in which the frame stood."""
        self._travel = acc.travel
        if acc.empty:
            return
        self.P = propagate(self.P, acc)
        self._cap_k()
        if acc.n_still:
            # ω = b + noise while the frame stands: a scalar measurement of b
            z = acc.sum_still / acc.n_still
            r = self.q_gyro / max(acc.t_still, 1e-6) + self.r_zero_floor
            self._scalar_update(IB, z - self.s[IB], r)
        self.s[IK] = min(1.2, max(0.0, self.s[IK]))
        self._update_drift()

    def _cap_k(self) -> None:
        """k is a fraction: its spread never exceeds that of "slipping or gripping, who knows"."""
        P = self.P
        cap = self.p.k_sigma0 ** 2
        if P[IK][IK] > cap:
            f = math.sqrt(cap / P[IK][IK])
            for m in range(N):
                if m != IK:
                    P[IK][m] *= f
                    P[m][IK] *= f
            P[IK][IK] = cap

    # ---- correction ------------------------------------------------------------------------------
    def _scalar_update(self, i: int, nu: float, r: float) -> None:
        P = self.P
        s_ = P[i][i] + r
        if s_ <= 0.0:
            return
        k = [P[m][i] / s_ for m in range(N)]
        for m in range(N):
            self.s[m] += k[m] * nu
        row = list(P[i])
        for a in range(N):
            for b in range(N):
                P[a][b] -= k[a] * row[b]
        self._symmetrise()

    def _innovation(self, nu: tuple[float, float], jx: float, jy: float,
                    r: float) -> tuple[float, Callable[[], None]]:
        """d² of the innovation, and the update to apply if it passes the gate.
        H = [[1, 0, jx, 0, 0], [0, 1, jy, 0, 0]] with (jx, jy) = ∂o/∂ψ = (−oy, ox)."""
        P = self.P
        ph0 = [P[m][IX] + jx * P[m][IPSI] for m in range(N)]  # (P Hᵀ)[:, 0]
        ph1 = [P[m][IY] + jy * P[m][IPSI] for m in range(N)]
        s00 = ph0[IX] + jx * ph0[IPSI] + r
        s01 = ph1[IX] + jx * ph1[IPSI]
        s11 = ph1[IY] + jy * ph1[IPSI] + r
        det = s00 * s11 - s01 * s01
        if det <= 0.0:
            return math.inf, lambda: None
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        d2 = nu[0] * (i00 * nu[0] + i01 * nu[1]) + nu[1] * (i01 * nu[0] + i11 * nu[1])

        def update() -> None:
            K = [(ph0[m] * i00 + ph1[m] * i01, ph0[m] * i01 + ph1[m] * i11) for m in range(N)]
            for m in range(N):
                self.s[m] += K[m][0] * nu[0] + K[m][1] * nu[1]
            # P ← P − K S Kᵀ = P − K (P Hᵀ)ᵀ
            for a in range(N):
                ka0, ka1 = K[a]
                row = P[a]
                for b in range(N):
                    row[b] -= ka0 * ph0[b] + ka1 * ph1[b]
            self._symmetrise()
            self.s[IK] = min(1.2, max(0.0, self.s[IK]))

        return d2, update

    def _symmetrise(self) -> None:
        P = self.P
        for a in range(N):
            if P[a][a] < 1e-12:
                P[a][a] = 1e-12
            for b in range(a + 1, N):
                v = 0.5 * (P[a][b] + P[b][a])
                P[a][b] = P[b][a] = v

    def _refresh_head(self) -> None:
        """The head again from the filter's new state, through the samples still held."""
        h = list(self.s)
        t_cur = self.t_f if self.t_f is not None else self.head_t
        for smp in self._buf:
            self.motion.step_mean(h, smp, smp.t - t_cur)
            t_cur = smp.t
        self.head = h
        if self._buf:
            last = self._buf[-1]
            self.head_rate = 0.0 if last.mode == STILL else last.rate - h[IB]
