"""The operator page: a touch-screen console for the field, served by the daemon (``[operator]``).

``http://127.0.0.1:8766/`` serves three static files (``operator_static/``: HTML, CSS, plain JS,
shipped as package data and read once at start); ``/rpc`` is a WebSocket that speaks the unix
socket's JSON-RPC, one request or reply per text frame. The bridge is no second API: each browser
is a session of the ``RpcServer`` itself (``RpcServer.open_session``), so it has the socket's method
table, role checks, e-stop-first rule, request budget and, above all, the same lease table: a
mission started from the page is leased to that page, ``idrive ctl`` must ``lease.take`` it, and a
closed tab lets the lease run out and the mission pause.

**Roles.** A browser has no ``SO_PEERCRED``; its role is decided once, at the handshake:

- on loopback, opened by a loopback name (``127.0.0.1``, ``localhost``, ``[::1]``), the role of the
  user behind the connection, found in the kernel's socket table (``idrive.daemon.webpeer``) and
  mapped by ``rpc.uid_roles`` / ``gid_roles`` exactly as on the socket: the tablet's kiosk user gets
  what it would get from ``idrive ctl``, not more;
- with the configured ``operator.token`` (``?token=`` on ``/rpc``; the page takes it from its URL's
  ``#token=`` once and keeps it), at least ``operator.token_role`` — the only way in from the LAN;
- otherwise (a LAN browser without the token or with a wrong one, a loopback peer whose uid cannot
  be found or that used a LAN name, a browser whose user holds its share of ``max_clients``): role
  ``none``, which is e-stop only. Seats are the RPC server's (``idrive.daemon.seats``), counted by uid
  with the socket's and the live view's: a user without the operator role holds at most half of the
  pages and never the last ``rpc.reserved_slots``; one over its share of the e-stop-only pages too is
  closed (1013) with the reason. E-stop is the one request every client may send (DESIGN.md §9):
  the page's red button must stop the robot even on a tablet whose token was lost; stopping is
  always safe, and nothing else is served to such a peer.

Cross-site WebSocket hijacking and DNS rebinding: a browser lets any web page open a WebSocket to
127.0.0.1, with the tablet user's rights under the loopback rule, and a rebinding page reads what it
fetches. So every request, the page's files and ``/rpc`` alike, token or not, must name a served
``Host``, and ``/rpc`` must come with a served ``Origin`` (``idrive.daemon.admission``: the rule is
the live view's too); the uid table counts only for a loopback peer that used a loopback name.

**Why the ``websockets`` package** (already the live view's dependency) rather than aiohttp or
starlette with uvicorn: the page needs three static files and one WebSocket endpoint, which
``websockets`` serves on the front loop through ``process_request`` with no new dependency (aiohttp
brings multidict, yarl, frozenlist, aiosignal and C extensions; uvicorn wants its own server life cycle
and signal handlers inside a daemon that already has both). It is one more task on the front, as the
live view is: the control loop (its own thread on the tablet) is reached only through the
``ControlPort`` by the RPC methods, so a browser's requests cost the front, never a tick; static
files are served from memory, so no request touches the disk.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import time
from collections import deque
from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

import structlog
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from idrive.config.front import ROLE_RANK, OperatorConfig, RpcConfig
from idrive.daemon.admission import RefusalLog, Served, Verdict, shown
from idrive.daemon.listener import Peer
from idrive.daemon.webpeer import is_loopback_peer, loopback_owner
from idrive.wire.jsonrpc import notification

if TYPE_CHECKING:
    from idrive.daemon.server import RpcServer
    from idrive.daemon.surface import Session

log = structlog.get_logger("idrive.operator")
WS_LOGGER = logging.getLogger("idrive.operator.ws")

RPC_PATH = "/rpc"
ESTOP_SLOTS = 4  # browsers over max_clients still get a connection for the e-stop, up to this many more
STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/index.html": ("index.html", "text/html; charset=utf-8"),
          "/style.css": ("style.css", "text/css; charset=utf-8"),
          "/app.js": ("app.js", "text/javascript; charset=utf-8")}
CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
       "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


def load_static() -> dict[str, tuple[bytes, str]]:
    """The page's files, read once (package data: a wheel install has them too)."""
    root = resources.files("idrive.daemon") / "operator_static"
    return {path: (root.joinpath(name).read_bytes(), ctype) for path, (name, ctype) in STATIC.items()}


def _response(status: int, reason: str, body: bytes, ctype: str = "text/plain; charset=utf-8") -> Response:
    headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))), ("Cache-Control", "no-cache"),
                       ("X-Content-Type-Options", "nosniff"), ("Referrer-Policy", "no-referrer"),
                       ("Content-Security-Policy", CSP), ("Connection", "close")])
    return Response(status, reason, headers, body)


