"""Position control of the slide from the chain encoder: ramp down near the target, stop on it.

Pure: ``update(position)`` returns the setpoint to send and whether the target is reached. The
stroke ends are ``stroke_end_margin_m`` inside the mechanical ends, so the slide never hits them;
passing the target counts as reaching it (the slide may start beyond an end target).
"""

from __future__ import annotations

from dataclasses import dataclass

from idrive.config import LimitsConfig
from idrive.control.commands import SlideTo


@dataclass
class SlideController:
    limits: LimitsConfig
    stroke_m: float
    target: SlideTo | None = None
    direction: int = 0
    started_t: float = 0.0

    def start(self, cmd: SlideTo, position_m: float, t: float) -> None:
        self.target = cmd
        self.started_t = t
        self.direction = 1 if cmd.target_m >= position_m else -1

    def cancel(self) -> None:
        self.target = None
        self.direction = 0

    def where(self) -> str:
        assert self.target is not None
        m = self.limits.stroke_end_margin_m
        if self.target.target_m >= self.stroke_m - m - 1e-6:
            return "front"
        if self.target.target_m <= m + 1e-6:
            return "back"
        return "target"

    def update(self, position_m: float) -> tuple[float, str | None]:
        """(setpoint in -1..1, None) while moving; (0.0, where) on arrival."""
        assert self.target is not None
        err = self.target.target_m - position_m
        if self.direction * err <= self.limits.position_tolerance_m:
            return 0.0, self.where()
        lim = self.limits
        speed = max(lim.min_speed, min(1.0, abs(err) / lim.slow_zone_m))
        return self.direction * speed, None
