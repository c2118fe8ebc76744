"""The daemon's configuration: one TOML file, validated once at start.

A bad file is reported as every error with its field path, and nothing starts. Backend settings
are validated by the backend's own model (looked up by name in the HAL registry), so a typo in
``devices.slide.settings.port`` is caught here too, not when the port is opened.
"""

from __future__ import annotations

import ipaddress
import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from hal.config import ACTUATOR_MAX_A, MOTOR_MAX_A, RobotGeometry, SimConfig
from hal.errors import BackendNotFound
from hal.interfaces import Device
from hal.registry import backend_class, simulator_class
from idrive import ROOT as PROJECT_ROOT
from idrive.config.fleet import FleetConfig
from idrive.config.web import WILDCARD_HOSTS, HostName, WebOrigin
from idrive.errors import InputError, format_validation_error, read_toml

ROOT = PROJECT_ROOT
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
    """Unknown keys, wrong types (``"60"`` for a number), NaN and infinity are errors (see hal.config.Strict)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class DeviceConfig(_Strict):
    backend: str = Field("sim", min_length=1, description="HAL backend: sim, or the device's real driver")
    settings: dict[str, Any] = Field(default_factory=dict, description="the backend's own settings (its model)")
    simulator: str | None = Field(
        None, description="run this device's real driver against the named protocol simulator"
    )

    @property
    def is_hardware(self) -> bool:
        """A real driver talking to a real device (not the ``sim`` backend, not a protocol simulator)."""
        return self.backend != "sim" and self.simulator is None


class DevicesConfig(_Strict):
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


class LimitsConfig(_Strict):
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


class PowerConfig(_Strict):
    base_load_a: float = Field(0.8, ge=0, le=20, description="electronics not measured by the Roboteq")
    battery_ah: float = Field(17.0, gt=0, le=1000)
    nominal_volts: float = Field(24.0, ge=10, le=30, description="the SDC2130 runs on 10-30 V")


class NavConfig(_Strict):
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
class EstimatorConfig(_Strict):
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
class TractionConfig(_Strict):
    """Spike tear-out (idrive.control.traction): how it is seen and what is tried before a pause."""

    window_m: float = Field(0.15, gt=0, le=1.0, description="slide travel over which the frame's follow is judged")
    min_follow: float = Field(0.3, gt=0, lt=1, description="frame advance / slide travel below this: not holding")
    grip_within_m: float = Field(0.45, gt=0, le=2, description="slide travel the spikes may slip while they dig in")
    max_retries: int = Field(2, ge=0, le=5, description="re-sets with a shorter stroke before the mission pauses")
    retry_scale: float = Field(0.5, gt=0.1, lt=1, description="each retry's stroke, relative to the last")


class DaemonConfig(_Strict):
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


Role = Literal["viewer", "operator", "maintainer"]
UidRole = Literal["none", "viewer", "operator", "maintainer"]  # "none": a uid held to e-stop only
ROLE_RANK: dict[str, int] = {"none": 0, "viewer": 1, "operator": 2, "maintainer": 3}
# uid/gid keys: TOML keys are strings ("1000"), so they are the one place a number is parsed from text.
Id = Annotated[int, Field(strict=False, ge=0, lt=2**32)]
_NUMERIC_KEYS: dict[str, Any] = {"propertyNames": {"pattern": "^[0-9]{1,10}$"}}


class RpcConfig(_Strict):
    """``[rpc]``: the socket's limits, client leases, and who may do what."""

    socket_mode: int = Field(0o660, ge=0, le=0o777,
                             description="file mode of the socket, in octal (0o660: owner and group); never "
                                         "world-writable, since connecting is writing")
    max_request_bytes: int = Field(65536, ge=1024, le=16 * 1024 * 1024, description="longest request line")
    max_clients: int = Field(16, ge=1, le=1024)
    lease_s: float = Field(2.0, ge=0.05, le=60.0, description="a motion owner must call something this often")
    max_subscriptions: int = Field(8, ge=1, le=64, description="per client")
    subscription_queue: int = Field(256, ge=8, le=100_000, description="messages buffered per subscription")
    max_write_buffer: int = Field(1 << 20, ge=4096, le=64 << 20,
                                  description="bytes queued to a client before telemetry drops (per client)")
    slow_subscriber_s: float = Field(2.0, ge=0.1, le=60,
                                     description="a subscriber not reading for this long is dropped")
    max_rate_hz: float = Field(200.0, gt=0, le=10_000, description="highest telemetry rate a client may ask for")
    max_batch: int = Field(100, ge=1, le=10_000, description="longest batch; a longer one is answered -32600")
    rate_hz: float = Field(200.0, gt=0, le=100_000, description="requests per second per client (a batch costs "
                                                                "its length); over it, its next line waits")
    burst: float = Field(400.0, ge=1, le=1_000_000, description="requests a client may send at once")
    none_rate_hz: float = Field(5.0, gt=0, le=1000, description="lines per second from a peer with role none")
    accept_rate_hz: float = Field(20.0, gt=0, le=100_000, description="new connections per second from one "
                                                                    "peer process")
    accept_burst: float = Field(20.0, ge=1, le=100_000, description="new connections at once from one process")
    max_clients_per_uid: int = Field(8, ge=1, le=1024, description="connections one peer uid may hold over the "
                                                                   "socket, the operator page and the live view "
                                                                   "together (an e-stop is served beyond it)")
    reserved_slots: int = Field(1, ge=0, le=64, description=(
        "slots of each surface (the socket's rpc.max_clients, operator.max_clients and the page's e-stop-only "
        "slots, live.max_clients) kept for peers whose role is operator or maintainer; at most all but one; "
        "a peer without such a role also holds at most half of the rest"))
    uid_roles: dict[Id, UidRole] = Field(
        default_factory=dict, description="peer uid -> role (wins over gid_roles); \"none\": e-stop only",
        json_schema_extra=_NUMERIC_KEYS)
    gid_roles: dict[Id, Role] = Field(default_factory=dict, description="peer gid or supplementary gid -> role",
                                      json_schema_extra=_NUMERIC_KEYS)
    default_role: Role | Literal["none"] = Field("viewer", description="role of a peer matched by no mapping")
    owner_role: Role = Field("maintainer", description="role of root and of the daemon's own uid, if unmapped")

    @field_validator("socket_mode")
    @classmethod
    def _not_world_writable(cls, v: int) -> int:
        if v & 0o002:
            raise ValueError(f"0o{v:03o} is world-writable: every local user could command the robot "
                             "(0o660: owner and group)")
        if v & 0o600 != 0o600:
            raise ValueError(f"0o{v:03o}: the owner (the daemon's user) needs read and write (0o6..)")
        return v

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


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1): reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name: it may resolve to any interface


