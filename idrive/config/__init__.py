"""The daemon's configuration: one TOML file, validated once at start.

A bad file is reported as every error with its field path, and nothing starts. Backend settings
are validated by the backend's own model (looked up by name in the HAL registry), so a typo in
``devices.slide.settings.port`` is caught here too, not when the port is opened.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from hal.config import ACTUATOR_MAX_A, MOTOR_MAX_A, RobotGeometry, SimConfig
from hal.errors import BackendNotFound
from hal.interfaces import Device
from hal.registry import backend_class, simulator_class
from idrive import ROOT
from idrive.config.base import Strict
from idrive.config.fleet import FleetConfig
from idrive.config.front import LiveConfig, OperatorConfig, RpcConfig
from idrive.errors import InputError, format_validation_error, read_toml

DEFAULT_CONFIG = ROOT / "configs" / "sim.toml"

# device name -> HAL kind. The names are the robot's parts; the kinds are the HAL interfaces.
DEVICES: dict[str, str] = {
    "slide": "slide",
    "spike_left": "actuator",
    "spike_right": "actuator",
    "tool": "actuator",
    "imu": "imu",
    "position": "position",
}


class DeviceConfig(Strict):
    backend: str = Field("sim", min_length=1, description="HAL backend: sim, or the device's real driver")
    settings: dict[str, Any] = Field(default_factory=dict, description="the backend's own settings (its model)")
    simulator: str | None = Field(
        None, description="run this device's real driver against the named protocol simulator"
    )

    @property
    def is_hardware(self) -> bool:
        """A real driver talking to a real device (not the ``sim`` backend, not a protocol simulator)."""
        return self.backend != "sim" and self.simulator is None


class DevicesConfig(Strict):
    """One section per part of the robot.

    A config that drives real hardware anywhere must give every device with its backend: a device left
    out would otherwise run on the simulator without a word (an IMU that always reads level, on the
    real robot). simulate_missing = true asks for that on purpose (a bench with one real part)."""

    # enforced by validate_config through unnamed(): a rule about what a file says, not about values

    slide: DeviceConfig = DeviceConfig()
    spike_left: DeviceConfig = DeviceConfig()
    spike_right: DeviceConfig = DeviceConfig()
    tool: DeviceConfig = DeviceConfig()
    imu: DeviceConfig = DeviceConfig()
    position: DeviceConfig = DeviceConfig()
    simulate_missing: bool = Field(
        False, description="with real hardware in the config: run the devices not given on the simulator")

    def hardware(self) -> list[str]:
        """The devices given on a real driver (not ``sim``, not a protocol simulator)."""
        return [n for n in DEVICES if n in self.model_fields_set and getattr(self, n).is_hardware]

    def unnamed(self) -> list[str]:
        """``devices.X`` errors for a config with real hardware that leaves a device to the simulator."""
        hardware = self.hardware()
        if not hardware or self.simulate_missing:
            return []
        why = (f"this config drives real hardware ({', '.join(f'{n}: {getattr(self, n).backend}' for n in hardware)}),"
               ' so every device must be given with its backend (backend = "sim" for one simulated on purpose, '
               "or devices.simulate_missing = true)")
        out = []
        for n in DEVICES:
            if n not in self.model_fields_set:
                out.append(f"devices.{n}: missing: {why}")
            elif "backend" not in getattr(self, n).model_fields_set:
                out.append(f"devices.{n}.backend: not given, so it would be the simulator: {why}")
        return out


class LimitsConfig(Strict):
    """What the safety logic holds the robot to. Each bound is what the hardware can do, with room."""

    stroke_end_margin_m: float = Field(0.005, ge=0, le=0.1, description="stop this far from each end")
    slow_zone_m: float = Field(0.04, gt=0, le=0.5, description="ramp the speed down over this distance")
    min_speed: float = Field(0.15, gt=0, le=1, description="slowest setpoint while approaching")
    position_tolerance_m: float = Field(0.002, gt=0, le=0.05, description="closer than this: the stroke is done")
    stroke_timeout_s: float = Field(60.0, ge=1, le=600, description="a stroke not done in this long is a fault "
                                    "(1.12 m at the paper's 0.04 m/s takes 27 s)")
    actuator_timeout_s: float = Field(20.0, ge=1, le=120, description="an actuator not in position in this long "
                                      "is a fault (100 mm at 12.5 mm/s takes 8 s)")
    motor_current_limit_a: float = Field(10.0, gt=0, le=MOTOR_MAX_A,
                                         description="slide motor amps that stop it (SDC2130: 20 A per channel)")
    actuator_current_limit_a: float = Field(2.0, gt=0, le=ACTUATOR_MAX_A, description="actuator amps that stop it")
    max_heading_cycles: int = Field(8, ge=1, le=100, description="a heading turn gives up after this many cycles")
    heading_lead_s: float = Field(0.15, ge=0, le=2, description="stop early by this much of the yaw rate")


class PowerConfig(Strict):
    base_load_a: float = Field(0.8, ge=0, le=20, description="electronics not measured by the Roboteq")
    battery_ah: float = Field(17.0, gt=0, le=1000)
    nominal_volts: float = Field(24.0, ge=10, le=30, description="the SDC2130 runs on 10-30 V")


class NavConfig(Strict):
    """Row following (see idrive.control.row)."""

    row_control: bool = Field(True, description="false: straight strokes only (to see what control does)")
    lookahead_m: float = Field(1.5, gt=0, le=50, description="aim at the line this far ahead")
    deadband_deg: float = Field(0.15, ge=0, le=10, description="smaller corrections are not worth a stroke")
    max_correction_deg: float = Field(8.0, gt=0, le=20)
    turn_efficiency: float = Field(0.85, gt=0, le=1.5, description="measured / modelled turn of a correction")
    end_overshoot_m: float = Field(0.01, ge=0, le=0.5, description="a row's last contraction travels at most what "
                                   "is left plus this (blind in a dropout, it falls short, never far past)")
    end_fresh_sigma_m: float = Field(0.005, gt=0, le=0.5, description="near a row's end, decide only when dead "
                                     "reckoning has added no more doubt than this since the last fix")
    end_wait_s: float = Field(60.0, gt=0, le=3600, description="... waiting this long for such a fix, then pause")
    start_tolerance_m: float = Field(0.05, gt=0, le=1, description="a row begins where the robot stands when it "
                                     "is within this of the row's start, along the row and across its line")
    approach_max_m: float = Field(10.0, ge=0, le=1000, description="standing farther behind a row's start on its "
                                  "line, the robot drives there first (tool raised), up to this; farther, or past "
                                  "the start, or off the line: the row is refused, the distance named (0: never "
                                  "drive to a start)")


# The failsafe table is evaluated on the supervisor's tick; its shortest stale bound is 0.2 s
# (idrive.control.failsafe.Limits.stale_min_s), so the tick must come at least that often.
TICK_MIN_HZ = 5.0
SUN_PATH_MAX = 107  # bytes of a unix socket path (sun_path is 108, with the NUL)


def _directory_or_creatable(path: str) -> str:
    """``path`` is a directory, or the nearest part of it that exists is one (so it can be created).

    Not a permission check: that needs the daemon's user (``config check --strict`` and ``idrive run``
    try it)."""
    if not path.strip() or "\0" in path:
        raise ValueError("give a directory path, leave the key out for the default, or \"\" for none")
    p = Path(path)
    if os.path.lexists(p) and not os.path.isdir(p):
        raise ValueError(f"{path} exists and is not a directory")
    for parent in p.parents:
        if os.path.lexists(parent):
            if not os.path.isdir(parent):
                raise ValueError(f"cannot be created: {parent} is not a directory")
            break
    return path
class EstimatorConfig(Strict):
    """The pose estimator (``idrive.control.estimator``): the sensors' noise, the gate, the bounds."""

    prism_latency_s: float = Field(0.0, ge=0, le=1, description="a fix arrives this long after it was measured")
    prism_sigma_min_m: float = Field(0.003, gt=0, le=1, description="never trust a fix more than this")
    gate_chi2: float = Field(13.8, gt=0, le=1000, description="Mahalanobis distance² beyond which a fix is not used "
                                                       "(13.8: 99.9 % of good fixes pass)")
    reset_after_gated: int = Field(10, ge=2, le=1000,
                                   description="this many gated fixes in a row: start again from them")
    gyro_noise_dps_rthz: float = Field(0.0035, ge=0, le=1, description="yaw-rate noise density (VN-100: 0.0035)")
    gyro_bias_sigma_dps: float = Field(0.02, gt=0, le=1, description="prior spread of the gyro's bias")
    gyro_bias_walk_dps_rts: float = Field(5e-5, ge=0, le=0.1, description="bias random walk, deg/s per sqrt(s)")
    initial_heading_sigma_deg: float = Field(30.0, gt=0, le=180,
                                             description="doubt of the first heading (the IMU's own yaw)")
    grip_travel_m: float = Field(0.3, ge=0, le=2, description="slide travel in which the spikes may still slip")
    lateral_m_per_rtm: float = Field(0.001, ge=0, le=0.1, description="sideways slip per sqrt(m) of slide travel")
    pivot_m_per_rtrad: float = Field(0.01, ge=0, le=1, description="doubt of the turning spike's place per sqrt(rad)")
    still_m_per_rts: float = Field(5e-5, ge=0, le=0.01, description="a standing frame settles this much per sqrt(s) "
                                   "(more doubt here makes the estimate under-confident: the NEES mean falls "
                                   "under its χ²(3) value of 3)")
    max_position_sigma_m: float = Field(0.15, gt=0, le=5, description="dead reckoning beyond this: pause")
    resume_position_sigma_m: float = Field(0.03, gt=0, le=5, description="... and resume once back under this")
    publish_hz: float = Field(50.0, ge=1, le=1000, description=(
        "/pose on the bus (and in the recording) at most this often, on a fixed grid; the filter still steps "
        "on every IMU sample and the machine steers on every one. At or above the IMU rate: every sample"))

    @model_validator(mode="after")
    def _bounds(self) -> EstimatorConfig:
        if self.resume_position_sigma_m >= self.max_position_sigma_m:
            raise ValueError(f"resume_position_sigma_m ({self.resume_position_sigma_m}) must be below "
                             f"max_position_sigma_m ({self.max_position_sigma_m})")
        return self
