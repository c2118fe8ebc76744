"""The daemon's own messages (beside the HAL's): what it concluded, for the bus and the record."""

from __future__ import annotations

from dataclasses import dataclass, field

TOPIC_TRANSITION = "/fsm/transition"
TOPIC_REJECTED = "/fsm/rejected"
TOPIC_POSE = "/pose"
TOPIC_POWER = "/power"
TOPIC_FAULT = "/fault"
TOPIC_STATUS = "/status"
TOPIC_STROKE = "/stroke"
TOPIC_LOG = "/log"
TOPIC_LEG = "/nav/leg"


@dataclass(frozen=True, slots=True)
class PoseRecord:
    """The robot's reference point in the local grid, from the prism corrected by the IMU's attitude."""

    t: float
    x_m: float
    y_m: float
    z_m: float
    heading_deg: float  # unwrapped, counter-clockwise
    roll_deg: float
    pitch_deg: float
    valid: bool = True


@dataclass(frozen=True, slots=True)
class PowerRecord:
    t: float
    volts: float
    amps: float
    power_w: float
    energy_wh: float
    soc: float


@dataclass(frozen=True, slots=True)
class StrokeRecord:
    t_start: float
    t: float
    kind: str  # contraction | expansion
    step: int
    cycle: int
    heading_change_deg: float
    slide_start_m: float
    slide_end_m: float


@dataclass(frozen=True, slots=True)
class FaultRecord:
    t: float
    source: str
    reason: str
    state: str
    values: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Rejected:
    t: float
    event: str
    reason: str
    source: str = ""


@dataclass(frozen=True, slots=True)
class StatusRecord:
    t: float
    state: str
    phase: str
    step: int
    cycle: int
    slide_m: float
    x_m: float
    y_m: float
    heading_deg: float
    power_w: float
    energy_wh: float
    reasons: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class LogRecord:
    t: float
    level: str
    event: str
    fields: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class LegRecord:
    """A leg of a field step began or ended (rows carry their line, for cross-track figures)."""

    t: float
    step: int
    leg: int
    kind: str  # row | headland_turn | advance | straight | turn
    event: str  # begin | end
    row: int = 0
    line_ox: float = 0.0
    line_oy: float = 0.0
    line_heading_deg: float = 0.0
    length_m: float = 0.0
