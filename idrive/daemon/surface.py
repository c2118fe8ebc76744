"""What the JSON-RPC methods and the server share: sessions, subscriptions, and the server as a method sees it.

Its own module so that the methods (``idrive.daemon.methods``) and the server (``idrive.daemon.server``)
import this one instead of each other: the server is handed its method table, and the methods see
the server only through the ``Surface`` protocol.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from idrive.bus import Bus, Subscription
from idrive.config.front import RpcConfig
from idrive.daemon.budget import TokenBucket
from idrive.daemon.port import ControlPort

if TYPE_CHECKING:
    from idrive.control.supervisor import Supervisor


@dataclass
class TelemetrySub:
    id: int
    sub: Subscription
    min_interval: float
    task: asyncio.Task[None] | None = None
    last_sent: dict[str, float] = field(default_factory=dict)
    sent: int = 0
    throttled: int = 0
    dropped_slow: int = 0
    over_since: float | None = None  # since when the client has not been reading


@dataclass
class Session:
    id: int
    pid: int
    uid: int
    gid: int
    groups: tuple[int, ...]
    role: str
    writer: asyncio.StreamWriter
    last_seen: float = 0.0
    subs: dict[int, TelemetrySub] = field(default_factory=dict)
    closed: bool = False
    server: Surface | None = None
    bucket: TokenBucket | None = None  # its request budget (idrive.daemon.budget)
    lease_lost_to: int | None = None  # the client that took this one's lease, until it starts motion again
    why_none: str = ""  # why a client holds role "none" when its uid is not the reason (a browser without token)
    pool: str = ""  # the UidShares pool whose slot it holds (released when it closes); "" for none
    # (code, message) for every request but the e-stop: a connection served over a cap for its e-stop alone
    only_estop: tuple[int, str] | None = None

    def write(self, data: bytes) -> None:
        if not self.closed and not self.writer.is_closing():
            self.writer.write(data)

    def buffered(self) -> int:
        transport = self.writer.transport
        return transport.get_write_buffer_size() if transport is not None else 0


class Surface(Protocol):
    """The server, as a method handler may use it (``RpcServer`` is one)."""

    sup: Supervisor
    bus: Bus
    cfg: RpcConfig
    extra: dict[str, Any]  # e.g. the recorder, set by the daemon
    motion_owner: int | None
    port: ControlPort

    async def subscribe(self, s: Session, topics: list[str] | None, max_rate_hz: float | None) -> TelemetrySub: ...

    def take_lease(self, s: Session) -> dict[str, Any]: ...

    def release_lease(self, s: Session) -> dict[str, Any]: ...

    def unsubscribe(self, s: Session, sub_id: int) -> TelemetrySub: ...

    def summary(self) -> dict[str, Any]: ...
