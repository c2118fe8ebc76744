"""The JSON-RPC server on a unix stream socket: framing, peers, roles, leases, telemetry.

- **Framing**: one compact JSON request (or batch) per line; ``asyncio.start_unix_server(limit=)``
  bounds a line to ``rpc.max_request_bytes``. A longer line is answered with ``REQUEST_TOO_LARGE``
  and the connection is closed (a stream cannot be re-synchronised safely inside a huge line).
- **Peers**: ``SO_PEERCRED`` (uid, gid, pid) and ``SO_PEERGROUPS`` at connect give the role
  (``RpcConfig.role_for``). Roles are checked before a method runs.
- **E-stop first**: ``estop`` needs no role and is executed before anything can refuse it: from a
  peer of any role, over every cap, from a full waiting room (``idrive.daemon.listener``). A refused
  connection's first request is read within a small budget and parsed as JSON, so an escaped
  ``"\\u0065stop"`` and an e-stop inside a batch count; that e-stop runs and is answered, every other
  request of the line gets ``TOO_MANY_CLIENTS`` with its id, and the connection closes. An e-stop runs
  even when its params or envelope are wrong, and a batch's e-stops run before the rest.
- **Canned refusals carry the request's id** when it can be read (one request, within the bytes
  that refusal may read): a client matches them to its calls.
- **Budgets** (``idrive.daemon.budget``): a peer with role "none" is answered from a canned reply
  unless its line holds an ``estop``; the line is parsed only when a byte pre-check says it may
  hold one or an id (``idrive.wire.jsonrpc.first_look``); every connection is held to
  ``rpc.rate_hz`` requests per second (a batch costs its length, at most ``rpc.max_batch``), slept
  off before its next line is read; the server yields after every line and every batch item; new
  connections are gated by ``rpc.accept_rate_hz`` per process.
- **Fair shares** (``idrive.daemon.seats``, one count for every surface): the socket, the operator
  page (``Seats.page``, then ``open_session``) and the live view (``Seats.web_admit``) take their
  slots from one table by peer uid. ``rpc.max_clients_per_uid`` bounds a uid over all of them
  together; an unprivileged uid (a viewer, a peer with no role) holds at most half of a surface's
  slots and never the last ``rpc.reserved_slots``, which are kept for operators and maintainers: one
  user cannot take every seat, and the people who drive the robot always find one.
- **The control loop is not here**: everything that touches the supervisor or the bus goes
  through the ``ControlPort`` (``idrive.daemon.port``), so on the tablet, where the control loop
  has its own thread, no client can delay a tick.
- **Leases** (Viam's session heartbeat): the client whose call started motion holds the lease;
  only it renews it (any call) or releases it (``lease.release``). A motion call from another
  client is refused while the lease is held, unless it takes the lease with ``lease.take``
  (recorded, logged with both ids; the old holder gets a ``lease.lost`` notification). If the
  holder calls nothing for ``lease_s``, the mission is paused with the reason "lease expired"
  (a manual move in IDLE is stopped). A vanished holder is the same case.
  The journal says each: ``lease_taken`` (INFO: client, method, previous holder), ``lease_lost``
  (WARNING: cause expired or taken), ``lease_ended`` (INFO: released, or the motion is over).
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
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from hal.clock import sleep_to_grid
from idrive.bus import Bus
from idrive.config.front import ROLE_RANK, RpcConfig
from idrive.control._state import Event, State
from idrive.daemon.budget import AcceptGate, TokenBucket
from idrive.daemon.listener import FIRST_REQUEST_MAX, Listener, Peer, check_socket_path
from idrive.daemon.port import ControlPort
from idrive.daemon.seats import SOCKET, Seats
from idrive.daemon.surface import Session, TelemetrySub
from idrive.wire.jsonrpc import (
    TOPIC_RPC_CLIENT,
    AppError,
    Call,
    Dispatcher,
    RpcClientRecord,
    RpcError,
    dumps,
    error_obj,
    first_look,
    jsonable,
    notification,
)

if TYPE_CHECKING:
    from idrive.control.supervisor import Supervisor

log = structlog.get_logger("idrive.rpc")

class RpcServer:
    """Serves ``dispatcher`` on ``path``; run it as one of the supervisor's extra tasks."""

    def __init__(self, sup: Supervisor, path: str | Path, methods: Callable[[RpcServer], Dispatcher],
                 cfg: RpcConfig | None = None, port: ControlPort | None = None) -> None:
        """``methods`` builds the method table (``idrive.daemon.methods.build_dispatcher``).

        Passed in rather than imported: the methods see the server only as a ``Surface``, and the
        server knows no method, so neither module imports the other.
        """
        self.sup = sup
        self.bus: Bus = sup.bus
        self.port = port or ControlPort(sup.bus.publish)
        self.path = Path(path)
        self.cfg = cfg or RpcConfig()
        self.dispatcher = methods(self)
        self.dispatcher.publish = self.port.publish
        self.dispatcher.now = sup.now
        self.dispatcher.before = self._before
        self.dispatcher.after = self._after
        self.dispatcher.charge = self._charge
        self.dispatcher.max_batch = self.cfg.max_batch
        self.gate = AcceptGate(self.cfg.accept_rate_hz, self.cfg.accept_burst)
        self.seats = Seats(self.cfg, os.getuid())  # every surface's slots, by peer uid
        self.sessions: dict[int, Session] = {}
        self.motion_owner: int | None = None
        self.stats: dict[str, int] = {"connections": 0, "refused_clients": 0, "oversize": 0,
                                      "lease_expired": 0, "lease_taken": 0, "subscribers_dropped": 0,
                                      "telemetry_dropped": 0, "throttled": 0, "forbidden_unparsed": 0,
                                      "slow_readers_closed": 0}
        self._ids = itertools.count(1)
        self._tasks: set[asyncio.Task[None]] = set()
        self._gone_last_seen: dict[int, float] = {}
        self._encode_cache: dict[int, tuple[Any, bytes]] = {}
        self._listener: Listener | None = None
        self.listening = asyncio.Event()
        self.own_uid = os.getuid()
        self.extra: dict[str, Any] = {}  # e.g. the recorder, set by the daemon

    # ---- life cycle -----------------------------------------------------------------------------
    async def start(self) -> None:
        self.check_path()
        # a gid may make a peer an operator: then its groups are read before the gate decides
        self._listener = Listener(self.path, self._admit, self._serve_socket, self._serve_refused,
                                  self._refusal, groups_at_accept=bool(self.cfg.gid_roles))
        self._listener.start(self.cfg.socket_mode)
        self.listening.set()
        log.info("rpc_listening", socket=str(self.path), mode=oct(self.cfg.socket_mode))

    def check_path(self) -> None:
        """The socket's place is ours (``idrive.daemon.listener.check_socket_path``), before anything starts."""
        check_socket_path(self.path)

    async def run(self) -> None:
        """Serve until cancelled, with the lease watch; the socket file is removed on the way out."""
        await self.start()
        try:
            await self._watch_leases()
        finally:
            await self.close()

    async def close(self) -> None:
        if self._listener is not None:
            self._listener.close()
        for s in list(self.sessions.values()):
            self._drop_session(s)
            with contextlib.suppress(Exception):
                s.writer.close()
        with contextlib.suppress(OSError):
            if self.path.is_socket():
                self.path.unlink()

    def is_serving(self) -> bool:
        return self._listener is not None and self._listener.serving()

    # ---- one connection ---------------------------------------------------------------------------
    def _admit(self, peer: Peer) -> str:
        """The listener asks, for each new connection, before it costs anything: '' or why not."""
        self.stats["connections"] += 1
        why = self.gate.admit(time.monotonic(), peer.pid)
        if not why:
            why = self.seats.socket(peer.uid, peer.groups)
        if why:  # not a client: no record per connection (a connect flood must cost almost nothing)
            self.stats["refused_clients"] += 1
        return why

    def _refusal(self, why: str, id_: Any = None, too_large: bool = False) -> bytes:
        if too_large:
            return dumps(error_obj(AppError.REQUEST_TOO_LARGE, f"{why}: only estop is served, and this "
                                   f"connection's first request is over {FIRST_REQUEST_MAX} bytes (send the "
                                   "estop on its own)", id_))
        return dumps(error_obj(AppError.TOO_MANY_CLIENTS, f"{why}: only estop is served", id_))

    def _serve_socket(self, conn: socket.socket, peer: Peer) -> None:
        task = asyncio.get_running_loop().create_task(self._serve_stream(conn, peer))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _serve_stream(self, conn: socket.socket, peer: Peer) -> None:
        try:
            reader, writer = await asyncio.open_unix_connection(sock=conn, limit=self.cfg.max_request_bytes)
        except OSError:
            self.seats.release(SOCKET, peer.uid)
            conn.close()
            return
        await self._serve(reader, writer, peer)

    def _serve_refused(self, conn: socket.socket, peer: Peer, line: bytes, why: str) -> None:
        task = asyncio.get_running_loop().create_task(self._serve_over_cap(conn, peer, line, why))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def open_session(self, peer: Peer, role: str, writer: Any, detail: str = "", pool: str = "") -> Session:
        """A client of this server from now on: its lease, budget and record are the socket's.

        The operator page's WebSocket bridge (``idrive.daemon.operator``) opens its sessions here too,
        with a ``writer`` that frames lines as WebSocket messages, so that a browser and ``idrive ctl``
        share one lease table, one budget rule and one record. ``pool``: the ``UidShares`` pool whose
        slot the caller took for it (``Seats.page``), given back when the session closes."""
        sid = next(self._ids)
        now = self.sup.now()
        session = Session(sid, peer.pid, peer.uid, peer.gid, peer.groups, role, writer, now, server=self, pool=pool)
        self.port.publish(TOPIC_RPC_CLIENT, RpcClientRecord(now, sid, "connected", peer.uid, peer.gid, peer.pid,
                                                            role, detail))
        self.sessions[sid] = session
        if role == "none":
            session.bucket = TokenBucket(self.cfg.none_rate_hz, max(1.0, self.cfg.none_rate_hz))
        else:
            session.bucket = TokenBucket(self.cfg.rate_hz, self.cfg.burst)
        log.info("rpc_client_connected", client=sid, uid=peer.uid, gid=peer.gid, pid=peer.pid, role=role,
                 **({"via": detail} if detail else {}))
        return session

    async def answer(self, session: Session, line: bytes) -> bytes | None:
        """One request line from ``session``: the role check before any costly work, then the dispatcher."""
        if session.role == "none":
            # e-stop only: the line is parsed (within max_request_bytes, at none_rate_hz) only when it may
            # hold an e-stop or an id; anything but an e-stop gets a canned answer and no record
            look = first_look(line, self.cfg.max_request_bytes)
            if not look.estop:
                self.stats["forbidden_unparsed"] += 1
                assert session.bucket is not None
                session.bucket.charge(time.monotonic())
                return self._none_reply(session, look.id)
        return await self.dispatcher.handle_line(line, session)

    def close_session(self, session: Session) -> None:
        self._drop_session(session)
        log.info("rpc_client_disconnected", client=session.id)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, peer: Peer) -> None:
        session = self.open_session(peer, self.cfg.role_for(peer.uid, peer.groups, self.own_uid), writer,
                                    pool=SOCKET)  # its slot was taken at the gate (_admit)
        sid = session.id
        assert session.bucket is not None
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
                reply = await self.answer(session, line)
                if reply is not None:
                    session.write(reply)
                if session.buffered() > self.cfg.max_write_buffer:
                    self.stats["slow_readers_closed"] += 1
                    log.warning("rpc_client_not_reading", client=sid, queued=session.buffered())
                    break
                try:
                    async with asyncio.timeout(self.cfg.slow_subscriber_s):
                        await writer.drain()
                except TimeoutError:  # it does not read its replies: it gives up its place
                    self.stats["slow_readers_closed"] += 1
                    log.warning("rpc_client_not_reading", client=sid, queued=session.buffered())
                    break
                wait = session.bucket.charge(time.monotonic(), 0)
                if wait > 0:
                    self.stats["throttled"] += 1
                    await asyncio.sleep(min(wait, 5.0))  # its own socket fills: back-pressure on it alone
                else:
                    await asyncio.sleep(0)  # a buffered burst of lines must not hold the loop
        except (ConnectionError, OSError):
            pass  # the client vanished mid-request: nothing to answer
        finally:
            self.close_session(session)
            with contextlib.suppress(Exception):
                writer.close()
                await writer.wait_closed()

    def _none_reply(self, s: Session, id_: Any = None) -> bytes:
        who = s.why_none or f"this client (uid {s.uid}) has no role"
        return dumps(error_obj(AppError.FORBIDDEN, f"{who}: only estop is served", id_))

    def _charge(self, session: Any, n: int) -> None:
        bucket = getattr(session, "bucket", None)
        if bucket is not None:
            bucket.charge(time.monotonic(), n)

    async def _serve_over_cap(self, conn: socket.socket, peer: Peer, line: bytes, why: str) -> None:
        """A refused connection whose first request holds an ``estop``: the e-stop runs and is answered (any
        other request of a batch gets TOO_MANY_CLIENTS with its id), then the connection closes."""
        sid = next(self._ids)
        role = self.cfg.role_for(peer.uid, peer.groups, self.own_uid)
        try:
            _reader, writer = await asyncio.open_unix_connection(sock=conn, limit=self.cfg.max_request_bytes)
        except OSError:
            conn.close()
            return
        session = Session(sid, peer.pid, peer.uid, peer.gid, peer.groups, role, writer, self.sup.now(), server=self,
                          only_estop=(AppError.TOO_MANY_CLIENTS, f"{why}: only estop is served"))
        try:
            reply = await self.dispatcher.handle_line(line, session)
            self.port.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), sid, "refused", peer.uid, peer.gid,
                                                                peer.pid, role, f"{why}; served its estop"))
            if reply is not None:  # an e-stop sent as a notification ran, and is not answered
                session.write(reply)
            async with asyncio.timeout(1.0):
                await writer.drain()
        except (TimeoutError, ConnectionError, OSError):
            pass
        finally:
            with contextlib.suppress(Exception):
                writer.close()

    def _drop_session(self, s: Session) -> None:
        if s.closed:
            return
        s.closed = True
        for ts in list(s.subs.values()):
            self.unsubscribe(s, ts.id)
        self.sessions.pop(s.id, None)
        if s.pool:
            self.seats.release(s.pool, s.uid)
        if s.id == self.motion_owner:
            self._gone_last_seen = {s.id: s.last_seen}
        self.port.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), s.id, "disconnected", s.uid, s.gid,
                                                            s.pid, s.role))
        # A vanished motion owner keeps its lease until it runs out: a reconnecting client may take over.

    # ---- roles and leases -------------------------------------------------------------------------
    def _before(self, call: Call) -> None:
        """Before params are validated or anything recorded: the role, then the lease."""
        s: Session | None = call.session
        if s is None:
            return
        s.last_seen = self.sup.now()
        if s.only_estop is not None and not call.spec.always:
            raise RpcError(*s.only_estop)
        need = call.spec.role
        if ROLE_RANK.get(s.role, 0) < ROLE_RANK[need]:
            raise RpcError(AppError.FORBIDDEN, f"{call.spec.name} needs the {need} role; this client "
                                               f"(uid {s.uid}) is {s.role}")
        owner = self.motion_owner
        if call.spec.motion and owner is not None and owner != s.id:
            lost = " (it took this client's lease)" if s.lease_lost_to == owner else ""
            raise RpcError(AppError.LEASE_HELD, f"motion is leased to client {owner}{lost}: call lease.take "
                                                "to take it over", {"holder": owner})

    def _after(self, call: Call, result: Any) -> None:
        s: Session | None = call.session
        if s is not None and call.spec.motion:
            if self.motion_owner != s.id:
                log.info("lease_taken", client=s.id, uid=s.uid, method=call.spec.name, previous=self.motion_owner,
                         lease_s=self.cfg.lease_s)
            self.motion_owner = s.id
            s.lease_lost_to = None

    def take_lease(self, s: Session) -> dict[str, Any]:
        """``lease.take``: this client holds the motion from now; the old holder is told."""
        old = self.motion_owner
        if old is None or old == s.id:
            if old is None:
                return {"held": False, "holder": None, "previous": None}
            return {"held": True, "holder": s.id, "previous": s.id}
        self.motion_owner = s.id
        s.last_seen = self.sup.now()
        self.stats["lease_taken"] += 1
        log.info("lease_taken", client=s.id, uid=s.uid, method="lease.take", previous=old, lease_s=self.cfg.lease_s)
        log.warning("lease_lost", client=old, cause="taken", by=s.id, uid=s.uid)
        self.port.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), s.id, "lease_taken", s.uid, s.gid,
                                                            s.pid, s.role, f"from client {old} to client {s.id}"))
        prev = self.sessions.get(old)
        if prev is not None:
            prev.lease_lost_to = s.id
            prev.write(notification("lease.lost", {"holder": s.id, "uid": s.uid,
                                                   "t": jsonable(self.sup.now())}))
        return {"held": True, "holder": s.id, "previous": old}

    def release_lease(self, s: Session) -> dict[str, Any]:
        """``lease.release``: only by its holder; the motion it holds is paused, as on expiry."""
        owner = self.motion_owner
        if owner != s.id:
            who = "no client" if owner is None else f"client {owner}"
            raise RpcError(AppError.LEASE_HELD, f"this client does not hold the lease ({who} does)",
                           {"holder": owner})
        self._end_lease(owner, "lease_released", "released by its holder")
        return {"released": True}

    def _motion_active(self) -> bool:
        sup = self.sup
        return sup.state is State.RUNNING or sup.ctrl.target is not None or bool(getattr(sup, "_actuator_t0", None))

    async def _watch_leases(self) -> None:
        lease = self.cfg.lease_s
        while True:
            await sleep_to_grid(lease / 8)  # the front heartbeat's grid at the default 2 s
            owner = self.motion_owner
            if owner is None:
                continue
            if not await self.port.call(self._motion_active):
                if self.motion_owner == owner:
                    self.motion_owner = None  # the motion it started is over (done, paused, stopped)
                    log.info("lease_ended", client=owner, reason="the motion is over")
                continue
            s = self.sessions.get(owner)
            last = s.last_seen if s is not None else self._gone_last_seen.get(owner, -1e18)
            if self.sup.now() - last > lease and self.motion_owner == owner:
                self.expire_lease(owner)

    def expire_lease(self, owner: int) -> None:
        self.stats["lease_expired"] += 1
        self._end_lease(owner, "lease_expired", f"no call in {self.cfg.lease_s} s")

    def _end_lease(self, owner: int, event: str, why: str) -> None:
        self.motion_owner = None
        state = self.sup.state
        if event == "lease_expired":
            log.warning("lease_lost", client=owner, cause="expired", state=state.value, lease_s=self.cfg.lease_s)
        else:
            log.info("lease_ended", client=owner, reason=why, state=state.value)
        self.port.publish(TOPIC_RPC_CLIENT, RpcClientRecord(self.sup.now(), owner, event,
                                                            detail=f"{why}, in {state}"))
        self.port.post(self._stop_leased_motion, owner, "lease expired" if event == "lease_expired" else why, event)

    def _stop_leased_motion(self, owner: int, reason: str, cause: str = "") -> None:
        """On the control loop: pause a running mission (``cause`` for status: lease_expired...), stop a manual move."""
        state = self.sup.state
        if state is State.RUNNING:
            self.sup.dispatch(Event.PAUSE, source=f"rpc:{owner}", reason=reason, cause=cause)
        elif state is State.IDLE:
            self.sup.safe_stop(reason)  # a manual move: slide stopped, actuators held

    # ---- telemetry ----------------------------------------------------------------------------------
    async def subscribe(self, s: Session, topics: list[str] | None, max_rate_hz: float | None) -> TelemetrySub:
        if len(s.subs) >= self.cfg.max_subscriptions:
            raise RpcError(AppError.LIMIT, f"too many subscriptions on this connection "
                                           f"(rpc.max_subscriptions = {self.cfg.max_subscriptions})")
        sub = await self.port.call(self.bus.subscribe, topics, maxsize=self.cfg.subscription_queue)
        ts = TelemetrySub(next(self._ids), sub, 1.0 / max_rate_hz if max_rate_hz else 0.0)
        ts.task = asyncio.get_running_loop().create_task(self._pump(s, ts), name=f"rpc-telemetry-{ts.id}")
        s.subs[ts.id] = ts
        return ts

    def unsubscribe(self, s: Session, sub_id: int) -> TelemetrySub:
        ts = s.subs.pop(sub_id, None)
        if ts is None:
            raise RpcError(AppError.NOT_FOUND, f"no subscription {sub_id} on this connection")
        self.port.post(ts.sub.close)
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
                        self.port.publish(TOPIC_RPC_CLIENT, RpcClientRecord(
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
            # refused connections whose first request was an e-stop (served), and waiters pushed out of the room
            "estops_over_cap": self._listener.estops_served if self._listener is not None else 0,
            "room_evicted": self._listener.evicted if self._listener is not None else 0,
        }
