"""The daemon's configuration: one TOML file, validated once at start.

A bad file is reported as every error with its field path, and nothing starts. Backend settings
are validated by the backend's own model (looked up by name in the HAL registry), so a typo in
``devices.slide.settings.port`` is caught here too, not when the port is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hal.config import RobotGeometry, SimConfig
from hal.errors import BackendNotFound
from hal.interfaces import Device
from hal.registry import backend_class, simulator_class
from idrive.errors import InputError, format_validation_error, read_toml

ROOT = Path(__file__).resolve().parent.parent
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


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DeviceConfig(_Strict):
    backend: str = "sim"
    settings: dict[str, Any] = Field(default_factory=dict)
    simulator: str | None = Field(
        None, description="run this device's real driver against the named protocol simulator"
    )


class DevicesConfig(_Strict):
    slide: DeviceConfig = DeviceConfig()
    spike_left: DeviceConfig = DeviceConfig()
    spike_right: DeviceConfig = DeviceConfig()
    tool: DeviceConfig = DeviceConfig()
    imu: DeviceConfig = DeviceConfig()
    position: DeviceConfig = DeviceConfig()


class LimitsConfig(_Strict):
    stroke_end_margin_m: float = Field(0.005, ge=0, le=0.1, description="stop this far from each end")
    slow_zone_m: float = Field(0.04, gt=0, description="ramp the speed down over this distance")
    min_speed: float = Field(0.15, gt=0, le=1, description="slowest setpoint while approaching")
    position_tolerance_m: float = Field(0.002, gt=0)
    stroke_timeout_s: float = Field(60.0, gt=0)
    actuator_timeout_s: float = Field(20.0, gt=0)
    motor_current_limit_a: float = Field(10.0, gt=0)
    actuator_current_limit_a: float = Field(2.0, gt=0)
    max_heading_cycles: int = Field(8, ge=1)
    heading_lead_s: float = Field(0.15, ge=0, description="stop early by this much of the yaw rate")


class PowerConfig(_Strict):
    base_load_a: float = Field(0.8, ge=0, description="electronics not measured by the Roboteq")
    battery_ah: float = Field(17.0, gt=0)
    nominal_volts: float = Field(24.0, gt=0)


class NavConfig(_Strict):
    """Row following (see idrive.control.row)."""

    row_control: bool = Field(True, description="false: straight strokes only (to see what control does)")
    lookahead_m: float = Field(1.5, gt=0, description="aim at the line this far ahead")
    deadband_deg: float = Field(0.15, ge=0, description="smaller corrections are not worth a stroke")
    max_correction_deg: float = Field(8.0, gt=0, le=20)
    turn_efficiency: float = Field(0.85, gt=0, le=1.5, description="measured / modelled turn of a correction")


class EstimatorConfig(_Strict):
    """The pose estimator (``idrive.control.estimator``): the sensors' noise, the gate, the bounds."""

    prism_latency_s: float = Field(0.0, ge=0, le=1, description="a fix arrives this long after it was measured")
    prism_sigma_min_m: float = Field(0.003, gt=0, description="never trust a fix more than this")
    gate_chi2: float = Field(13.8, gt=0, description="Mahalanobis distance² beyond which a fix is not used "
                                                       "(13.8: 99.9 % of good fixes pass)")
    reset_after_gated: int = Field(10, ge=2, description="this many gated fixes in a row: start again from them")
    gyro_noise_dps_rthz: float = Field(0.0035, ge=0, description="yaw-rate noise density (VN-100: 0.0035)")
    gyro_bias_sigma_dps: float = Field(0.02, gt=0, description="prior spread of the gyro's bias")
    gyro_bias_walk_dps_rts: float = Field(5e-5, ge=0, description="bias random walk, deg/s per sqrt(s)")
    initial_heading_sigma_deg: float = Field(30.0, gt=0, le=180,
                                             description="doubt of the first heading (the IMU's own yaw)")
    grip_travel_m: float = Field(0.3, ge=0, description="slide travel in which the spikes may still slip")
    lateral_m_per_rtm: float = Field(0.001, ge=0, description="sideways slip per sqrt(m) of slide travel")
    pivot_m_per_rtrad: float = Field(0.01, ge=0, description="doubt of the turning spike's place per sqrt(rad)")
    max_position_sigma_m: float = Field(0.15, gt=0, description="dead reckoning beyond this: pause")
    resume_position_sigma_m: float = Field(0.03, gt=0, description="... and resume once back under this")

    @model_validator(mode="after")
    def _bounds(self) -> EstimatorConfig:
        if self.resume_position_sigma_m >= self.max_position_sigma_m:
            raise ValueError(f"resume_position_sigma_m ({self.resume_position_sigma_m}) must be below "
                             f"max_position_sigma_m ({self.max_position_sigma_m})")
        return self


