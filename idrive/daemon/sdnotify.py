"""sd_notify by hand (libraries.md §6): one datagram per message to ``$NOTIFY_SOCKET``.

~15 lines rather than the ``sdnotify`` package, which keeps one socket open and hides every
error. A leading ``@`` names an abstract socket. Outside systemd (no ``NOTIFY_SOCKET``) every call
is a no-op that returns False.

What the daemon promises systemd, and how:

- ``READY=1`` only once the HAL self-test has passed (``Supervisor.wait_ready``: every device
  reported) *and* the RPC socket listens;
- ``WATCHDOG=1`` only from the supervisor's tick (an ``on_tick`` hook), at half of
  ``WATCHDOG_USEC``, and only while every health check passes (RPC server serving, recorder
  alive...). A blocked tick, a dead loop or a failed check means no ping, and systemd restarts us;
- ``STATUS=`` the FSM state (and reasons) whenever it changes;
- ``STOPPING=1`` when a stop begins.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Mapping
from typing import Any

import structlog

log = structlog.get_logger("idrive.sdnotify")


def notify_address(env: Mapping[str, str] | None = None) -> str | None:
    addr = (env if env is not None else os.environ).get("NOTIFY_SOCKET")
    if not addr:
        return None
    return "\0" + addr[1:] if addr.startswith("@") else addr


def sd_notify(state: str, env: Mapping[str, str] | None = None) -> bool:
    """Send one notification; False outside systemd or when the socket is gone (never raises)."""
    addr = notify_address(env)
    if addr is None:
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.connect(addr)
            s.sendall(state.encode())
    except OSError as exc:
        log.warning("sd_notify_failed", error=str(exc))
        return False
    return True


def watchdog_interval(env: Mapping[str, str] | None = None) -> float | None:
    """Seconds between pings (half of ``WATCHDOG_USEC``), or None if the watchdog is off for us."""
    e = env if env is not None else os.environ
    usec = e.get("WATCHDOG_USEC")
    if not usec:
        return None
    pid = e.get("WATCHDOG_PID")
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None


class Notifier:
    """The daemon's side of Type=notify. ``on_tick`` goes into ``Supervisor.on_tick``."""

    def __init__(self, env: Mapping[str, str] | None = None,
                 send: Callable[[str], bool] | None = None) -> None:
        self.env = dict(env if env is not None else os.environ)
        self._send = send or (lambda s: sd_notify(s, self.env))
        self.interval = watchdog_interval(self.env)
        self.checks: list[tuple[str, Callable[[], bool]]] = []
        self.enabled = notify_address(self.env) is not None
        self.ready_sent = False
        self.pings = 0
        self.withheld: dict[str, int] = {}  # failed check -> ticks without a ping because of it
        self._last_ping = -1e18
        self._last_status = ""

    def send(self, state: str) -> bool:
        return self._send(state) if self.enabled else False

    def ready(self, status: str = "") -> None:
        self.ready_sent = True
        self.send("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> None:
        text = text.replace("\n", " ")
        if text != self._last_status:
            self._last_status = text
            self.send(f"STATUS={text}")

    def stopping(self, status: str = "stopping") -> None:
        self.send(f"STOPPING=1\nSTATUS={status}")

    def add_check(self, name: str, fn: Callable[[], bool]) -> None:
        self.checks.append((name, fn))

    def failed_checks(self) -> list[str]:
        bad = []
        for name, fn in self.checks:
            try:
                ok = fn()
            except Exception:
                ok = False
            if not ok:
                bad.append(name)
        return bad

    def on_tick(self, sup: Any) -> None:
        """From the supervisor's tick: STATUS on change; WATCHDOG=1 when due and healthy."""
        st = sup.fsm.state.value
        reasons = "; ".join(sup.fsm.reasons)
        self.status(f"{st}: {reasons}" if reasons else (st if sup.ready else f"{st} (waiting for devices)"))
        if self.interval is None or not self.ready_sent:
            return
        now = sup.now()
        if now - self._last_ping < self.interval:
            return
        bad = self.failed_checks()
        if bad:
            for name in bad:
                self.withheld[name] = self.withheld.get(name, 0) + 1
            return
        self._last_ping = now
        self.pings += 1
        self.send("WATCHDOG=1")