class WsWriter:
    """What a ``Session`` needs of a stream writer, on a WebSocket: each line one text frame.

    ``write`` never waits (the RPC server's telemetry pump calls it): frames queue here, counted in
    ``get_write_buffer_size`` with the socket's own buffer, so a browser that does not read loses
    telemetry and is cut off by the same rules as a socket client."""

    def __init__(self, ws: ServerConnection) -> None:
        self.ws = ws
        self._queue: deque[bytes] = deque()
        self._bytes = 0
        self._wake = asyncio.Event()
        self._closing = False

    @property
    def transport(self) -> WsWriter:
        return self

    def get_write_buffer_size(self) -> int:
        t = self.ws.transport
        return self._bytes + (t.get_write_buffer_size() if t is not None else 0)

    def write(self, data: bytes) -> None:
        if self._closing:
            return
        for line in data.split(b"\n"):
            if line:
                self._queue.append(line)
                self._bytes += len(line)
        self._wake.set()

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        self._closing = True
        self._wake.set()

    async def wait_closed(self) -> None:
        return None

    async def pump(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._queue:
                line = self._queue.popleft()
                self._bytes -= len(line)
                await self.ws.send(line, text=True)
            if self._closing:
                await self.ws.close()
                return


@dataclass(frozen=True, slots=True)
class Admission:
    role: str
    uid: int
    groups: tuple[int, ...]
    why: str  # why the role is what it is (shown on the page)
    by_token: bool = False


class OperatorServer:
    """Serves the page and its bridge until cancelled; ``run`` it as one of the front's tasks."""

    def __init__(self, rpc: RpcServer, cfg: OperatorConfig, rpc_cfg: RpcConfig | None = None) -> None:
        self.rpc = rpc
        self.cfg = cfg
        self.rpc_cfg = rpc_cfg or rpc.cfg
        self.static = load_static()
        self.sessions: dict[int, Session] = {}
        self.bound_port: int | None = None
        self.listening = asyncio.Event()
        self.stats = {"connections": 0, "pages": 0, "refused_http": 0, "estop_only": 0, "bad_token": 0}
        self._token = cfg.token.get_secret_value().encode() if cfg.token is not None else None
        self.served = self._served(cfg.port)
        self._refused = RefusalLog(log, "operator_refused")

    def _served(self, port: int) -> Served:
        return Served("operator", port, server_names=self.cfg.server_names, listen_host=self.cfg.host,
                      origin_required=True)

    def summary(self) -> dict[str, Any]:
        return {"clients": len(self.sessions), "port": self.bound_port, **self.stats}

    async def run(self) -> None:
        await self.rpc.listening.wait()  # the sessions are the RPC server's
        cfg = self.cfg
        try:
            server = await serve(self._handle, cfg.host, cfg.port, process_request=self._http,
                                 max_size=self.rpc_cfg.max_request_bytes, compression=None, close_timeout=1.0,
                                 logger=WS_LOGGER, server_header="idrive")
        except OSError as exc:  # the robot drives without its page: said once, plainly
            log.error("operator_unavailable", host=cfg.host, port=cfg.port, error=exc.strerror or str(exc))
            return
        self.bound_port = server.sockets[0].getsockname()[1] if server.sockets else cfg.port
        self.served = self._served(self.bound_port)
        self.listening.set()
        host = f"[{cfg.host}]" if ":" in cfg.host else cfg.host
        log.info("operator_listening", url=f"http://{host}:{self.bound_port}/", token=self._token is not None)
        try:
            await asyncio.Future()  # until cancelled
        finally:
            server.close()
            with contextlib.suppress(Exception):
                async with asyncio.timeout(2.0):
                    await server.wait_closed()

    # ---- HTTP: the static files, and the checks before a WebSocket handshake -----------------------
    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        path = urlsplit(request.path).path
        # the page's own files: no Origin on a navigation or a plain <script>; a foreign Host, refused all the same
        verdict = self.served.check(request.headers, origin_required=path == RPC_PATH)
        if not verdict.ok:
            self.stats["refused_http"] += 1
            self._refused(str(connection.remote_address), verdict, path)
            return _response(403, "Forbidden", verdict.reason.encode("utf-8", "backslashreplace") + b"\n")
        if path != RPC_PATH:
            hit = self.static.get(path)
            if hit is None:
                return _response(404, "Not Found", b"not found\n")
            self.stats["pages"] += 1
            return _response(200, "OK", *hit)
        if len(self.sessions) >= self.cfg.max_clients + ESTOP_SLOTS:
            self.stats["refused_http"] += 1
            return _response(503, "Service Unavailable", b"too many operator pages\n")
        return None

    def admission(self, remote: tuple[Any, ...] | None, sock: Any, query: str,
                  verdict: Verdict | None = None) -> Admission:
        """The role of a browser at the handshake (see the module's docstring); ``verdict`` is its
        admission by Host and Origin, whose ``loopback_host`` the uid table needs."""
        ip = str(remote[0]) if remote else ""
        role, uid, why, by_token = "none", -1, "", False
        groups: tuple[int, ...] = ()
        if is_loopback_peer(ip) and (verdict is None or not verdict.loopback_host):
            name = shown(verdict.host if verdict else None)
            why = f"loopback, but by the name {name}: your user's role needs http://127.0.0.1 (or the token)"
        elif is_loopback_peer(ip):
            owner = loopback_owner(sock)
            if owner is None:
                why = "the user behind this loopback connection could not be found"
            else:
                uid, groups = owner.uid, owner.groups
                role = self.rpc_cfg.role_for(uid, groups, self.rpc.own_uid)
                why = f"loopback, uid {uid}"
        else:
            why = f"from {ip}: no token (operator.token)"
        sent = parse_qs(query).get("token", [None])[0]
        if sent is not None:
            if self._token is not None and hmac.compare_digest(sent.encode(), self._token):
                by_token = True
                if ROLE_RANK[self.cfg.token_role] > ROLE_RANK[role]:
                    role, why = self.cfg.token_role, f"token, from {ip}"
            else:
                self.stats["bad_token"] += 1
                log.warning("operator_bad_token", remote=ip)
                if role == "none":
                    why = f"from {ip}: wrong token"
        return Admission(role, uid, groups, why, by_token)

    # ---- one browser ---------------------------------------------------------------------------------
    async def _handle(self, ws: ServerConnection) -> None:
        self.stats["connections"] += 1
        request = ws.request
        verdict = self.served.check(request.headers, origin_required=True) if request is not None else None
        adm = self.admission(ws.remote_address, ws.transport.get_extra_info("socket"),
                             urlsplit(request.path).query if request is not None else "", verdict)
        role, why, pool = self.rpc.seats.page(adm.uid, adm.role, self.cfg.max_clients, ESTOP_SLOTS)
        if not pool:  # its user holds its share of the pages, the e-stop-only ones too
            log.warning("operator_refused", remote=str(ws.remote_address), reason=why)
            with contextlib.suppress(Exception):
                await ws.close(1013, why[:120])
            return
        if role != adm.role:
            adm = Admission(role, adm.uid, adm.groups, why, adm.by_token)
        if adm.role == "none":
            self.stats["estop_only"] += 1
        writer = WsWriter(ws)
        remote = ws.remote_address
        where = f"{remote[0]}:{remote[1]}" if remote else "?"
        session = self.rpc.open_session(Peer(-1, adm.uid, -1, adm.groups), adm.role, writer,
                                        f"operator page from {where} ({adm.why})", pool=pool)
        if adm.role == "none":
            session.why_none = f"this page has no role ({adm.why})"
        self.sessions[session.id] = session
        sender = asyncio.get_running_loop().create_task(writer.pump(), name=f"operator-send-{session.id}")
        writer.write(notification("session", {"client": session.id, "role": adm.role, "why": adm.why,
                                              "lease_s": self.rpc_cfg.lease_s,
                                              "token_accepted": adm.by_token}))
        try:
            async for frame in ws:
                line = frame.encode() if isinstance(frame, str) else bytes(frame)
                if not line.strip():
                    continue
                reply = await self.rpc.answer(session, line)
                if reply is not None:
                    writer.write(reply)
                if writer.get_write_buffer_size() > self.rpc_cfg.max_write_buffer:
                    log.warning("operator_page_not_reading", client=session.id, queued=writer.get_write_buffer_size())
                    break
                assert session.bucket is not None
                wait = session.bucket.charge(time.monotonic(), 0)
                if wait > 0:  # over rpc.rate_hz: its frames wait in its own socket, nobody else's
                    self.rpc.stats["throttled"] += 1
                    await asyncio.sleep(min(wait, 5.0))
                else:
                    await asyncio.sleep(0)
        except ConnectionClosed:
            pass
        except Exception as exc:  # one browser's trouble is a line in the log, never the daemon's
            log.warning("operator_page_failed", client=session.id, error=f"{type(exc).__name__}: {exc}")
        finally:
            self.sessions.pop(session.id, None)
            self.rpc.close_session(session)
            writer.close()
            await asyncio.wait({sender}, timeout=1.0)  # the last replies out, then the close
            sender.cancel()