class DaemonConfig(_Strict):
    tick_hz: float = Field(10.0, gt=0, le=200)
    socket: str | None = None
    log_dir: str | None = None


Role = Literal["viewer", "operator", "maintainer"]
ROLE_RANK: dict[str, int] = {"none": 0, "viewer": 1, "operator": 2, "maintainer": 3}


class RpcConfig(BaseModel):
    """``[rpc]``: the socket's limits, client leases, and who may do what."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    socket_mode: int = Field(0o660, ge=0, le=0o777, description="file mode of the socket (0660: owner and group)")
    max_request_bytes: int = Field(65536, ge=1024, le=16 * 1024 * 1024, description="longest request line")
    max_clients: int = Field(16, ge=1, le=1024)
    lease_s: float = Field(2.0, ge=0.05, le=60.0, description="a motion owner must call something this often")
    max_subscriptions: int = Field(8, ge=1, le=64, description="per client")
    subscription_queue: int = Field(256, ge=8, le=100_000, description="messages buffered per subscription")
    max_write_buffer: int = Field(1 << 20, ge=4096, description="bytes queued to a client before telemetry drops")
    slow_subscriber_s: float = Field(2.0, gt=0, description="a subscriber not reading for this long is dropped")
    max_rate_hz: float = Field(200.0, gt=0, le=10_000, description="highest telemetry rate a client may ask for")
    uid_roles: dict[int, Role] = Field(default_factory=dict, description="peer uid -> role (wins over gid_roles)")
    gid_roles: dict[int, Role] = Field(default_factory=dict, description="peer gid or supplementary gid -> role")
    default_role: Role | Literal["none"] = Field("viewer", description="role of a peer matched by no mapping")
    owner_role: Role = Field("maintainer", description="role of root and of the daemon's own uid, if unmapped")

    def role_for(self, uid: int, gids: tuple[int, ...], own_uid: int) -> str:
        """uid mapping first; else the highest role among the peer's groups; else owner/default."""
        if uid in self.uid_roles:
            return self.uid_roles[uid]
        best = max((self.gid_roles[g] for g in gids if g in self.gid_roles), key=ROLE_RANK.__getitem__, default=None)
        if best is not None:
            return best
        if uid in (0, own_uid):
            return self.owner_role
        return self.default_role


class AppConfig(_Strict):
    robot: RobotGeometry = RobotGeometry()
    devices: DevicesConfig = DevicesConfig()
    limits: LimitsConfig = LimitsConfig()
    power: PowerConfig = PowerConfig()
    nav: NavConfig = NavConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    sim: SimConfig = SimConfig()
    daemon: DaemonConfig = DaemonConfig()
    rpc: RpcConfig = RpcConfig()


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
    try:
        settings = cls.Settings.model_validate({**dev.settings, **(overrides or {})})
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        if dev.simulator is not None and overrides is None and all(e["type"] == "missing" for e in errors):
            # the simulator supplies the endpoint (port, channel...) when it starts
            return cls, cls.Settings.model_construct(**dev.settings)
        raise InputError("config", format_validation_error(exc, f"devices.{name}.settings")) from None
    return cls, settings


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
    if errors:
        raise InputError(source, errors)
    return cfg


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> AppConfig:
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_toml(p)
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return validate_config(data, str(p))
