"""The daemon's configuration: one TOML file, validated once at start.

A bad file is reported as every error with its field path, and nothing starts. Backend settings
are validated by the backend's own model (looked up by name in the HAL registry), so a typo in
``devices.slide.settings.port`` is caught here too, not when the port is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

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


class TractionConfig(_Strict):
    """Spike tear-out (idrive.control.traction): how it is seen and what is tried before a pause."""

    window_m: float = Field(0.15, gt=0, le=1.0, description="slide travel over which the frame's follow is judged")
    min_follow: float = Field(0.3, gt=0, lt=1, description="frame advance / slide travel below this: not holding")
    grip_within_m: float = Field(0.45, gt=0, description="slide travel the spikes may slip while they dig in")
    max_retries: int = Field(2, ge=0, le=5, description="re-sets with a shorter stroke before the mission pauses")
    retry_scale: float = Field(0.5, gt=0.1, lt=1, description="each retry's stroke, relative to the last")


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
    traction: TractionConfig = TractionConfig()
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
