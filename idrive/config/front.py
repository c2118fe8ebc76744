"""The daemon's front in the configuration: ``[rpc]`` (the socket, its roles, leases and shares),
``[live]`` (the Foxglove live view) and ``[operator]`` (the operator page).

Its own module because these are the keys a network surface's safety rests on (who gets which role,
which names and origins are served, how many slots a user may hold), and a reviewer of those rules
reads them together.
"""

from __future__ import annotations

import ipaddress
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, ValidationInfo, field_validator

from idrive.config.base import Strict
from idrive.config.web import WILDCARD_HOSTS, HostName, WebOrigin

Role = Literal["viewer", "operator", "maintainer"]
UidRole = Literal["none", "viewer", "operator", "maintainer"]  # "none": a uid held to e-stop only
ROLE_RANK: dict[str, int] = {"none": 0, "viewer": 1, "operator": 2, "maintainer": 3}
# uid/gid keys: TOML keys are strings ("1000"), so they are the one place a number is parsed from text.
Id = Annotated[int, Field(strict=False, ge=0, lt=2**32)]
_NUMERIC_KEYS: dict[str, Any] = {"propertyNames": {"pattern": "^[0-9]{1,10}$"}}


class RpcConfig(Strict):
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


class LiveConfig(Strict):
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
        _names_for_every_interface(v, info, "live", "a viewer", "this server serves", "connects by")
        return v


def _names_for_every_interface(host: str, info: ValidationInfo, section: str, client: str, serves: str,
                               reach: str) -> None:
    """A web surface on every interface with no ``server_names`` would refuse every client on the network
    (the Host rule serves only names it knows): say so at start, not as a 403 in the field."""
    if host in WILDCARD_HOSTS and info.data.get("server_names") == []:
        raise ValueError(f"{host!r} listens on every interface, but {section}.server_names is empty: {client} "
                         f"on the network would be refused (its Host is not a name {serves}); "
                         f"list the names and addresses it {reach}")


class OperatorConfig(Strict):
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
        _names_for_every_interface(v, info, "operator", "a browser", "this page serves", "opens the page by")
        return v


