"""Following a crop row with the interlock drive's own means of steering (pure, no I/O).

The robot cannot steer while it pulls: both spikes grip and the frame translates along its axis.
So each cycle is a straight contraction, and where the heading or the cross-track error asks for
it, the contraction ends with one spike lifted: the other spike alone then turns the frame over the
last part of the stroke, by exactly the angle of equation (1) between the point where the spike
was lifted and the stroke's end (the turn is strongest there, where the spike is closest to the
frame's centre of resistance, so small corrections are precise). The controller sizes that last
part so the frame turns towards a point ``lookahead_m`` ahead on the line.

Position and heading are the pose estimator's (``idrive.control.estimator``): the heading in the
total station's grid, learned from the prism track through the filter, with the gyro's bias
estimated — never the IMU's own yaw, which drifts by degrees over a row.

A row ends at its length: once what is left is within one cycle's advance, the last contraction
is stopped closed loop on the estimated pose where the row ends (a shortened stroke), so the row
ends at ``length_m`` to within the estimate and the slide's stopping distance, not to half a cycle.
Two things keep a prism dropout from carrying the robot past the end, where dead reckoning alone
would place it (at a stroke's start the estimator cannot yet know how well the spikes grip):
the end is decided only on a fresh fix (the robot stands and waits for one, ``end_fresh_sigma_m``),
and the last contraction's slide travel is capped at what is left plus ``end_overshoot_m`` —
with the spikes gripping, the frame never advances further than the slide travels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hal.config import RobotGeometry
from idrive.control.records import PoseRecord


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass(frozen=True, slots=True)
class Line:
    """A row line in the local grid: a point and the direction of travel (degrees, CCW)."""

    ox: float
    oy: float
    heading_deg: float

    def _dn(self) -> tuple[float, float, float, float]:
        h = math.radians(self.heading_deg)
        return math.cos(h), math.sin(h), -math.sin(h), math.cos(h)

    def cross_track(self, x: float, y: float) -> float:
        """Signed distance to the line, positive to the left of the direction of travel."""
        _, _, nx, ny = self._dn()
        return nx * (x - self.ox) + ny * (y - self.oy)

    def along(self, x: float, y: float) -> float:
        dx, dy, _, _ = self._dn()
        return dx * (x - self.ox) + dy * (y - self.oy)


@dataclass(frozen=True, slots=True)
class NavGains:
    enabled: bool = True
    lookahead_m: float = 1.5
    deadband_deg: float = 0.15
    max_correction_deg: float = 8.0
    turn_efficiency: float = 0.85  # measured turn / model turn for short corrections (castor wheels)
    advance_m: float = 1.0  # first guess of one cycle's advance, before one is measured
    end_tolerance_m: float = 0.01  # a row within this of its end is done
    end_margin_m: float = 0.05  # the last cycle: when what is left is within one advance and this
    end_overshoot_m: float = 0.01  # the last contraction's slide travel: what is left plus at most this
    end_fresh_sigma_m: float = 0.005  # near the end, decide only with no more dead-reckoned doubt than this
    end_wait_s: float = 60.0  # ... waiting this long for such a fix, then pause (the operator decides)
    start_tolerance_m: float = 0.05  # a row begins where the robot stands within this of its start
    approach_max_m: float = 10.0  # ... farther behind it on its line, it drives there first, up to this


@dataclass(frozen=True, slots=True)
class Correction:
    """Lift ``lift`` ("left"/"right") at slide position ``at_m`` and finish the contraction on the other."""

    lift: str
    at_m: float
    planned_deg: float


def correction_length(geo: RobotGeometry, back_m: float, turn_deg: float) -> float:
    """Slide travel with one spike that turns the frame by ``turn_deg`` at the end of a contraction.

    Equation (1) over the stroke's last part: turn = atan(s/x_end) - atan(s/x_c).
    """
    s = geo.spike_lateral_m
    x_end = geo.x2_m + back_m
    a_end = math.atan(s / x_end)
    a_c = max(1e-6, a_end - math.radians(abs(turn_deg)))
    return s / math.tan(a_c) - x_end


@dataclass
class RowController:
    line: Line
    length_m: float
    geo: RobotGeometry
    back_m: float
    front_m: float
    gains: NavGains = field(default_factory=NavGains)
    end_along: float | None = None  # where the row ends on its line (None: length_m from where it starts)
    start_along: float | None = None
    pose: PoseRecord | None = None
    advance_m: float | None = None
    _stroke_start: PoseRecord | None = None
    _slide_start: float | None = None
    slips: list[float] = field(default_factory=list)  # slide travel lost at the last strokes' starts
    corrections: int = 0

    def on_pose(self, pose: PoseRecord) -> None:
        if not pose.valid:
            return
        self.pose = pose
        if self.start_along is None:
            self.start_along = self.line.along(pose.x_m, pose.y_m)
            if self.end_along is None:
                self.end_along = self.start_along + self.length_m

    def progress(self) -> float:
        if self.pose is None or self.start_along is None:
            return 0.0
        return self.line.along(self.pose.x_m, self.pose.y_m) - self.start_along

    def remaining(self) -> float:
        """Along the line to the row's end (negative: past it)."""
        if self.pose is None or self.end_along is None:
            return self.length_m
        return self.end_along - self.line.along(self.pose.x_m, self.pose.y_m)

    def begin_contraction(self, slide_m: float | None = None) -> None:
        self._stroke_start = self.pose
        self._slide_start = slide_m

    def end_straight_part(self, slide_m: float | None = None) -> None:
        """The straight part of a contraction ended (robot stationary): learn the advance per cycle,
        and how much of the slide's travel the spikes lost before they gripped (the soil gives)."""
        p0, p1 = self._stroke_start, self.pose
        if p0 is None or p1 is None:
            return
        dist = math.hypot(p1.x_m - p0.x_m, p1.y_m - p0.y_m)
        self.advance_m = dist if dist > 0.3 else self.advance_m
        if slide_m is not None and self._slide_start is not None:
            travel = self._slide_start - slide_m  # a contraction pulls the slide back
            if travel > 0.3 and dist > 0.3:
                self.slips = [*self.slips[-2:], max(0.0, travel - dist)]
        self._slide_start = None

    def final_goal(self) -> float | None:
        """At the start of a contraction: the distance left if this one can end the row, else None."""
        if self.pose is None or self.end_along is None:
            return None
        left = self.remaining()
        adv = self.advance_m or self.gains.advance_m
        return max(0.0, left) if left <= adv + self.gains.end_margin_m else None

    def final_travel(self, goal: float, stroke_m: float) -> float:
        """The slide travel of the row's last contraction, for ``goal`` metres left: the stroke's
        cap when the closed loop on the pose cannot see the end (a dropout). What is left, plus
        the least the spikes lost at a stroke's start lately (the frame does not move until they
        grip), plus the margin; a full stroke until a slip has been measured."""
        if not self.slips:
            return stroke_m
        return min(stroke_m, max(0.0, goal) + min(self.slips) + self.gains.end_overshoot_m)

    def plan(self) -> Correction | None:
        """At the start of a contraction: which spike to lift at the end of it, and where."""
        g = self.gains
        if not g.enabled or self.pose is None:
            return None
        e = self.line.cross_track(self.pose.x_m, self.pose.y_m)
        psi = wrap_deg(self.pose.heading_deg - self.line.heading_deg)
        adv = self.advance_m or g.advance_m
        e1 = e + adv * math.sin(math.radians(psi))
        want = -psi - math.degrees(math.atan2(e1, g.lookahead_m))
        want = max(-g.max_correction_deg, min(g.max_correction_deg, want))
        if abs(want) < g.deadband_deg:
            return None
        length = correction_length(self.geo, self.back_m, want / g.turn_efficiency)
        at = min(self.front_m - 0.2, self.back_m + length)
        self.corrections += 1
        # turning left (CCW) in a contraction needs the right spike: lift the left one
        return Correction("left" if want > 0 else "right", at, want)

    def max_cycles(self) -> int:
        """A row that takes twice the cycles it should is stuck (slipping, blocked): stop, don't wander."""
        return int(2 * self.length_m / self.gains.advance_m) + 5

    def done(self) -> bool:
        """At a cycle's end: is the row's end reached (within ``end_tolerance_m``)?"""
        return self.remaining() <= self.gains.end_tolerance_m