class LiveConfig(_Strict):
    """``[live]``: the Foxglove WebSocket live view (``idrive.daemon.live``).

    Off by default, and on loopback only unless ``allow_remote`` says otherwise: the live view is
    read-only, but it shows where the robot is and what it does to anyone who can connect, and a field
    engineer should not put the control daemon's port on the farm's network by accident."""

    enabled: bool = Field(False, description="serve the live view (ws://host:port, subprotocol foxglove.websocket.v1)")
    allow_remote: bool = Field(False, description="allow a host other than loopback (anyone on that network "
                                                  "can watch the robot)")
    server_names: list[HostName] = Field(
        [], max_length=32,
        description="host names and addresses (no port, no scheme) viewers on the network connect by, e.g. "
                    "robot.farm or 192.168.1.20; localhost, 127.0.0.1, [::1] and a specific listen host are "
                    "always served; any other Host is refused (DNS rebinding)")
    allowed_origins: list[WebOrigin] = Field(
        [], max_length=32,
        description="web pages (scheme://host[:port]) allowed to watch besides this server's own, e.g. "
                    "https://app.foxglove.dev; clients that send no Origin and desktop viewers (file://) "
                    "are always admitted, any other browser page is refused")
    host: str = Field("127.0.0.1", min_length=1, max_length=253,
                      description="address to listen on; loopback (127.0.0.1, ::1, localhost) unless allow_remote")
    port: int = Field(8765, ge=1, le=65535, description="TCP port (Foxglove's default is 8765)")
    max_rate_hz: float = Field(20.0, gt=0, le=1000, description="most messages per second sent per channel "
                                                                "and client (a display needs no more)")
    max_clients: int = Field(4, ge=1, le=64, description="clients at once; more are told so and closed")
    queue: int = Field(256, ge=8, le=100_000, description="messages buffered per client; when full, new ones "
                                                          "are dropped and counted")
    max_write_buffer: int = Field(1 << 20, ge=4096, le=64 << 20, description="bytes unsent to a client past "
                                                                            "which its messages are dropped")

    @field_validator("host")
    @classmethod
    def _loopback_unless_allowed(cls, v: str, info: ValidationInfo) -> str:
        if not is_loopback(v) and not info.data.get("allow_remote", False):
            raise ValueError(f"{v!r} is not a loopback address: the live view would be open to the network; "
                             "use 127.0.0.1, or set live.allow_remote = true on purpose")
        if v in WILDCARD_HOSTS and info.data.get("server_names") == []:
            raise ValueError(f"{v!r} listens on every interface, but live.server_names is empty: a viewer "
                             "on the network would be refused (its Host is not a name this server serves); "
                             "list the names and addresses it connects by")
        return v