class TractionConfig(Strict):
    """Spike tear-out (idrive.control.traction): how it is seen and what is tried before a pause."""

    window_m: float = Field(0.15, gt=0, le=1.0, description="slide travel over which the frame's follow is judged")
    min_follow: float = Field(0.3, gt=0, lt=1, description="frame advance / slide travel below this: not holding")
    grip_within_m: float = Field(0.45, gt=0, le=2, description="slide travel the spikes may slip while they dig in")
    max_retries: int = Field(2, ge=0, le=5, description="re-sets with a shorter stroke before the mission pauses")
    retry_scale: float = Field(0.5, gt=0.1, lt=1, description="each retry's stroke, relative to the last")


class DaemonConfig(Strict):
    tick_hz: float = Field(10.0, ge=TICK_MIN_HZ, le=200,
                           description="supervisor tick: timeouts and the failsafe table are evaluated on it")
    socket: str | None = Field(None, description="JSON-RPC unix socket path (default: $RUNTIME_DIRECTORY/idrive.sock)")
    log_dir: str | None = Field(None, description="record every bus message to MCAP files here (a directory, "
                                "created if missing); unset: $STATE_DIRECTORY/recordings under systemd, else "
                                "$XDG_STATE_HOME/idrive/recordings (~/.local/state/idrive/recordings); \"\": "
                                "no recording")

    @field_validator("socket")
    @classmethod
    def _socket_path(cls, v: str | None) -> str | None:
        if v is None:
            return v
        if not v.strip() or "\0" in v:
            raise ValueError("give a socket path, or leave the key out")
        if len(os.fsencode(v)) > SUN_PATH_MAX:
            raise ValueError(f"longer than the {SUN_PATH_MAX} bytes a unix socket path may have")
        if os.path.isdir(v):
            raise ValueError(f"{v} is a directory (give the socket's file path)")
        return v

    @field_validator("log_dir")
    @classmethod
    def _log_dir(cls, v: str | None) -> str | None:
        return v if v is None or v == "" else _directory_or_creatable(v)  # "": recording off, on purpose


