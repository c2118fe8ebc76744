"""Who may talk to the daemon's browser-facing surfaces (the operator page, the live view): one rule.

A browser obeys whatever page it runs, and any page may point it at ``127.0.0.1``: a site the tablet's
browser visits can open a WebSocket to the daemon, and with DNS rebinding (``evil.example`` first
resolving to the site, then to 127.0.0.1 or the robot's LAN address) even read the page as if it were
its own. Two headers tell a server which page it is dealing with, and both are checked before any
handshake or page is served:

- ``Host``: the name the browser used. A rebinding page can only send its own name, so the daemon
  answers a request only when ``Host`` is exactly one it serves: ``localhost``, ``127.0.0.1``,
  ``[::1]``, the listen address when it is a specific one, and the names the config lists
  (``operator.server_names``, ``live.server_names``), each with the server's own port. Exact: one Host
  header, the port the server listens on, no trailing dot (``localhost.`` is another name to a
  resolver), no user info, no suffix (``127.0.0.1.evil.example``). Letter case is ignored, because host
  names are case-insensitive (RFC 4343): ``LOCALHOST`` names this machine as ``localhost`` does, a
  page cannot reach another machine by changing case, and every browser sends lower case anyway.
- ``Origin``: the page behind the request. Browsers always send it on a WebSocket handshake and a
  page cannot change it. When present it must be one of the served origins (``http://NAME:PORT`` for
  the served names above) or one the surface lets in (the live view's ``live.allowed_origins``; the
  desktop viewers' ``file://``, see ``idrive.daemon.live``). A surface may require it: the operator
  page does, since every browser sends it there and a client without one is not the page.

The token (``operator.token``) is no exception to the Host rule: it proves the person, not that the
page asking is ours, and a rebinding page in a browser that holds the token would otherwise borrow it.
A loopback peer's role from the kernel's uid table needs a loopback Host too (``Verdict.loopback_host``):
a LAN name that happens to resolve to this machine is the LAN's way in, and the LAN's way is the token.

A refused request gets HTTP 403 with the reason in one line and a journal line naming the Host and
Origin refused; a page hammering the daemon gets at most ``RefusalLog.burst`` lines per window, the
rest counted.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from websockets.datastructures import Headers
from websockets.http11 import Response

from idrive.config.front import is_loopback
from idrive.config.web import listen_names

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")
DESKTOP_ORIGINS = ("file://",)  # an Electron app's pages: Foxglove and Lichtblick desktop (see live.py)
SHOWN = 80  # characters of a refused header shown in the reply and the journal


def shown(value: str | None) -> str:
    """A header as it may be printed: cut short, anything odd escaped (headers arrive as any bytes)."""
    if value is None:
        return "(none)"
    return repr(value[:SHOWN]).encode("ascii", "backslashreplace").decode("ascii")


@dataclass(frozen=True, slots=True)
class Verdict:
    reason: str  # "" when admitted; else why not, in one line (the 403's body)
    host: str | None  # the Host header as sent (None: missing or repeated)
    origin: str | None
    loopback_host: bool = False  # the Host is a loopback name: a loopback peer's uid may give its role

    @property
    def ok(self) -> bool:
        return not self.reason


class Served:
    """The names and origins one surface answers to, fixed once its port is bound."""

    def __init__(self, surface: str, port: int, *, server_names: Iterable[str] = (), listen_host: str = "",
                 allowed_origins: Iterable[str] = (), origin_required: bool = False) -> None:
        self.surface = surface  # the config section: named in the refusals, where the fix goes
        self.port = port
        self.origin_required = origin_required
        names = dict.fromkeys([*LOOPBACK_NAMES, *listen_names(listen_host), *server_names])
        self.hosts: dict[str, bool] = {}  # Host value (lower case) -> it names a loopback address
        for name in names:
            loopback = is_loopback(name[1:-1] if name.startswith("[") else name)
            self.hosts[f"{name}:{port}"] = loopback
            if port == 80:  # a browser leaves out the scheme's default port
                self.hosts[name] = loopback
        self.origins = frozenset({f"http://{h}" for h in self.hosts} | set(allowed_origins))

    @property
    def names(self) -> list[str]:
        return list(self.hosts)

    def check(self, headers: Headers, origin_required: bool | None = None) -> Verdict:
        """Admit or refuse one request by its Host and Origin headers (see the module's docstring);
        ``origin_required`` overrides the surface's own rule for one path."""
        required = self.origin_required if origin_required is None else origin_required
        hosts = headers.get_all("Host")
        if len(hosts) != 1:
            what = "no Host header" if not hosts else f"{len(hosts)} Host headers"
            return Verdict(f"{what}: one is required, naming this server", None, None)
        host = hosts[0]
        loopback = self.hosts.get(host.lower())
        origins = headers.get_all("Origin")
        origin = origins[0] if len(origins) == 1 else None
        if loopback is None:
            return Verdict(f"Host {shown(host)} is not a name this server serves (a DNS-rebinding page is "
                           f"refused; names of the network go in {self.surface}.server_names)", host, origin)
        if len(origins) > 1:
            return Verdict(f"{len(origins)} Origin headers: a browser sends one", host, None)
        if origin is None:
            if required:
                return Verdict("no Origin header: a browser sends one; open the page from this server", host, None)
            return Verdict("", host, None, loopback)
        if origin.lower() not in self.origins:
            return Verdict(f"cross-origin request from {shown(origin)} refused: open the page from this server"
                           + ("" if self.origin_required else f" or list it in {self.surface}.allowed_origins"),
                           host, origin)
        return Verdict("", host, origin, loopback)


def forbidden(reason: str, headers: Iterable[tuple[str, str]] = ()) -> Response:
    """HTTP 403 with the reason as a line of plain text, and the connection closed."""
    body = reason.encode("utf-8", "backslashreplace") + b"\n"
    return Response(403, "Forbidden", Headers([("Content-Type", "text/plain; charset=utf-8"),
                                               ("Content-Length", str(len(body))), ("Connection", "close"),
                                               *headers]), body)


class RefusalLog:
    """A journal line per refused request, at most ``burst`` per ``window_s``; the rest are counted and the
    count goes with the next line written: a page retrying in a loop does not fill the journal."""

    def __init__(self, log: Any, event: str, burst: int = 10, window_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.log = log
        self.event = event
        self.burst = burst
        self.window_s = window_s
        self.clock = clock
        self._window_start = -float("inf")
        self._in_window = 0
        self.suppressed = 0

    def __call__(self, remote: str, verdict: Verdict, path: str = "") -> None:
        now = self.clock()
        if now - self._window_start >= self.window_s:
            self._window_start, self._in_window = now, 0
        if self._in_window >= self.burst:
            self.suppressed += 1
            return
        self._in_window += 1
        extra = {"suppressed": self.suppressed} if self.suppressed else {}
        self.suppressed = 0
        where = path.split("?", 1)[0][:SHOWN]  # never the query: it may hold the token
        self.log.warning(self.event, remote=remote, path=where, host=shown(verdict.host),
                         origin=shown(verdict.origin), reason=verdict.reason, **extra)
