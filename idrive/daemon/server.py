"""The JSON-RPC server on a unix stream socket: framing, peers, roles, leases, telemetry.

- **Framing**: one compact JSON request (or batch) per line; ``asyncio.start_unix_server(limit=)``
  bounds a line to ``rpc.max_request_bytes``. A longer line is answered with ``REQUEST_TOO_LARGE``
  and the connection is closed (a stream cannot be re-synchronised safely inside a huge line).
- **Peers**: ``SO_PEERCRED`` (uid, gid, pid) and ``SO_PEERGROUPS`` at connect give the role
  (``RpcConfig.role_for``). Roles are checked before a method runs.
- **E-stop first**: ``estop`` needs no role and is served even to a client over ``max_clients``;
  handlers never wait on each other (every motion method is one synchronous ``dispatch``), so an
  e-stop line is acted on the moment it is read.
- **Leases** (Viam's session heartbeat): the client whose call last started motion owns it. If it
  calls nothing (``heartbeat`` is enough) for ``lease_s``, the mission is paused with the reason
  "lease expired" (a manual move in IDLE is stopped). A vanished owner is the same case.
- **Telemetry**: ``subscribe`` takes a bounded bus subscription; a pump task writes notifications
  without ever awaiting the client. Past ``max_write_buffer`` queued bytes messages are dropped
  (counted); a subscriber still over it after ``slow_subscriber_s`` is cut off (counted). The
  control loop never waits for a client.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import socket
import stat
import struct
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from idrive.bus import Bus
from idrive.config import ROLE_RANK, RpcConfig
from idrive.control._state import Event, State
from idrive.daemon.protocol import (
    TOPIC_RPC_CLIENT,
    AppError,
    Call,
    Dispatcher,
    RpcClientRecord,
    RpcError,
    dumps,
    error_obj,
    jsonable,
)
from idrive.daemon.surface import Session, TelemetrySub

if TYPE_CHECKING:
    from idrive.control.supervisor import Supervisor

log = structlog.get_logger("idrive.rpc")

SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)  # Linux ≥ 4.13; Python has no constant


def peer_credentials(sock: Any) -> tuple[int, int, int, tuple[int, ...]]:
    """(pid, uid, gid, supplementary gids) of the peer at connect time."""
    pid, uid, gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
    groups: tuple[int, ...] = (gid,)
    with contextlib.suppress(OSError):
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * 256)
        groups = (gid, *struct.unpack(f"{len(raw) // 4}I", raw))
    return pid, uid, gid, groups


class RpcServer:
    """Serves ``dispatcher`` on ``path``; run it as one of the supervisor's extra tasks."""

    def __init__(self, sup: Supervisor, path: str | Path, methods: Callable[[RpcServer], Dispatcher],
                 cfg: RpcConfig | None = None) -> None:
        """``methods`` builds the method table (``idrive.daemon.methods.build_dispatcher``).

        Passed in rather than imported: the methods see the server only as a ``Surface``, and the
        server knows no method, so neither module imports the other.
        """
        self.sup = sup
        self.bus: Bus = sup.bus
        self.path = Path(path)
        self.cfg = cfg or RpcConfig()
        self.dispatcher = methods(self)
        self.dispatcher.publish = self.bus.publish
        self.dispatcher.now = sup.now
        self.dispatcher.before = self._before
        self.dispatcher.after = self._after
        self.sessions: dict[int, Session] = {}
        self.motion_owner: int | None = None
        self.stats: dict[str, int] = {"connections": 0, "refused_clients": 0, "oversize": 0,
                                      "lease_expired": 0, "subscribers_dropped": 0, "telemetry_dropped": 0}
        self._ids = itertools.count(1)
        self._gone_last_seen: dict[int, float] = {}
        self._encode_cache: dict[int, tuple[Any, bytes]] = {}
        self._server: asyncio.AbstractServer | None = None
        self.listening = asyncio.Event()
        self.own_uid = os.getuid()
        self.extra: dict[str, Any] = {}  # e.g. the recorder, set by the daemon

    # ---- life cycle -----------------------------------------------------------------------------
    async def start(self) -> None:
        self._remove_stale()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._server = await asyncio.start_unix_server(self._serve, path=str(self.path),
                                                       limit=self.cfg.max_request_bytes)
        os.chmod(self.path, self.cfg.socket_mode)
        self.listening.set()
        log.info("rpc_listening", socket=str(self.path), mode=oct(self.cfg.socket_mode))

    def _remove_stale(self) -> None:
        """A socket file left by a dead daemon is removed; a live one (or a non-socket) is an error."""
        try:
            st = self.path.lstat()
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise OSError(f"{self.path} exists and is not a socket: not removing it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(self.path))
        except OSError:
            self.path.unlink(missing_ok=True)
            return
        finally:
            probe.close()
        raise OSError(f"{self.path}: another daemon is listening on this socket")

    async def run(self) -> None:
        """Serve until cancelled, with the lease watch; the socket file is removed on the way out."""
        await self.start()
        try:
            await self._watch_leases()
        finally:
            await self.close()

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for s in list(self.sessions.values()):
            self._drop_session(s)
            with contextlib.suppress(Exception):
                s.writer.close()
        with contextlib.suppress(OSError):
            if self.path.is_socket():
                self.path.unlink()

    def is_serving(self) -> bool:
        return self._server is not None and self._server.is_serving()

    # ---- one connection ---------------------------------------------------------------------------
    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sid = next(self._ids)
        try:
            pid, uid, gid, groups = peer_credentials(writer.get_extra_info("socket"))
        except OSError:
            pid, uid, gid, groups = -1, -1, -1, ()
        role = self.cfg.role_for(uid, groups, self.own_uid)
        session = Session(sid, pid, uid, gid, groups, role, writer, self.sup.now(), server=self)
        over = len(self.sessions) >= self.cfg.max_clients
        self.stats["connections"] += 1
        self.bus.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), sid, "refused" if over else "connected",
                                                           uid, gid, pid, role))
        if over:
            self.stats["refused_clients"] += 1
            await self._serve_over_cap(reader, session)
            return
        self.sessions[sid] = session
        log.info("rpc_client_connected", client=sid, uid=uid, gid=gid, pid=pid, role=role)
        try:
            while True:
                try:
                    line = await reader.readline()
                except ValueError:  # LimitOverrunError: the line is longer than the limit
                    self.stats["oversize"] += 1
                    session.write(dumps(error_obj(AppError.REQUEST_TOO_LARGE,
                                                  f"request too large: over {self.cfg.max_request_bytes} bytes "
                                                  "in one line; closing the connection")))
                    with contextlib.suppress(ConnectionError):
                        await writer.drain()
                    break
                if not line:
                    break
                if not line.strip():
                    continue
                reply = await self.dispatcher.handle_line(line, session)
                if reply is not None:
                    session.write(reply)
                    await writer.drain()
        except (ConnectionError, OSError):
            pass  # the client vanished mid-request: nothing to answer
        finally:
            self._drop_session(session)
            with contextlib.suppress(Exception):
                writer.close()
                await writer.wait_closed()
            log.info("rpc_client_disconnected", client=sid)

    async def _serve_over_cap(self, reader: asyncio.StreamReader, session: Session) -> None:
        """Over the client cap: an `estop` on the first line is still honoured, anything else refused."""
        msg = f"too many clients (rpc.max_clients = {self.cfg.max_clients}): only estop is served"
        try:
            async with asyncio.timeout(1.0):
                line = await reader.readline()
            reply = await self.dispatcher.handle_line(line, session) if b'"estop"' in line else None
            session.write(reply or dumps(error_obj(AppError.TOO_MANY_CLIENTS, msg)))
            await session.writer.drain()
        except (TimeoutError, ValueError, ConnectionError, OSError):
            session.write(dumps(error_obj(AppError.TOO_MANY_CLIENTS, msg)))
        finally:
            with contextlib.suppress(Exception):
                session.writer.close()

    def _drop_session(self, s: Session) -> None:
        if s.closed:
            return
        s.closed = True
        for ts in list(s.subs.values()):
            self.unsubscribe(s, ts.id)
        self.sessions.pop(s.id, None)
        if s.id == self.motion_owner:
            self._gone_last_seen = {s.id: s.last_seen}
        self.bus.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), s.id, "disconnected", s.uid, s.gid,
                                                           s.pid, s.role))
        # A vanished motion owner keeps its lease until it runs out: a reconnecting client may take over.

    # ---- roles and leases -------------------------------------------------------------------------
    def _before(self, call: Call) -> None:
        s: Session | None = call.session
        if s is None:
            return
        s.last_seen = self.sup.now()
        need = call.spec.role
        if ROLE_RANK.get(s.role, 0) < ROLE_RANK[need]:
            raise RpcError(AppError.FORBIDDEN, f"{call.spec.name} needs the {need} role; this client "
                                               f"(uid {s.uid}) is {s.role}")

    def _after(self, call: Call, result: Any) -> None:
        s: Session | None = call.session
        if s is not None and call.spec.motion:
            self.motion_owner = s.id

    def _motion_active(self) -> bool:
        sup = self.sup
        return sup.state is State.RUNNING or sup.ctrl.target is not None or bool(getattr(sup, "_actuator_t0", None))

    async def _watch_leases(self) -> None:
        lease = self.cfg.lease_s
        while True:
            await asyncio.sleep(lease / 8)
            owner = self.motion_owner
            if owner is None:
                continue
            if not self._motion_active():
                self.motion_owner = None  # the motion it started is over (done, paused, stopped)
                continue
            s = self.sessions.get(owner)
            last = s.last_seen if s is not None else self._gone_last_seen.get(owner, -1e18)
            if self.sup.now() - last > lease:
                self.expire_lease(owner)

    def expire_lease(self, owner: int) -> None:
        self.motion_owner = None
        self.stats["lease_expired"] += 1
        state = self.sup.state
        log.warning("lease_expired", client=owner, state=state.value, lease_s=self.cfg.lease_s)
        self.bus.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), owner, "lease_expired",
                                                           detail=f"no call in {self.cfg.lease_s} s, in {state}"))
        if state is State.RUNNING:
            self.sup.dispatch(Event.PAUSE, source=f"rpc:{owner}", reason="lease expired")
        elif state is State.IDLE:
            self.sup.safe_stop("lease expired")  # a manual move: slide stopped, actuators held

    # ---- telemetry ----------------------------------------------------------------------------------
    def subscribe(self, s: Session, topics: list[str] | None, max_rate_hz: float | None) -> TelemetrySub:
        if len(s.subs) >= self.cfg.max_subscriptions:
            raise RpcError(AppError.LIMIT, f"too many subscriptions on this connection "
                                           f"(rpc.max_subscriptions = {self.cfg.max_subscriptions})")
        sub = self.bus.subscribe(topics, maxsize=self.cfg.subscription_queue)
        ts = TelemetrySub(next(self._ids), sub, 1.0 / max_rate_hz if max_rate_hz else 0.0)
        ts.task = asyncio.get_running_loop().create_task(self._pump(s, ts), name=f"rpc-telemetry-{ts.id}")
        s.subs[ts.id] = ts
        return ts

    def unsubscribe(self, s: Session, sub_id: int) -> TelemetrySub:
        ts = s.subs.pop(sub_id, None)
        if ts is None:
            raise RpcError(AppError.NOT_FOUND, f"no subscription {sub_id} on this connection")
        ts.sub.close()
        if ts.task is not None and ts.task is not asyncio.current_task():
            ts.task.cancel()
        return ts

    def _encoded(self, topic: str, msg: Any) -> bytes:
        """The notification's body, encoded once per message however many subscribers get it."""
        key = id(msg)
        hit = self._encode_cache.get(key)
        if hit is not None and hit[0] is msg:
            return hit[1]
        body = dumps({"topic": topic, "t": jsonable(getattr(msg, "t", None)), "msg": jsonable(msg)})[1:-2]
        if len(self._encode_cache) >= 1024:
            self._encode_cache.clear()
        self._encode_cache[key] = (msg, body)
        return body

    async def _pump(self, s: Session, ts: TelemetrySub) -> None:
        """Drain what is queued, write it in one go, then yield: device I/O never waits behind us."""
        limit = self.cfg.max_write_buffer
        head = b'{"jsonrpc":"2.0","method":"telemetry","params":{"subscription":%d,' % ts.id
        while not s.closed:
            first = await ts.sub.get()
            batch = [first, *ts.sub.drain()]
            now = self.sup.now()
            out: list[bytes] = []
            for topic, msg in batch:
                if now - ts.last_sent.get(topic, -1e18) < ts.min_interval - 1e-6:
                    ts.throttled += 1
                    continue
                queued = s.buffered()
                if queued > limit:
                    ts.dropped_slow += 1
                    self.stats["telemetry_dropped"] += 1
                    if ts.over_since is None:
                        ts.over_since = now
                    elif now - ts.over_since > self.cfg.slow_subscriber_s:
                        self.stats["subscribers_dropped"] += 1
                        log.warning("rpc_subscriber_dropped", client=s.id, subscription=ts.id, queued=queued)
                        self.bus.publish(TOPIC_RPC_CLIENT, RpcClientRecord(
                            now, s.id, "subscriber_dropped",
                            detail=f"{queued} bytes unread for {self.cfg.slow_subscriber_s} s"))
                        self.unsubscribe(s, ts.id)
                        return
                    continue
                ts.over_since = None
                ts.last_sent[topic] = now
                ts.sent += 1
                out.append(head + self._encoded(topic, msg) + b"}}\n")
            if out:
                s.write(b"".join(out))
            await asyncio.sleep(0)

    def summary(self) -> dict[str, Any]:
        subs = [ts for s in self.sessions.values() for ts in s.subs.values()]
        return {
            "clients": len(self.sessions),
            "motion_owner": self.motion_owner,
            "subscriptions": len(subs),
            "telemetry_sent": sum(ts.sent for ts in subs),
            "queue_dropped": sum(ts.sub.dropped for ts in subs),
            **self.stats,
        }