class GeoOrigin(Strict):
    """Where the total station's local grid sits on the earth (WGS84), for the map.

    The grid's origin (x = y = z = 0) is at ``lat``, ``lon``, ``alt``; its y axis ("grid north")
    points ``heading_deg`` clockwise from true north, so 0 means x east, y north, z up (a local
    east-north-up plane) and 90 means y east, x south. Conversion: ``idrive.recording.geo``."""

    lat: float = Field(ge=-89.0, le=89.0, description="latitude of the grid's origin, degrees north (WGS84; "
                                                      "not within a degree of a pole)")
    lon: float = Field(ge=-180.0, le=180.0, description="longitude of the grid's origin, degrees east (WGS84)")
    alt: float = Field(0.0, ge=-500.0, le=9000.0, description="ellipsoidal height of the grid's origin, m")
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0, description="bearing of the grid's +y axis, degrees "
                                                                     "clockwise from true north")


class FieldConfig(Strict):
    """``[field]`` of the daemon's config: what ties the field to the world (the rows are the mission's)."""

    geo_origin: GeoOrigin | None = Field(None, description="{lat, lon, alt, heading_deg}: geo-reference the "
                                         "local grid; then recordings and the live view carry "
                                         "/position/location (foxglove.LocationFix) and /field/rows "
                                         "(foxglove.GeoJSON) for Foxglove's Map panel")


