"""The live view: the Foxglove WebSocket protocol (``foxglove.websocket.v1``) on the front loop.

Foxglove Studio connects to ``ws://127.0.0.1:8765`` and shows the robot as it drives, the same
channels the recording holds as Foxglove JSON: ``/pose`` (foxglove.PoseInFrame), ``/tf``
(foxglove.FrameTransform), ``/log`` (foxglove.Log), ``/status``, ``/fault``, ``/power``,
``/fsm/transition`` (their ``idrive.*`` schemas). The conversions are the recorder's
(``idrive.recording.foxglove``, ``idrive.recording.codec``): a live view and a recording of the same
run show the same thing. With ``[field] geo_origin`` also ``/position/location``
(foxglove.LocationFix, each prism fix) and ``/field/rows`` (foxglove.GeoJSON, the mission's rows;
latched: a new subscriber gets the last one at once), for Foxglove's Map panel.

Why it is built this way:

- **The control loop does nothing for it** but append to a bounded bus subscription per client
  (taken through the ``ControlPort``, as RPC telemetry is). Conversion to JSON and every socket
  write happen here, on the front; a message is converted once however many clients get it.
- **Slow clients lose messages, nobody waits**: a full subscription drops (``Subscription.dropped``),
  bytes unsent past ``live.max_write_buffer`` drop (``stats["dropped_slow"]``), and each channel is
  held to ``live.max_rate_hz`` per client (``stats["throttled"]``).
- **Bad input is answered, not raised**: an unknown op, bad JSON, a subscription to no channel or a
  binary frame gets ``{"op": "status", "level": 2, ...}`` as the spec says; the daemon goes on and
  logs no traceback.
- Read-only: no ``clientPublish``, no services, no parameters. Nothing a viewer sends moves the robot.
- **Only viewers, not any page the tablet's browser opens**: read-only is not harmless (the pose says
  where the robot is, and a page holding the client slots keeps the field engineer's viewer out), so
  every handshake passes the operator page's rule (``idrive.daemon.admission``) before a slot is
  taken: the ``Host`` must be a served name (loopback names, a specific listen host,
  ``live.server_names``, with the server's port), and the ``Origin``, when there is one, must be one
  of these:

  - none at all: a client that is no browser page (a script on the ``websockets`` library, a bridge);
    a browser always sends one, and a program could send any header it liked, so asking proves nothing;
  - ``file://``: what Chromium sends for an Electron app's pages, and Foxglove's and Lichtblick's
    desktop apps load their pages from ``file://`` URLs; no web site can send it;
  - this server's own origins (``http://NAME:PORT`` for the served names);
  - an origin listed in ``live.allowed_origins``, off by default: the web app
    (``https://app.foxglove.dev``) runs any page of Foxglove's site and its extensions in that one
    origin, so it is let in on purpose, not by default.

  Refused on purpose: ``null`` (any site can send it from a sandboxed frame) and any other web page.
  A refusal is HTTP 403 with the reason and a journal line (``live_refused``) naming the Host and
  Origin. An SSH tunnel keeps the port (``-L 8765:127.0.0.1:8765``): the Host then names it.

Why not foxglove-sdk (measured on the same messages; the figures are in ``docs/decisions.md``,
``tools/livesdk-bench`` re-runs it): no CPU to gain at a viewer's rates and neither delays the control
tick, but its server accepts only ``foxglove.sdk.v1`` (HTTP 400 to a viewer offering
``foxglove.websocket.v1`` alone, such as Lichtblick), has no per-client rate limit, client limit or
per-client send (no latched ``/field/rows``), drops a slow client's messages without a count, and
installs 56 MB against websockets' 1.7 MB, which the operator page needs anyway.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeGuard

import structlog
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from hal.clock import Clock
from hal.messages import TOPIC_SUFFIX, PrismFix
from idrive.bus import Bus, Subscription
from idrive.config.front import LiveConfig
from idrive.control.mission import Mission
from idrive.control.records import (
    TOPIC_FAULT,
    TOPIC_LOG,
    TOPIC_MISSION,
    TOPIC_POSE,
    TOPIC_POWER,
    TOPIC_STATUS,
    TOPIC_TRANSITION,
    FaultRecord,
    LogRecord,
    MissionRecord,
    PoseRecord,
    PowerRecord,
    StatusRecord,
)
from idrive.control.sequence import Transition
from idrive.daemon.admission import DESKTOP_ORIGINS, RefusalLog, Served, forbidden
from idrive.daemon.port import ControlPort
from idrive.recording import foxglove, geo
from idrive.recording.codec import codec_for
from idrive.recording.recorder import TOPIC_FIELD_ROWS

log = structlog.get_logger("idrive.live")

SUBPROTOCOL = "foxglove.websocket.v1"
MESSAGE_DATA = 0x01
MAX_FRAME_BYTES = 64 * 1024  # what a viewer may send in one frame: subscribe lists, nothing large
MAX_SUBSCRIPTIONS = 256  # per client
WS_LOGGER = logging.getLogger("idrive.live.ws")  # websockets' own messages, kept out of structlog's name space


@dataclass(frozen=True)
class Channel:
    """One advertised channel: the bus topic it is fed from and how a message becomes its payload."""

    id: int
    topic: str
    bus_topic: str
    schema_name: str
    schema: str
    convert: Callable[[Any, int], bytes | None]  # (bus message, unix ns) -> JSON, or None: not on this channel

    def advert(self) -> dict[str, Any]:
        return {"id": self.id, "topic": self.topic, "encoding": "json", "schemaName": self.schema_name,
                "schema": self.schema, "schemaEncoding": "jsonschema"}


def _record_channel(cid: int, topic: str, cls: type) -> Channel:
    codec = codec_for(cls)
    return Channel(cid, topic, topic, codec.schema_name, codec.schema.decode(),
                   lambda m, _ns: codec.dump(m) if type(m) is cls else None)


def _pose(m: Any, ns: int) -> bytes | None:
    if type(m) is not PoseRecord or not m.valid:  # an invalid pose goes to /pose/invalid in the recording
        return None
    return foxglove.pose_in_frame(m, ns).model_dump_json().encode()


def _tf(m: Any, ns: int) -> bytes | None:
    if type(m) is not PoseRecord or not m.valid:
        return None
    return foxglove.frame_transform(m, ns).model_dump_json().encode()


def _log(m: Any, ns: int) -> bytes | None:
    if type(m) is not LogRecord:
        return None
    return foxglove.log_message(m, ns).model_dump_json().encode()


def _map_channels(origin: geo.Origin) -> list[tuple[str, str, str, Callable[[Any, int], bytes | None]]]:
    """The map's channels, as in the recording: each prism fix as a LocationFix, the mission's rows."""

    def location(m: Any, ns: int) -> bytes | None:
        if type(m) is not PrismFix or not m.valid:
            return None
        return foxglove.location_fix(m.x_m, m.y_m, m.z_m, m.sigma_m, origin, ns).model_dump_json().encode()

    def rows(m: Any, ns: int) -> bytes | None:
        if type(m) is not MissionRecord:
            return None
        doc = geo.field_geojson(Mission.model_validate_json(m.mission_json), origin)
        return None if doc is None else foxglove.GeoJSON(geojson=doc).model_dump_json().encode()

    fix_topic = f"/position/{TOPIC_SUFFIX[PrismFix]}"
    return [("/position/location", fix_topic, "foxglove.LocationFix", location),
            (TOPIC_FIELD_ROWS, TOPIC_MISSION, "foxglove.GeoJSON", rows)]


LATCHED = {TOPIC_FIELD_ROWS}  # sent to a new subscriber at once: the rows were published when the mission began


def channels(geo_origin: Any = None) -> list[Channel]:
    """The channels every client is offered, in a fixed order (ids are stable across runs); with a
    ``geo_origin`` (``[field]``), also ``/position/location`` and ``/field/rows`` (at the end)."""
    fox = [("/pose", TOPIC_POSE, "foxglove.PoseInFrame", _pose), ("/tf", TOPIC_POSE, "foxglove.FrameTransform", _tf),
           ("/log", TOPIC_LOG, "foxglove.Log", _log)]
    out = [Channel(i + 1, t, b, name, foxglove.schema_bytes(name).decode(), fn)
           for i, (t, b, name, fn) in enumerate(fox)]
    for topic, cls in ((TOPIC_STATUS, StatusRecord), (TOPIC_FAULT, FaultRecord), (TOPIC_POWER, PowerRecord),
                       (TOPIC_TRANSITION, Transition)):
        out.append(_record_channel(len(out) + 1, topic, cls))
    origin = geo.origin_of(geo_origin)
    if origin is not None:
        for t, b, name, fn in _map_channels(origin):
            out.append(Channel(len(out) + 1, t, b, name, foxglove.schema_bytes(name).decode(), fn))
    return out


def status(message: str, level: int = 2) -> str:
    """A ``status`` op: 0 info, 1 warning, 2 error."""
    return json.dumps({"op": "status", "level": level, "message": message})


@dataclass(eq=False)  # hashed by identity: kept in a set
class _Client:
    ws: ServerConnection
    sub: Subscription | None = None
    subs: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    last_sent: dict[int, float] = field(default_factory=dict)  # channel id -> loop time
    new_subs: list[int] = field(default_factory=list)  # subscription ids added by the frame just read


class LiveServer:
    """Serves the live view until cancelled; ``run`` it as one of the front's tasks."""

    def __init__(self, bus: Bus, port: ControlPort, clock: Clock, cfg: LiveConfig, version: str = "",
                 geo_origin: Any = None) -> None:
        self.bus = bus
        self.port = port
        self.clock = clock
        self.cfg = cfg
        self.version = version
        self.channels = {c.id: c for c in channels(geo_origin)}
        self.latched: dict[int, tuple[int, bytes]] = {}  # channel id -> (unix ns, payload) of a latched channel
        self.by_topic: dict[str, list[Channel]] = {}
        for c in self.channels.values():
            self.by_topic.setdefault(c.bus_topic, []).append(c)
        self.clients: set[_Client] = set()
        self.bound_port: int | None = None
        self.listening = asyncio.Event()
        self.stats = {"connections": 0, "refused_clients": 0, "refused_http": 0, "sent": 0, "throttled": 0,
                      "dropped_slow": 0, "bad_input": 0, "unconvertible": 0}
        self.served = self._served(cfg.port)
        self._refused = RefusalLog(log, "live_refused")
        self._cache: dict[tuple[int, int], tuple[Any, bytes | None]] = {}
        self._min_interval = 1.0 / cfg.max_rate_hz
        # the daemon's seats by uid (idrive.daemon.seats.Seats.web_admit): (why not, release) for a client's socket
        self.admit: Callable[[Any], tuple[str, Callable[[], None]]] | None = None

    async def run(self) -> None:
        cfg = self.cfg
        try:
            server = await serve(self._handle, cfg.host, cfg.port, subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                                 max_size=MAX_FRAME_BYTES, compression=None, close_timeout=1.0, logger=WS_LOGGER,
                                 process_request=self._http)
        except OSError as exc:  # the robot drives without its display: said once, plainly
            log.error("live_unavailable", host=cfg.host, port=cfg.port, error=exc.strerror or str(exc))
            return
        self.bound_port = server.sockets[0].getsockname()[1] if server.sockets else cfg.port
        self.served = self._served(self.bound_port)
        latch = asyncio.get_running_loop().create_task(self._keep_latched(), name="live-latched")
        self.listening.set()
        log.info("live_listening", url=f"ws://{cfg.host}:{self.bound_port}", channels=len(self.channels))
        try:
            await asyncio.Future()  # until cancelled
        finally:
            latch.cancel()
            server.close()
            with contextlib.suppress(Exception):
                async with asyncio.timeout(2.0):
                    await server.wait_closed()

    async def _keep_latched(self) -> None:
        """Keep the last message of each latched channel, whether or not anyone watches now."""
        chans = [c for c in self.channels.values() if c.topic in LATCHED]
        if not chans:
            return
        sub = await self.port.call(self.bus.subscribe, sorted({c.bus_topic for c in chans}), maxsize=8)
        try:
            while True:
                topic, msg = await sub.get()
                for ch in chans:
                    if ch.bus_topic == topic:
                        ns = self._unix_ns(msg)
                        data = self._payload(ch, msg, ns)
                        if data is not None:
                            self.latched[ch.id] = (ns, data)
        finally:
            with contextlib.suppress(RuntimeError):
                self.port.post(sub.close)

    def _served(self, port: int) -> Served:
        return Served("live", port, server_names=self.cfg.server_names, listen_host=self.cfg.host,
                      allowed_origins=(*DESKTOP_ORIGINS, *self.cfg.allowed_origins))

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        """Host and Origin first: a page that may not watch never takes a client slot."""
        verdict = self.served.check(request.headers)
        if verdict.ok:
            return None
        self.stats["refused_http"] += 1
        self._refused(str(connection.remote_address), verdict, request.path)
        return forbidden(verdict.reason)

    def summary(self) -> dict[str, Any]:
        dropped = sum(c.sub.dropped for c in self.clients if c.sub is not None)
        return {"clients": len(self.clients), "port": self.bound_port, "queue_dropped": dropped, **self.stats}

    # ---- one client ---------------------------------------------------------------------------------
    async def _handle(self, ws: ServerConnection) -> None:
        self.stats["connections"] += 1
        why, release = "", None
        if len(self.clients) >= self.cfg.max_clients:
            why = f"too many clients (live.max_clients = {self.cfg.max_clients})"
        elif self.admit is not None:  # one user may not hold every seat
            why, release = self.admit(ws.transport.get_extra_info("socket"))
        if why:
            self.stats["refused_clients"] += 1
            with contextlib.suppress(Exception):
                await ws.send(status(why))
                await ws.close(1013, "too many clients")
            return
        client = _Client(ws)
        self.clients.add(client)
        pump: asyncio.Task[None] | None = None
        try:
            topics = sorted(self.by_topic)
            client.sub = await self.port.call(self.bus.subscribe, topics, maxsize=self.cfg.queue)
            await ws.send(json.dumps({"op": "serverInfo", "name": "idrive", "capabilities": [],
                                      "supportedEncodings": [], "metadata": {"version": self.version}}))
            await ws.send(json.dumps({"op": "advertise", "channels": [c.advert() for c in self.channels.values()]}))
            pump = asyncio.get_running_loop().create_task(self._pump(client), name="live-pump")
            log.info("live_client_connected", remote=str(ws.remote_address))
            async for frame in ws:
                reply = self._on_frame(client, frame)
                if reply is not None:
                    await ws.send(reply)
                for sid in client.new_subs:  # a latched channel: its last message at once
                    hit = self.latched.get(client.subs.get(sid, -1))
                    if hit is not None:
                        await ws.send(struct.pack("<BIQ", MESSAGE_DATA, sid, hit[0]) + hit[1])
                        self.stats["sent"] += 1
                client.new_subs.clear()
        except ConnectionClosed:
            pass
        except Exception as exc:  # one client's trouble is logged in a line, never the daemon's
            log.warning("live_client_failed", error=f"{type(exc).__name__}: {exc}")
        finally:
            self.clients.discard(client)
            if release is not None:
                release()
            if pump is not None:
                pump.cancel()
            if client.sub is not None:
                with contextlib.suppress(RuntimeError):  # the control loop may be gone already
                    self.port.post(client.sub.close)
            log.info("live_client_disconnected", remote=str(ws.remote_address))

    def _on_frame(self, client: _Client, frame: str | bytes) -> str | None:
        """A frame from the viewer: a reply (a status op) or None."""
        if isinstance(frame, bytes):
            return self._bad("binary messages are not accepted (this server advertises no clientPublish)")
        try:
            msg = json.loads(frame)
        except ValueError as exc:
            return self._bad(f"malformed JSON: {exc}")
        if not isinstance(msg, dict):
            return self._bad("expected a JSON object with an op")
        op = msg.get("op")
        if op == "subscribe":
            return self._subscribe(client, msg.get("subscriptions"))
        if op == "unsubscribe":
            return self._unsubscribe(client, msg.get("subscriptionIds"))
        return self._bad(f"unsupported op {str(op)[:64]!r} (this server serves subscribe and unsubscribe)")

    def _bad(self, message: str) -> str:
        self.stats["bad_input"] += 1
        return status(message)

    def _subscribe(self, client: _Client, subs: Any) -> str | None:
        if not isinstance(subs, list):
            return self._bad("subscribe: subscriptions must be a list of {id, channelId}")
        errors = []
        for s in subs:
            sid = s.get("id") if isinstance(s, dict) else None
            cid = s.get("channelId") if isinstance(s, dict) else None
            if not _uint32(sid) or not _uint32(cid):
                errors.append(f"subscribe: {str(s)[:80]} is not {{id, channelId}} with unsigned 32-bit integers")
            elif cid not in self.channels:
                errors.append(f"subscribe: no channel {cid}")
            elif sid in client.subs:
                errors.append(f"subscribe: subscription id {sid} is already in use")
            elif len(client.subs) >= MAX_SUBSCRIPTIONS:
                errors.append(f"subscribe: at most {MAX_SUBSCRIPTIONS} subscriptions per client")
            else:
                client.subs[sid] = cid
                client.new_subs.append(sid)
        return self._bad("; ".join(errors)) if errors else None

    def _unsubscribe(self, client: _Client, ids: Any) -> str | None:
        if not isinstance(ids, list):
            return self._bad("unsubscribe: subscriptionIds must be a list of integers")
        unknown = [str(i)[:20] for i in ids if not _uint32(i) or client.subs.pop(i, None) is None]
        return self._bad(f"unsubscribe: no subscription {', '.join(unknown)}") if unknown else None

    # ---- the data path ------------------------------------------------------------------------------
    def _payload(self, ch: Channel, msg: Any, ns: int) -> bytes | None:
        """The channel's JSON for ``msg``, converted once for every client (keyed on the object)."""
        key = (ch.id, id(msg))
        hit = self._cache.get(key)
        if hit is not None and hit[0] is msg:
            return hit[1]
        try:
            data = ch.convert(msg, ns)
        except Exception:  # an odd message is not shown; the recording still has it
            self.stats["unconvertible"] += 1
            data = None
        if len(self._cache) >= 1024:
            self._cache.clear()
        self._cache[key] = (msg, data)
        return data

    def _unix_ns(self, msg: Any) -> int:
        t = getattr(msg, "t", None)
        if not isinstance(t, float | int) or not math.isfinite(t):
            t = self.clock.now()
        return max(0, self.clock.to_unix_ns(t))

    async def _pump(self, client: _Client) -> None:
        """Take what is queued, send what the client subscribed to at the rate allowed, then yield."""
        assert client.sub is not None
        ws, loop, limit = client.ws, asyncio.get_running_loop(), self.cfg.max_write_buffer
        while True:
            batch = [await client.sub.get(), *client.sub.drain()]
            now = loop.time()
            frames: list[bytes] = []
            for topic, msg in batch:
                for ch in self.by_topic.get(topic, ()):
                    sids = [sid for sid, cid in client.subs.items() if cid == ch.id]
                    if not sids:
                        continue
                    if now - client.last_sent.get(ch.id, -math.inf) < self._min_interval - 1e-9:
                        self.stats["throttled"] += 1
                        continue
                    ns = self._unix_ns(msg)
                    data = self._payload(ch, msg, ns)
                    if data is None:
                        continue
                    transport = ws.transport
                    if transport is not None and transport.get_write_buffer_size() > limit:
                        self.stats["dropped_slow"] += 1
                        continue
                    client.last_sent[ch.id] = now
                    frames.extend(struct.pack("<BIQ", MESSAGE_DATA, sid, ns) + data for sid in sids)
            for f in frames:
                await ws.send(f)
            self.stats["sent"] += len(frames)
            await asyncio.sleep(0)


def _uint32(v: Any) -> TypeGuard[int]:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**32
