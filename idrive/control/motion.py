"""The interlock drive's motion as the pose estimator predicts it (pure; ``idrive.control.estimator``).

The frame moves only because the slide pushes or pulls against a spike in the soil: along its axis
by ``k`` times the slide's travel (0 while the spikes slip or are out, 1 once both grip), and it
turns only about a gripping spike — which one follows from the signs of the turn and the stroke,
where it is from the slide's position. A ``Chunk`` steps the filter's mean through a run of IMU
samples and adds up on the way the couplings of the chunk's Jacobian (F = I + E, E nonzero in a
few places only) and its process noise, so that the 5 × 5 covariance is propagated once per
chunk (``propagate``), not at every sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from hal.config import RobotGeometry

N = 5
IX, IY, IPSI, IB, IK = range(N)  # x, y (m), heading (rad), gyro bias (rad/s), grip fraction k
Matrix = list[list[float]]
STILL, MOVING, FREE = 0, 1, 2  # nothing pushes the frame; the slide pushes it; no slide telemetry


class Sample(NamedTuple):
    """One IMU sample with what the slide and the spikes were doing: its rate covers the time
    since the previous sample."""

    t: float
    rate: float  # rad/s, as measured
    speed: float  # slide m/s (0 when nothing pushes)
    slide_m: float  # slide position (0 = back)
    roll: float  # rad
    pitch: float
    mode: int  # STILL, MOVING or FREE
    stroke_start: bool  # the first sample of a stroke: k unknown again


class Motion:
    """The model's geometry and noise figures (squared once: they are added up at every sample)."""

    def __init__(self, geometry: RobotGeometry, *, gyro_noise_dps_rthz: float, bias_walk_dps_rts: float,
                 still_m_per_rts: float, lateral_m_per_rtm: float, pivot_m_per_rtrad: float, free_mps: float,
                 free_turn_radius_m: float, k_walk_slip: float, k_walk_grip: float, grip_travel_m: float) -> None:
        self.spike_x0 = geometry.spike_x(0.0)
        self.spike_y = geometry.spike_lateral_m
        self.q_gyro = math.radians(gyro_noise_dps_rthz) ** 2  # rad²/s
        self.q_bias = math.radians(bias_walk_dps_rts) ** 2  # (rad/s)²/s
        self.q_still = still_m_per_rts ** 2
        self.q_lat = lateral_m_per_rtm ** 2
        self.q_pivot = pivot_m_per_rtrad ** 2
        self.q_free = free_mps ** 2
        self.q_free_turn = free_turn_radius_m ** 2
        self.k_walk_slip, self.k_walk_grip, self.grip_travel = k_walk_slip, k_walk_grip, grip_travel_m

    def pivot(self, smp: Sample, dpsi: float) -> tuple[float, float]:
        """Body coordinates of the spike the frame turns about: a contraction (slide going back)
        turning left pulls on the right spike, an expansion turning left pushes on the left one."""
        side = 1.0 if (dpsi > 0.0) == (smp.speed > 0.0) else -1.0
        return self.spike_x0 + smp.slide_m, side * self.spike_y

    def step_mean(self, s: list[float], smp: Sample, dt: float) -> None:
        """Carry a mean through one sample's interval (the head and the filter share this)."""
        if smp.stroke_start:
            s[IK] = 0.0
        if dt <= 0.0 or smp.mode == STILL:
            return
        dpsi = (smp.rate - s[IB]) * dt
        if smp.mode == MOVING:
            pm = s[IPSI] + 0.5 * dpsi
            c, sn = math.cos(pm), math.sin(pm)
            d = -s[IK] * smp.speed * dt
            bx, by = self.pivot(smp, dpsi)
            s[IX] += d * c + dpsi * (sn * bx + c * by)
            s[IY] += d * sn + dpsi * (-c * bx + sn * by)
        s[IPSI] += dpsi


