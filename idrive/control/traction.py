"""Spike tear-out, seen the only way the daemon can see it: the slide runs, the frame does not follow.

During a contraction with both spikes set, the frame should advance with the slide once the spikes
have dug in (a little slip first; more in soft soil). When the pull exceeds what the spikes can
hold, they are dragged through the soil instead: the encoder counts on while the fused pose stands
still. ``TractionMonitor`` compares the two over a window of slide travel, from the point where
the spikes must have bitten (``grip_within_m``), and reports a tear-out once per stroke.

Pure: fed slide positions and poses with their times, it returns a failsafe ``Report``; the
failsafe table (``spike_tearout``: retry) and the stroke sequence (re-set the spikes on fresh
soil, continue with a shorter stroke; after ``max_retries``, pause) decide what is done.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from idrive.control.failsafe import Report
from idrive.control.records import PoseRecord


@dataclass(frozen=True, slots=True)
class TractionLimits:
    window_m: float = 0.15  # slide travel over which the frame's follow is judged
    min_follow: float = 0.3  # frame advance / slide travel below this: the spikes are not holding
    grip_within_m: float = 0.45  # slide travel the spikes may slip while they dig in


class TractionMonitor:
    def __init__(self, limits: TractionLimits | None = None) -> None:
        self.limits = limits or TractionLimits()
        self.active = False
        self.reported = False
        self._slide0 = 0.0
        self._slide = 0.0
        self._origin: tuple[float, float] | None = None
        self._axis = (1.0, 0.0)
        self._pairs: deque[tuple[float, float]] = deque()  # (slide travel, frame advance)

    def start(self, slide_m: float, pose: PoseRecord | None) -> None:
        """A contraction with both spikes set begins with the slide at ``slide_m``."""
        self.active, self.reported = True, False
        self._slide0 = self._slide = slide_m
        self._pairs.clear()
        self._origin = None
        if pose is not None and pose.valid:
            self._set_origin(pose)

    def stop(self) -> None:
        self.active = False
        self._pairs.clear()

    def _set_origin(self, pose: PoseRecord) -> None:
        self._origin = (pose.x_m, pose.y_m)
        h = math.radians(pose.heading_deg)
        self._axis = (math.cos(h), math.sin(h))

    def on_slide(self, position_m: float) -> None:
        self._slide = position_m

    def on_pose(self, pose: PoseRecord) -> Report | None:
        """A fused pose: the frame's advance against the slide's travel. A report on a tear-out."""
        if not self.active or self.reported or not pose.valid:
            return None
        if self._origin is None:
            self._set_origin(pose)
        assert self._origin is not None
        travel = abs(self._slide0 - self._slide)
        advance = (pose.x_m - self._origin[0]) * self._axis[0] + (pose.y_m - self._origin[1]) * self._axis[1]
        pairs = self._pairs
        pairs.append((travel, advance))
        lim = self.limits
        while len(pairs) > 2 and travel - pairs[1][0] >= lim.window_m:
            pairs.popleft()
        if travel < lim.grip_within_m or travel - pairs[0][0] < lim.window_m:
            return None
        span = travel - pairs[0][0]
        follow = (advance - pairs[0][1]) / span
        if follow >= lim.min_follow:
            return None
        self.reported = True
        return Report("spikes", "spike_tearout",
                      f"spikes not holding: the frame followed {follow:.0%} of the last {span:.2f} m of slide "
                      f"travel (at {travel:.2f} m into the stroke)",
                      {"follow": round(follow, 3), "travel_m": round(travel, 3), "window_m": round(span, 3)})
