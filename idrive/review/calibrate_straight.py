"""Slip and draft from straight runs: what this field's soil does to the robot (``docs/model.md`` §5, §7).

From each straight contraction (both spikes set) the recording gives the slide's travel (encoder),
the frame's advance (fused pose, while it stands still before and after the stroke) and the motor
current while the frame is pulled; from the straight expansions (spikes out), the current of the
slide alone. The chain force above the slide's own is then (I_pull - I_return) x force_per_amp_n
(the drive's constants, ``[robot.drive]``), and:

- tool raised: that force is the castors' rolling resistance, coefficient x weight;
- tool lowered: rolling resistance plus the tool's draft, (A + B S) per cm of depth (ASABE D497);
- slip = travel - advance: a spike holds ``holding_n`` at its set depth and digs deeper when the
  pull on it (half the force) is more, at ``spike_dig_rate`` per metre dragged, to where
  holding_n (d / d_a) ** m holds it. So each slipping stroke gives holding_n = (F/2) / (1 + slip
  dig / d_a) ** m, with the robot's spike geometry and the soil's exponent m held.

Each parameter gets a 95 % interval from the spread over strokes, and is refused when it is not
physical (a negative coefficient, a draft below zero). What the runs cannot tell apart is said,
with the run that would: draft and rolling resistance need a run with the tool raised as well as
one with it lowered; holding needs strokes in which the spikes slipped.
"""

from __future__ import annotations

import bisect
import math
import statistics
from dataclasses import dataclass, field
from typing import Any

from hal.config import RobotGeometry
from hal.messages import ActuatorState, SlideTelemetry
from idrive.control.records import PoseRecord, StrokeRecord
from idrive.review.fitting import t_quantile
from idrive.review.logs import pose_from_foxglove

MIN_TURN_DEG = 2.0
MIN_TRAVEL_M = 0.5  # shorter contractions (a retried or a corrected stroke) are left out
SLIP_RESOLUTION_M = 0.005  # the prism's ±4 mm, averaged over the stand-still before and after
STILL_S = (0.3, 3.0)  # the window before a stroke starts and after it ends where the frame stands still
TOOL_RAISED = "record a straight run with the tool raised"


@dataclass(frozen=True, slots=True)
class HeldSoil:
    """What the straight runs cannot tell and the fit holds: the soil's depth exponent (2 for a
    cohesionless soil, about 1 for a cohesive one) and the draft's speed factor (ASABE B / A)."""

    depth_exponent: float = 2.0
    draft_speed_per_kmh: float = 0.06


TOOL_LOWERED = "record a straight run with the tool lowered"


@dataclass
class StraightStroke:
    tool_lowered: bool
    travel_m: float
    advance_m: float
    pull_a: float
    speed_mps: float

    @property
    def slip_m(self) -> float:
        return self.travel_m - self.advance_m


@dataclass
class Estimate:
    value: float
    low: float
    high: float
    n: int
    fitted: bool = True
    note: str = ""

    def within(self, truth: float, rel: float) -> bool:
        return self.fitted and abs(self.value - truth) <= rel * abs(truth)


@dataclass
class StraightFit:
    estimates: dict[str, Estimate]
    return_a: float
    strokes: int
    warnings: list[str] = field(default_factory=list)
    per_stroke: list[dict[str, Any]] = field(default_factory=list)

    def toml(self) -> str:
        fitted = [k for k, e in self.estimates.items() if e.fitted]
        lines = ["[sim.soil]  # this field's soil, from idrive calibrate: " + (", ".join(fitted) or "nothing")
                 + " fitted"]
        for k, e in self.estimates.items():
            if e.fitted:
                lines.append(f"{k} = {e.value:.4g}  # 95 % {e.low:.4g} .. {e.high:.4g}, {e.n} strokes")
            else:
                lines.append(f"# {k}: {e.note}")
        return "\n".join(lines) + "\n"


