"""The daemon's own messages (beside the HAL's): what it concluded, for the bus and the record."""

from __future__ import annotations

from dataclasses import dataclass, field

from hal.messages import quick_init

TOPIC_TRANSITION = "/fsm/transition"
TOPIC_REJECTED = "/fsm/rejected"
TOPIC_POSE = "/pose"
TOPIC_ESTIMATE = "/nav/estimate"
TOPIC_POWER = "/power"
TOPIC_FAULT = "/fault"
TOPIC_STATUS = "/status"
TOPIC_STROKE = "/stroke"
TOPIC_LOG = "/log"
TOPIC_LEG = "/nav/leg"
TOPIC_POWER_STATUS = "/power/status"
TOPIC_FAULT_INJECTED = "/sim/fault"
TOPIC_RECORDER = "/recorder/state"
TOPIC_MISSION = "/mission"


@quick_init
@dataclass(frozen=True, slots=True)
class PoseRecord:
    """The robot's reference point in the local grid and its heading, from the pose estimator
    (``idrive.control.estimator``) at an IMU sample. ``valid`` False: the position is not known
    (no fix yet, or the estimate's uncertainty is past its bound)."""

    t: float
    x_m: float
    y_m: float
    z_m: float
    heading_deg: float  # unwrapped, counter-clockwise
    roll_deg: float
    pitch_deg: float
    valid: bool = True


@quick_init
@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """The pose estimator after one prism epoch: what the fix did (used, gated, invalid...), the
    filter at the fix's measurement time with its covariance, and the counts so far."""

    t: float  # when the epoch arrived
    measured_t_s: float  # when it was measured (arrival minus the configured latency)
    outcome: str  # used | gated | invalid | early | init | reset
    x_m: float
    y_m: float
    heading_deg: float
    gyro_bias_dps: float
    k: float  # the fraction of the slide's travel the frame makes along its axis
    var_x: float  # covariance of (x, y, heading): m², m·rad, rad²
    cov_xy: float
    var_y: float
    cov_x_heading: float
    cov_y_heading: float
    var_heading: float
    position_sigma_m: float  # the error ellipse's major axis
    drift_sigma_m: float  # what dead reckoning added since the last fix used (the failsafe's bound)
    heading_sigma_deg: float
    gyro_bias_sigma_dps: float
    d2: float  # Mahalanobis distance² of the innovation (nan when not computed)
    innovation_m: float
    used: int
    gated: int
    dropped: int  # no-fix epochs and epochs that never came
    resets: int


@quick_init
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
    # from the failsafe table (idrive.control.failsafe): which rule, what it did, how fast it had to be
    cause: str = ""
    action: str = ""  # warn | pause | safe_stop | estop
    onset_t: float = 0.0
    bound_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Rejected:
    t: float
    event: str
    reason: str
    source: str = ""


@quick_init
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
    soc: float = float("nan")
    autonomy_h: float = float("nan")
    autonomy_cycles: float = float("nan")
    failsafe: str = "none"  # the most severe failsafe action in force
    recorder: str = "none"  # none (no recorder) | recording | down (RecorderState)
    recorder_reason: str = ""  # why it is down
    # the pose estimator (idrive.control.estimator): how sure it is, and what the prism gave it
    position_sigma_m: float = float("nan")
    drift_sigma_m: float = float("nan")  # grown by dead reckoning since the last fix: the failsafe's bound
    heading_sigma_deg: float = float("nan")
    gyro_bias_dps: float = float("nan")
    fixes_used: int = 0
    fixes_gated: int = 0
    fixes_dropped: int = 0


@dataclass(frozen=True, slots=True)
class RecorderState:
    """The black box's state, published when it changes (``idrive.recording``): ``recording`` when
    a file is open and written (first file, and again after an outage), ``down`` while it cannot
    write (disk full, the free-space floor, a write error) and retries, ``stopped`` for good."""

    t: float
    state: str  # recording | down | stopped
    reason: str = ""
    file: str = ""  # the file being written (recording), or the one that failed (down)
    faults: int = 0  # outages since the start
    held: int = 0  # messages kept in memory while down, written to the next file
    dropped: int = 0  # messages lost since the start (queue full, or more than the hold while down)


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
    kind: str  # row | approach (the drive to a row's start) | headland_turn | advance | straight | turn
    event: str  # begin | end
    row: int = 0
    line_ox: float = 0.0
    line_oy: float = 0.0
    line_heading_deg: float = 0.0
    length_m: float = 0.0
    end_along_m: float = float("nan")  # where on its line the row is to end (begin of a row)


@quick_init
@dataclass(frozen=True, slots=True)
class PowerStatus:
    """The power monitor at 1 Hz: what is drawn, what was used, what is left (idrive.control.power)."""

    t: float
    volts: float
    amps: float
    power_w: float
    energy_wh: float  # since start
    charge_ah: float
    soc: float  # coulomb counted, corrected by the rested voltage
    rested: bool  # the pack has been at rest long enough for its voltage to tell the charge
    cycle_wh: float  # the last completed cycle
    wh_per_cycle: float  # recent mean (nan before a cycle completed)
    maneuver_wh: float  # the maneuver under way (or the last one)
    mean_power_w: float  # recent mean
    autonomy_h: float  # to the critical level at the recent mean power
    autonomy_cycles: float  # to the critical level at the recent Wh per cycle
    cycles: int


@dataclass(frozen=True, slots=True)
class FaultInjected:
    """Fault injection (sim_backends.faults) began or ended: the summary pairs it with the reaction."""

    t: float
    device: str
    kind: str
    event: str  # begin | end
    at_s: float = 0.0
    duration_s: float = -1.0  # -1: until the end of the run


@dataclass(frozen=True, slots=True)
class MissionRecord:
    """A mission the machine accepted (on ``/mission``, as it starts): its name and the whole mission
    as JSON (the mission file's model), so the record and the live view know the field's rows."""

    t: float
    name: str
    steps: int
    mission_json: str