def propagate(P: Matrix, acc: Chunk) -> Matrix:
    """F P Fᵀ + Q for a chunk. F = I + E with E nonzero in rows x, y (columns ψ, b, k) and at (ψ, b)
    only: by rows, then by columns, without a general 5 × 5 product."""
    ax, bx, kx = acc.fxpsi, acc.fxb, acc.fxk
    ay, by, ky = acc.fypsi, acc.fyb, acc.fyk
    mt = -acc.t_moving
    rp, rb, rk = P[IPSI], P[IB], P[IK]
    FP = [[P[IX][j] + ax * rp[j] + bx * rb[j] + kx * rk[j] for j in range(N)],
          [P[IY][j] + ay * rp[j] + by * rb[j] + ky * rk[j] for j in range(N)],
          [rp[j] + mt * rb[j] for j in range(N)],
          list(rb), list(rk)]
    out = []
    for row in FP:
        rpi, rbi, rki = row[IPSI], row[IB], row[IK]
        out.append([row[IX] + ax * rpi + bx * rbi + kx * rki, row[IY] + ay * rpi + by * rbi + ky * rki,
                    rpi + mt * rbi, rbi, rki])
    out[IX][IX] += acc.qxx
    out[IY][IY] += acc.qyy
    out[IX][IY] += acc.qxy
    out[IY][IX] += acc.qxy
    out[IPSI][IPSI] += acc.q_psi
    out[IB][IB] += acc.q_bias
    out[IK][IK] += acc.q_k
    return out


class Chunk:
    """Running sums over a chunk of samples: the Jacobian's couplings and the process noise."""

    __slots__ = ("empty", "fxb", "fxk", "fxpsi", "fyb", "fyk", "fypsi", "n_still", "q_bias", "q_k", "q_psi",
                 "qxx", "qxy", "qyy", "sum_still", "t_moving", "t_still", "travel")

    def __init__(self, travel: float = 0.0) -> None:
        self.travel = travel  # slide travel since the stroke began (k's noise depends on it)
        self.empty = True
        self.t_moving = self.fxpsi = self.fypsi = self.fxb = self.fyb = self.fxk = self.fyk = 0.0
        self.q_psi = self.q_bias = self.q_k = self.qxx = self.qyy = self.qxy = 0.0
        self.n_still = 0
        self.sum_still = self.t_still = 0.0

    def add(self, f: Motion, s: list[float], smp: Sample, dt: float) -> None:
        """Step the filter's mean through one sample and add its share of F and Q (a hot path:
        50 times a second; the squared noise figures are the model's, precomputed)."""
        self.empty = False
        self.q_bias += f.q_bias * dt
        mode = smp.mode
        if mode == STILL:
            self.n_still += 1
            self.sum_still += smp.rate
            self.t_still += dt
            q = f.q_still * dt
            self.qxx += q
            self.qyy += q
            return
        dpsi = (smp.rate - s[IB]) * dt
        pm = s[IPSI] + 0.5 * dpsi
        c, sn = math.cos(pm), math.sin(pm)
        tau = self.t_moving + 0.5 * dt  # ∂ψm/∂b = −tau
        self.q_psi += f.q_gyro * dt
        if mode == MOVING:
            speed = smp.speed
            sdt = speed * dt
            travel = sdt if sdt >= 0.0 else -sdt
            d = -s[IK] * sdt
            # the pivot: a contraction turning left pulls on the right spike (Motion.pivot, inlined)
            bx = f.spike_x0 + smp.slide_m
            by = f.spike_y if (dpsi > 0.0) == (speed > 0.0) else -f.spike_y
            rx, ry = sn * bx + c * by, -c * bx + sn * by  # J·(p − pivot) per radian
            dx, dy = d * c + dpsi * rx, d * sn + dpsi * ry
            # couplings to the chunk's start (ψ0 and b move every later step; k scales the axial part)
            self.fxpsi -= dy
            self.fypsi += dx
            self.fxb += dy * tau - dt * rx
            self.fyb -= dx * tau + dt * ry
            self.fxk -= sdt * c
            self.fyk -= sdt * sn
            self.q_k += (f.k_walk_slip if self.travel < f.grip_travel else f.k_walk_grip) * travel
            self.travel += travel
            lat = f.q_lat * travel
            piv = f.q_pivot * (dpsi if dpsi >= 0.0 else -dpsi)
            s[IX] += dx
            s[IY] += dy
            self.qxx += lat * sn * sn + piv
            self.qyy += lat * c * c + piv
            self.qxy -= lat * sn * c
        else:  # FREE: the frame may have moved any way, and turned about anything near
            q = f.q_free * dt + f.q_free_turn * abs(dpsi)
            self.qxx += q
            self.qyy += q
        s[IPSI] += dpsi
        self.t_moving += dt
