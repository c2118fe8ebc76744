"""Typed, timestamped messages that cross the HAL boundary.

Frozen slotted dataclasses rather than pydantic models: a simulated field day produces millions
of them, and construction cost is on the control path. Each carries ``t`` (seconds on the
injected clock) and ``device`` (the config name of the device that produced or receives it).
The recorder derives JSON Schemas from these classes, so keep fields to plain types.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, TypeVar

T = TypeVar("T")


def quick_init(cls: type[T]) -> type[T]:
    """Give a frozen slotted dataclass an ``__init__`` that fills its slots through their descriptors.

    The generated frozen ``__init__`` calls ``object.__setattr__`` once per field, which made
    building messages a tenth of a simulation's time. This one sets each slot through its member
    descriptor (what ``object.__setattr__`` ends up doing), about twice as fast, with the same
    signature, defaults and default factories. The class stays frozen: ``__setattr__`` still raises,
    equality, hashing, ``repr``, ``replace``, pickling and ``fields`` are the dataclass's own.
    """
    fs = dataclasses.fields(cls)  # type: ignore[arg-type]
    if not all(f.init and not f.kw_only for f in fs) or hasattr(cls, "__post_init__"):
        raise TypeError(f"quick_init: {cls.__name__} has fields it cannot fill positionally")
    ns: dict[str, Any] = {"_FACTORY": object()}
    params, body = [], []
    for i, f in enumerate(fs):
        if f.default is not dataclasses.MISSING:
            ns[f"_d{i}"] = f.default
            params.append(f"{f.name}=_d{i}")
        elif f.default_factory is not dataclasses.MISSING:
            ns[f"_f{i}"] = f.default_factory
            params.append(f"{f.name}=_FACTORY")
            body.append(f"    if {f.name} is _FACTORY: {f.name} = _f{i}()")
        else:
            params.append(f.name)
        ns[f"_s{i}"] = getattr(cls, f.name).__set__  # the slot's member descriptor
        body.append(f"    _s{i}(self, {f.name})")
    # built from the class's own field names only, as dataclasses builds its __init__
    exec(f"def __init__(self, {', '.join(params)}) -> None:\n" + "\n".join(body), ns)
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[method-assign]
    return cls


class SpikeMode(StrEnum):
    RETRACTED = "retracted"  # fully in: spike out of the soil
    PASSIVE = "passive"  # half out: digs in under a backward load, pulls out when dragged forward
    ACTIVE = "active"  # fully out: forced into the soil


class ToolMode(StrEnum):
    RAISED = "raised"
    LOWERED = "lowered"


@quick_init
@dataclass(frozen=True, slots=True)
class SlideTelemetry:
    t: float
    device: str
    encoder_count: int
    position_m: float  # 0 = slide at the back of the frame, stroke = at the front
    speed_mps: float
    motor_amps: float
    battery_amps: float
    battery_volts: float
    fault_flags: int = 0  # Roboteq ?FF bits
    status_flags: int = 0  # Roboteq ?FS bits
    temperature_c: float = 25.0
    command: float = 0.0  # the setpoint the controller is applying, -1..1


@quick_init
@dataclass(frozen=True, slots=True)
class ActuatorState:
    t: float
    device: str
    position_mm: float
    current_a: float
    moving: bool
    target_mm: float | None = None
    status: int = 0  # backend-specific status bits, kept for the record
    error_code: int = 0
    overcurrent: bool = False


@quick_init
@dataclass(frozen=True, slots=True)
class ImuSample:
    """Orientation in the local frame: yaw counter-clockwise from the local x axis (ENU convention).

    Drivers convert from the device's own convention (the VN-100 reports NED yaw, clockwise
    from north) so that the daemon has one convention only.
    """

    t: float
    device: str
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    rate_x: float = 0.0  # rad/s, body axes
    rate_y: float = 0.0
    rate_z: float = 0.0
    accel_x: float = 0.0  # m/s², body axes
    accel_y: float = 0.0
    accel_z: float = 0.0


@quick_init
@dataclass(frozen=True, slots=True)
class PrismFix:
    """Prism position in the total station's local grid. ``valid`` False means no fix: never reuse
    an old position as if it were fresh."""

    t: float
    device: str
    x_m: float
    y_m: float
    z_m: float
    quality: int  # 0 = no fix
    sigma_m: float
    valid: bool = True


@dataclass(frozen=True, slots=True)
class LinkState:
    t: float
    device: str
    up: bool
    reason: str = ""


@dataclass(frozen=True, slots=True)
class DeviceFault:
    """A condition the device itself reports (fault flags, error codes, watchdog trip...)."""

    t: float
    device: str
    kind: str
    detail: str = ""
    values: dict[str, float] = field(default_factory=dict)


@quick_init
@dataclass(frozen=True, slots=True)
class SlideCommand:
    t: float
    device: str
    kind: str  # drive | stop | estop | release
    value: float = 0.0  # for drive: -1..1, positive moves the slide to the front


@quick_init
@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    t: float
    device: str
    kind: str  # move | stop
    position_mm: float = 0.0
    speed_pct: float = 100.0


@quick_init
@dataclass(frozen=True, slots=True)
class RawFrame:
    """Bytes or a CAN frame as seen on the wire, so a replay can re-run the codecs."""

    t: float
    device: str
    direction: str  # rx | tx
    data: bytes
    can_id: int | None = None


@quick_init
@dataclass(frozen=True, slots=True)
class SimTruth:
    """The simulated world's ground truth, for review beside the estimate (``/sim/truth``).

    Only a simulation publishes it, and nothing in the daemon reads it (``tests/test_layers.py``
    keeps it so): the daemon must get by on what its sensors tell it, like on the field."""

    t: float
    device: str  # "sim"
    x_m: float  # the reference point in the local grid
    y_m: float
    heading_deg: float  # unwrapped, counter-clockwise
    gyro_bias_dps: float  # the yaw-rate bias the IMU applies now
    prism_x_m: float
    prism_y_m: float
    slide_m: float
    roll_deg: float
    pitch_deg: float


TOPIC_SIM_TRUTH = "/sim/truth"

Message = (
    SlideTelemetry
    | ActuatorState
    | ImuSample
    | PrismFix
    | LinkState
    | DeviceFault
    | SlideCommand
    | ActuatorCommand
    | RawFrame
)

# Topic suffix per message type: a backend publishes on "/<device>/<suffix>".
TOPIC_SUFFIX: dict[type, str] = {
    SlideTelemetry: "telemetry",
    ActuatorState: "state",
    ImuSample: "imu",
    PrismFix: "fix",
    LinkState: "link",
    DeviceFault: "fault",
    SlideCommand: "cmd",
    ActuatorCommand: "cmd",
    RawFrame: "raw",
    SimTruth: "truth",
}


_TOPICS: dict[tuple[type, str], str] = {}  # (type, device) -> topic: built once, not per message


def topic_for(msg: Message) -> str:
    key = (type(msg), msg.device)
    topic = _TOPICS.get(key)
    if topic is None:
        if len(_TOPICS) > 4096:  # devices come from the config; bounded anyway
            _TOPICS.clear()
        topic = _TOPICS[key] = f"/{msg.device}/{TOPIC_SUFFIX[type(msg)]}"
    return topic