FaultAction = Literal["warn", "pause", "safe_stop"]


class RecorderConfig(BaseModel):
    """``[recorder]`` of the daemon's config (``idrive run`` records to ``daemon.log_dir``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rotate_mb: float = Field(256.0, ge=1.0, le=100_000.0, description="start a new file at this size (MB)")
    rotate_s: float = Field(3600.0, ge=10.0, le=7 * 86400.0, description="... or at this age (s)")
    min_free_mb: float = Field(200.0, ge=0.0, le=1e7, description=(
        "free-space floor of log_dir's filesystem (MB): under it, recording stops (a fault) until "
        "the free space is back over the floor plus a tenth"))
    fsync: bool = Field(True, description="fsync each closed chunk (about once a second)")
    keep_gb: float = Field(0.0, ge=0.0, le=1e6, description=(
        "retention: delete the oldest closed recordings while all of log_dir's recordings take more "
        "than this (GB); 0 = no size limit"))
    keep_days: float = Field(0.0, ge=0.0, le=36500.0, description=(
        "retention: delete closed recordings older than this (days); 0 = no age limit"))
    fault_action: FaultAction = Field("pause", description=(
        "what the failsafe does while the recorder cannot write (failsafe cause recorder_down): "
        "warn | pause | safe_stop; default pause, because a field run must be recorded"))
    retry_s: float = Field(5.0, ge=0.01, le=600.0, description="while down: try to write again this often (s)")
    hold_mb: float = Field(32.0, ge=0.0, le=4096.0, description=(
        "while down: keep up to this much of the messages from the fault on in memory (later ones "
        "are dropped and counted), and write them to the next file when the disk is back (MB)"))
    encoding: Literal["protobuf", "json"] = Field("protobuf", description=(
        "message encoding of the recording: protobuf (binary, about 80 % of JSON's size at full rates, most "
        "of either being sensor noise; Foxglove and the mcap tools read it through the schemas in the file) "
        "or json (text, for jq); idrive log reads both. Every topic is in the encoding chosen, /log, /fault, "
        "/field/rows and the recorder's own /recorder/* included"))
    chunk_s: float = Field(1.0, ge=0.1, le=60.0, description=(
        "close (compress, write, and with fsync sync) a chunk this often (s): what a power cut can lose at "
        "most; longer chunks compress better"))
    zstd_level: int = Field(3, ge=1, le=19, description=(
        "zstd level of the chunks: higher is smaller and costs the writer thread more CPU"))
    slim: bool = Field(False, description=(
        "also write a slim copy of each closed recording beside it (NAME.slim.mcap, as `idrive log slim` "
        "writes: every event whole, high-rate topics at slim_rate_hz, raw frames left out), for the uplink; "
        "in a niced child process, after the file closes"))
    slim_rate_hz: float = Field(5.0, gt=0.0, le=1000.0, description=(
        "the slim copy's rate for high-rate topics (over twice this in the file) (Hz)"))

    @field_validator("*", mode="before")
    @classmethod
    def _finite(cls, v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"must be a finite number (got {v})")
        return v


class AppConfig(Strict):
    robot: RobotGeometry = RobotGeometry()
    devices: DevicesConfig = DevicesConfig()
    limits: LimitsConfig = LimitsConfig()
    power: PowerConfig = PowerConfig()
    nav: NavConfig = NavConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    traction: TractionConfig = TractionConfig()
    sim: SimConfig = SimConfig()
    daemon: DaemonConfig = DaemonConfig()
    rpc: RpcConfig = RpcConfig()
    recorder: RecorderConfig = RecorderConfig()
    live: LiveConfig = LiveConfig()
    operator: OperatorConfig = OperatorConfig()
    fleet: FleetConfig | None = None  # idrive.config.fleet: the robot's seat in a swarm
    field: FieldConfig = FieldConfig()

    @model_validator(mode="after")
    def _fits_the_robot(self) -> AppConfig:
        stroke = self.robot.stroke_m
        if 2 * self.limits.stroke_end_margin_m >= stroke:
            raise ValueError(f"limits.stroke_end_margin_m: two margins leave nothing of the {stroke} m stroke")
        if self.sim.start_slide_m is not None and self.sim.start_slide_m > stroke:
            raise ValueError(f"sim.start_slide_m: {self.sim.start_slide_m} m is beyond the {stroke} m stroke")
        return self


def resolve_backend(
    name: str, dev: DeviceConfig, overrides: dict[str, Any] | None = None
) -> tuple[type[Device], BaseModel]:
    """The backend class and its validated settings for one device; ``InputError`` with paths.

    ``overrides`` are what a protocol simulator returned (its endpoint), laid over the settings.
    """
    try:
        cls = backend_class(DEVICES[name], dev.backend)
    except BackendNotFound as exc:
        raise InputError("config", [f"devices.{name}.backend: {exc}"]) from None
    if dev.simulator is not None:
        try:
            simulator_class(dev.simulator)
        except BackendNotFound as exc:
            raise InputError("config", [f"devices.{name}.simulator: {exc}"]) from None
    bad = non_finite(dev.settings)
    if bad:  # whatever the backend's model says: NaN or infinity is never a setting
        raise InputError("config", [f"devices.{name}.settings.{path}: must be a finite number (got {v})"
                                    for path, v in bad])
    try:
        settings = cls.Settings.model_validate({**dev.settings, **(overrides or {})})
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        if dev.simulator is not None and overrides is None and all(e["type"] == "missing" for e in errors):
            # the simulator supplies the endpoint (port, channel...) when it starts
            return cls, cls.Settings.model_construct(**dev.settings)
        raise InputError("config", format_validation_error(exc, f"devices.{name}.settings")) from None
    return cls, settings


def non_finite(data: Any) -> list[tuple[str, float]]:
    """(dotted path, value) of every NaN or infinite float in a parsed TOML tree (iterative)."""
    out: list[tuple[str, float]] = []
    stack: list[tuple[Any, str]] = [(data, "")]
    while stack:
        node, path = stack.pop()
        if isinstance(node, float) and not math.isfinite(node):
            out.append((path, node))
        elif isinstance(node, dict):
            stack.extend((v, f"{path}.{k}" if path else str(k)) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, f"{path}.{i}" if path else str(i)) for i, v in enumerate(node))
    return sorted(out)


def validate_config(data: dict[str, Any], source: str = "config") -> AppConfig:
    try:
        cfg = AppConfig.model_validate(data)
    except ValidationError as exc:
        raise InputError(source, format_validation_error(exc)) from None
    errors: list[str] = []
    for name in DEVICES:
        try:
            resolve_backend(name, getattr(cfg.devices, name))
        except InputError as exc:
            errors += exc.errors
    errors += cfg.devices.unnamed()
    if errors:
        raise InputError(source, errors)
    return cfg


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> AppConfig:
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_toml(p)
    if not data:
        raise InputError(str(p), ["the file is empty: nothing is configured (configs/sim.toml is the all-simulated "
                                  "robot, configs/tablet.toml the real one)"])
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return validate_config(data, str(p))
