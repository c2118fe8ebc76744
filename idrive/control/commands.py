"""What the state machine asks the supervisor to do. Plain data; the supervisor executes them
through the HAL facades."""

from __future__ import annotations

from dataclasses import dataclass

from hal.messages import SpikeMode, ToolMode


@dataclass(frozen=True, slots=True)
class SlideTo:
    """Drive the slide to ``target_m`` (0 = back). ``stroke`` names the primitive for the record;
    ``heading_target_deg`` (unwrapped, measured) stops it early: turn-to-heading's closed loop."""

    target_m: float
    stroke: str  # contraction | expansion | move
    heading_target_deg: float | None = None
    turn_sign: int = 0
    # stop when the fused pose has advanced ``distance[4]`` from (x0, y0) along (ux, uy)
    distance: tuple[float, float, float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class SlideHalt:
    """Controlled stop, setpoint 0."""


@dataclass(frozen=True, slots=True)
class SlideEstop:
    reason: str


@dataclass(frozen=True, slots=True)
class SlideRelease:
    """Clear the controller's own e-stop; the first command after it is an explicit stop."""


@dataclass(frozen=True, slots=True)
class SetSpike:
    side: str  # left | right
    mode: SpikeMode


@dataclass(frozen=True, slots=True)
class SetTool:
    mode: ToolMode


@dataclass(frozen=True, slots=True)
class HoldActuators:
    """Stop every actuator where it is."""


Command = SlideTo | SlideHalt | SlideEstop | SlideRelease | SetSpike | SetTool | HoldActuators