class GeoOrigin(_Strict):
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


class FieldConfig(_Strict):
    """``[field]`` of the daemon's config: what ties the field to the world (the rows are the mission's)."""

    geo_origin: GeoOrigin | None = Field(None, description="{lat, lon, alt, heading_deg}: geo-reference the "
                                         "local grid; then recordings and the live view carry "
                                         "/position/location (foxglove.LocationFix) and /field/rows "
                                         "(foxglove.GeoJSON) for Foxglove's Map panel")


class OperatorConfig(_Strict):
    """``[operator]``: the operator page, the touch-screen console served by the daemon (``idrive.daemon.operator``).

    Off by default, and on loopback only unless a token is set: the page starts missions, so a browser
    elsewhere on the farm's network must prove it may (``?token=`` once; the page keeps it). On
    loopback a browser's role is its user's, looked up as the unix socket's is (``rpc.uid_roles``,
    ``gid_roles``); with the token it is at least ``token_role``. Without either, only the e-stop."""

    enabled: bool = Field(False, description="serve the operator page (http://host:port/)")
    token: SecretStr | None = Field(None, description="a shared secret (≥ 16 characters) that lets a browser "
                                                      "from the network in; required for a non-loopback host")
    token_role: Role = Field("operator", description="role of a browser that presents the token")
    server_names: list[HostName] = Field(
        [], max_length=32,
        description="host names and addresses (no port, no scheme) browsers on the network open the page by, "
                    "e.g. robot.farm or 192.168.1.20; localhost, 127.0.0.1, [::1] and a specific listen host are "
                    "always served; any other Host is refused, token or not (DNS rebinding)")
    host: str = Field("127.0.0.1", min_length=1, max_length=253,
                      description="address to listen on; loopback (127.0.0.1, ::1, localhost) unless a token is set")
    port: int = Field(8766, ge=1, le=65535, description="TCP port of the page and its WebSocket (/rpc)")
    max_clients: int = Field(4, ge=1, le=64, description="browsers at once; a few more are held to the e-stop")
    missions_dir: str | None = Field(None, max_length=4096, description="mission files the page (and "
                                     "mission.list) offers; default: configs/missions of this installation")

    @field_validator("token")
    @classmethod
    def _long_enough(cls, v: SecretStr | None) -> SecretStr | None:
        if v is not None and len(v.get_secret_value()) < 16:
            raise ValueError("at least 16 characters: a token is all that keeps the farm's network from the robot")
        return v

    @field_validator("host")
    @classmethod
    def _loopback_unless_token(cls, v: str, info: ValidationInfo) -> str:
        if not is_loopback(v) and info.data.get("token") is None:
            raise ValueError(f"{v!r} is not a loopback address: the operator page would be open to the network; "
                             "use 127.0.0.1, or set operator.token (≥ 16 characters) for LAN access")
        if v in WILDCARD_HOSTS and info.data.get("server_names") == []:
            raise ValueError(f"{v!r} listens on every interface, but operator.server_names is empty: a browser "
                             "on the network would be refused (its Host is not a name this page serves); "
                             "list the names and addresses it opens the page by")
        return v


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

    @field_validator("*", mode="before")
    @classmethod
    def _finite(cls, v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"must be a finite number (got {v})")
        return v


class AppConfig(_Strict):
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