def _pose(t: float, m: Any) -> PoseRecord | None:
    """A /pose message as the daemon published it, or as a recording decodes it (foxglove.PoseInFrame)."""
    if isinstance(m, PoseRecord):
        return m if m.valid else None
    try:
        q = pose_from_foxglove(m, t)
    except (KeyError, TypeError, ValueError):
        return None
    return q if math.isfinite(q.x_m) and math.isfinite(q.y_m) else None


def _interval(values: list[float]) -> tuple[float, float, float]:
    m = statistics.fmean(values)
    if len(values) < 2:
        return m, -math.inf, math.inf
    # Student's t at every count: a normal quantile past 10 strokes would claim 10 % more than 11 strokes show
    half = t_quantile(len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return m, m - half, m + half


def extract(messages: list[tuple[str, float, Any]], geo: RobotGeometry) -> tuple[list[StraightStroke], list[float]]:
    """The straight contractions of a recording, and the motor amps of its straight expansions."""
    slide = [m for _t, _r, m in messages if isinstance(m, SlideTelemetry)]
    poses = [q for topic, t, m in messages if topic == "/pose" and (q := _pose(t, m)) is not None]
    tool = [m for _t, _r, m in messages if isinstance(m, ActuatorState) and m.device == "tool"]
    strokes = sorted((m for _t, _r, m in messages if isinstance(m, StrokeRecord)), key=lambda s: s.t_start)
    p = geo.actuators
    mid = (p.tool_raised_mm + p.tool_lowered_mm) / 2
    out: list[StraightStroke] = []
    returns: list[float] = []
    slide_t = [m.t for m in slide]
    pose_t = [q.t for q in poses]

    def window(ts: list[float], items: list[Any], t0: float, t1: float) -> list[Any]:
        return items[bisect.bisect_left(ts, t0):bisect.bisect_right(ts, t1)]

    for st in strokes:
        if abs(st.heading_change_deg) >= MIN_TURN_DEG:
            continue
        samples = window(slide_t, slide, st.t_start, st.t)
        if len(samples) < 20:
            continue
        top = max(abs(m.speed_mps) for m in samples)
        running = [m for m in samples if abs(m.speed_mps) >= 0.9 * top]
        if st.kind == "expansion":
            returns.append(statistics.median(m.motor_amps for m in running))
            continue
        travel = st.slide_start_m - st.slide_end_m
        if st.kind != "contraction" or travel < MIN_TRAVEL_M:
            continue
        # the frame is pulled once the spikes bite: the second half of the stroke, at full speed
        late = [m for m in running if m.position_m <= st.slide_start_m - 0.5 * travel] or running
        before = window(pose_t, poses, st.t_start - STILL_S[1], st.t_start - STILL_S[0])
        after = window(pose_t, poses, st.t + STILL_S[0], st.t + STILL_S[1])
        if len(before) < 3 or len(after) < 3:
            continue
        x0, y0 = statistics.fmean(q.x_m for q in before), statistics.fmean(q.y_m for q in before)
        x1, y1 = statistics.fmean(q.x_m for q in after), statistics.fmean(q.y_m for q in after)
        h = math.atan2(statistics.fmean(math.sin(math.radians(q.heading_deg)) for q in before),
                       statistics.fmean(math.cos(math.radians(q.heading_deg)) for q in before))
        advance = (x1 - x0) * math.cos(h) + (y1 - y0) * math.sin(h)
        at = [m for m in tool if m.t <= st.t_start + 0.5 * (st.t - st.t_start)]
        lowered = bool(at) and at[-1].position_mm > mid
        out.append(StraightStroke(lowered, travel, advance, statistics.median(m.motor_amps for m in late),
                                  statistics.median(abs(m.speed_mps) for m in late)))
    return out, returns


def fit(geo: RobotGeometry, strokes: list[StraightStroke], returns: list[float],
        soil: HeldSoil | None = None) -> StraightFit:
    """Rolling resistance, draft and holding from the strokes, ``soil``'s values held."""
    soil = soil or HeldSoil()
    warnings: list[str] = []
    est: dict[str, Estimate] = {}
    if not returns or not strokes:
        raise ValueError("no straight strokes")
    i_ret = statistics.median(returns)
    k = geo.drive.force_per_amp_n
    weight = geo.weight_n
    raised = [s for s in strokes if not s.tool_lowered]
    lowered = [s for s in strokes if s.tool_lowered]

    def force(s: StraightStroke) -> float:
        return (s.pull_a - i_ret) * k

    # rolling resistance, from the raised runs
    if raised:
        m, lo, hi = _interval([force(s) / weight for s in raised])
        est["rolling_resistance"] = Estimate(m, lo, hi, len(raised))
        if m < 0 or m > 0.5:
            est["rolling_resistance"] = Estimate(m, lo, hi, len(raised), False,
                                                 f"refused: {m:.3f} is not physical (check [robot.drive])")
            warnings.append(f"rolling_resistance {m:.3f} refused: not between 0 and 0.5; the motor's no-load "
                            f"current or force_per_amp_n ({k:.0f} N/A) do not fit this robot")
    else:
        note = f"not identifiable: the castors and the tool share the lowered runs' pull: {TOOL_RAISED}"
        est["rolling_resistance"] = Estimate(math.nan, -math.inf, math.inf, 0, False, note)
        warnings.append(f"rolling_resistance, draft_n_per_cm: {note}")
    # draft, from the lowered runs less the rolling resistance
    rr = est["rolling_resistance"]
    if lowered and rr.fitted:
        speed_kmh = statistics.fmean(s.speed_mps for s in lowered) * 3.6
        per_cm = geo.tool_depth_m * 100.0 * (1.0 + soil.draft_speed_per_kmh * speed_kmh)
        vals = [(force(s) - rr.value * weight) / per_cm for s in lowered]
        m, lo, hi = _interval(vals)
        # the rolling resistance's own uncertainty carries over
        spread = (rr.high - rr.low) / 2 * weight / per_cm
        est["draft_n_per_cm"] = Estimate(m, lo - spread, hi + spread, len(lowered))
        if m < 0:
            est["draft_n_per_cm"].fitted = False
            est["draft_n_per_cm"].note = f"refused: {m:.1f} N/cm is negative"
            warnings.append(f"draft_n_per_cm {m:.1f} refused: a tool cannot push the robot")
    elif not lowered:
        est["draft_n_per_cm"] = Estimate(math.nan, -math.inf, math.inf, 0, False,
                                         f"not identifiable: no run with the tool in the soil: {TOOL_LOWERED}")
        warnings.append(f"draft_n_per_cm: {est['draft_n_per_cm'].note}")
    else:
        est["draft_n_per_cm"] = Estimate(math.nan, -math.inf, math.inf, 0, False,
                                         f"not identifiable: {TOOL_RAISED} (to take the castors' share out)")
    # holding, from the strokes in which the spikes slipped
    slipping = [s for s in strokes if s.slip_m > SLIP_RESOLUTION_M]
    if slipping:
        m_exp = soil.depth_exponent
        vals = [(force(s) / 2) / (1.0 + s.slip_m * geo.spike_dig_rate / geo.spike_depth_m) ** m_exp
                for s in slipping]
        m, lo, hi = _interval(vals)
        est["holding_n"] = Estimate(m, lo, hi, len(slipping))
        if m <= 0:
            est["holding_n"].fitted = False
            est["holding_n"].note = "refused: not positive"
    else:
        most = max((force(s) / 2 for s in strokes), default=0.0)
        note = (f"not identifiable: the spikes did not slip (they hold more than the {most:.0f} N pulled on each): "
                f"{TOOL_LOWERED if not lowered else 'record a run with the tool deeper'}")
        est["holding_n"] = Estimate(math.nan, most, math.inf, 0, False, note)
        warnings.append(f"holding_n: {note}")
    per = [{"tool": "lowered" if s.tool_lowered else "raised", "travel_m": round(s.travel_m, 4),
            "slip_m": round(s.slip_m, 4), "pull_a": round(s.pull_a, 3), "force_n": round(force(s), 1)}
           for s in strokes]
    return StraightFit(est, i_ret, len(strokes), warnings, per)
