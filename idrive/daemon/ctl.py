"""``idrive ctl``: a small JSON-RPC client for the daemon's socket, for people and scripts.

``idrive ctl [--socket PATH] METHOD [key=value ...]``: each value is parsed as JSON where it can be
(``cycles=3`` is a number, ``steps='[{"maneuver":"straight","cycles":1}]'`` a list), otherwise
taken as a string (``reason=person in the row``). The result is printed as JSON; an error goes to
stderr as ``error CODE: message`` and the exit code is 1 (2 for bad arguments, 5 when the daemon
cannot be reached or does not answer; 3 when a held motion ends in FAULT or ESTOP: idrive.errors.Exit).

ctl returns as soon as the daemon has accepted the call. A motion method (``mission.start``...)
makes this client the lease holder; once ctl has gone, the daemon pauses the motion after
``rpc.lease_s`` (it is a dead man's switch), which ctl says on stderr. ``--wait`` holds the lease:
ctl stays connected, sends ``heartbeat`` and prints the status at each state change until the
motion is over (IDLE, PAUSED, FAULT, ESTOP); Ctrl-C then pauses the mission (the lease runs out).
Options may come anywhere on the line (``idrive ctl mission.start steps=... --wait``).

``idrive ctl watch``: a live status line from ``/status`` telemetry.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import os
import pwd
import socket
import struct
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from idrive.errors import Exit

EXIT_RPC_ERROR = Exit.FAILED
EXIT_USAGE = Exit.USAGE
EXIT_UNREACHABLE = Exit.UNREACHABLE
EXIT_MISSION = Exit.MISSION
MOTION = {"mission.start", "mission.resume", "maneuver.straight", "maneuver.turn", "slide.move",
          "spike.set", "tool.set"}


class CtlError(Exception):
    def __init__(self, code: int, message: str, exit_code: int = EXIT_RPC_ERROR) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.exit_code = exit_code


def client_socket_path(override: str | None = None) -> Path:
    """--socket, else $IDRIVE_SOCKET, else the service's /run/idrive/idrive.sock if it exists, else
    the path ``idrive run`` uses by default for this user."""
    if override:
        return Path(override)
    if os.environ.get("IDRIVE_SOCKET"):
        return Path(os.environ["IDRIVE_SOCKET"])
    service = Path("/run/idrive/idrive.sock")
    if service.exists():
        return service
    from idrive.daemon.service import default_socket_path

    return default_socket_path()


def parse_params(items: list[str]) -> dict[str, Any]:
    params: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise CtlError(0, f"parameter {item!r}: expected key=value", EXIT_USAGE)
        try:
            params[key] = json.loads(raw)
        except ValueError:
            params[key] = raw
    return params


SERVICE_USER = "idrive"  # systemd/idrive.service's User=


def user_name(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return "no such user"


def trusted_server_uids(extra: Iterable[int] = ()) -> set[int]:
    """Root, this user, the service user if it exists, ``$IDRIVE_TRUST_UIDS`` and ``extra``."""
    uids = {0, os.getuid(), *extra}
    with contextlib.suppress(KeyError):
        uids.add(pwd.getpwnam(SERVICE_USER).pw_uid)
    for part in os.environ.get("IDRIVE_TRUST_UIDS", "").split(","):
        if part.strip().isdigit():
            uids.add(int(part))
    return uids


def server_uid(writer: asyncio.StreamWriter) -> int | None:
    """The uid of the process that listens on the other end (SO_PEERCRED at connect)."""
    sock = writer.get_extra_info("socket")
    try:
        _pid, uid, _gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                              struct.calcsize("3i")))
    except (OSError, AttributeError):
        return None
    return int(uid)


def _blocking_connect(path: str, patience_s: float) -> socket.socket:
    """A blocking connect that waits at most ``patience_s`` for room in the accept queue."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sec = max(0.001, patience_s)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, struct.pack("ll", int(sec), int(sec % 1 * 1e6)))
        s.connect(path)  # EAGAIN once SO_SNDTIMEO has passed with the queue still full
    except BaseException:
        s.close()
        raise
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, struct.pack("ll", 0, 0))
    s.setblocking(False)
    return s


class Client:
    """One connection; requests are answered in order, telemetry notifications are queued."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer
        self._ids = itertools.count(1)
        self.notifications: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._pending: dict[Any, asyncio.Future[dict[str, Any]]] = {}
        self._task = asyncio.get_running_loop().create_task(self._read())

    @classmethod
    async def connect(cls, path: str | Path, limit: int = 1 << 22, trust_uids: Iterable[int] = (),
                      patience_s: float = 2.0) -> Client:
        """Connect, and check who serves the socket before sending it anything.

        A full accept queue (``EAGAIN``: another client is flooding the daemon) is retried for
        ``patience_s``: an e-stop must not fail because someone else is connecting in a loop.
        """
        try:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                # by hand, not open_unix_connection(path): asyncio takes a unix connect's EAGAIN (accept
                # queue full) for "in progress" and hands back a stream that was never connected
                sock.setblocking(False)
                sock.connect(str(path))
            except BlockingIOError:
                sock.close()
                # the accept queue is full: wait in the kernel's queue, as a flooder's blocking connect
                # does, rather than poll and lose every race to it (SO_SNDTIMEO bounds a unix connect)
                sock = await asyncio.to_thread(_blocking_connect, str(path), patience_s)
            except BaseException:
                sock.close()
                raise
            reader, writer = await asyncio.open_unix_connection(sock=sock, limit=limit)
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            raise CtlError(0, f"cannot connect to {path}: {exc.strerror} (is `idrive run` running?)",
                           EXIT_UNREACHABLE) from None
        except PermissionError:
            raise CtlError(0, f"cannot connect to {path}: permission denied (are you in the daemon's group?)",
                           EXIT_UNREACHABLE) from None
        except (BlockingIOError, TimeoutError):
            raise CtlError(0, f"cannot connect to {path}: the daemon's accept queue stayed full for "
                              f"{patience_s:g} s", EXIT_UNREACHABLE) from None
        uid = server_uid(writer)
        trusted = trusted_server_uids(trust_uids)
        if uid is not None and uid not in trusted:
            writer.close()
            raise CtlError(0, f"not trusting {path}: it is served by uid {uid} ({user_name(uid)}), which is "
                              f"neither root, you, nor the idrive service user; someone may be posing as the "
                              f"daemon (--trust-uid {uid} if that is in fact your daemon's user)",
                           EXIT_UNREACHABLE)
        return cls(reader, writer)

    async def _read(self) -> None:
        try:
            while line := await self.reader.readline():
                msg = json.loads(line)
                if isinstance(msg, dict) and "method" in msg:
                    self.notifications.put_nowait(msg)
                    continue
                fut = self._pending.pop(msg.get("id") if isinstance(msg, dict) else None, None)
                if fut is None and isinstance(msg, dict) and msg.get("id") is None and self._pending:
                    fut = self._pending.pop(next(iter(self._pending)))  # an error about an unreadable id
                if fut is not None and not fut.done():
                    fut.set_result(msg)
        except (ConnectionError, ValueError):
            pass
        finally:
            for fut in self._pending.values():
                if not fut.done():
                    fut.set_exception(CtlError(0, "the daemon closed the connection", EXIT_UNREACHABLE))
            self._pending.clear()

    async def call(self, method: str, params: dict[str, Any] | None = None, timeout: float = 10.0) -> Any:
        id_ = next(self._ids)
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[id_] = fut
        req: dict[str, Any] = {"jsonrpc": "2.0", "method": method, "id": id_}
        if params:
            req["params"] = params
        self.writer.write(json.dumps(req, separators=(",", ":")).encode() + b"\n")
        await self.writer.drain()
        try:
            async with asyncio.timeout(timeout):
                reply = await fut
        except TimeoutError:
            raise CtlError(0, f"no reply to {method} in {timeout} s", EXIT_UNREACHABLE) from None
        if "error" in reply:
            err = reply["error"]
            raise CtlError(err.get("code", 0), err.get("message", ""))
        return reply.get("result")

    async def close(self) -> None:
        self._task.cancel()
        with contextlib.suppress(Exception):
            self.writer.close()
            await self.writer.wait_closed()


def status_line(st: dict[str, Any]) -> str:
    def num(v: Any, fmt: str) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    step = st.get("step", -1)
    reasons = st.get("reasons") or []
    return (f"t={num(st.get('t'), '8.1f')}s {st.get('state', '?'):<7} {st.get('phase', ''):<12} "
            f"step {step + 1 if step is not None and step >= 0 else '-':>2} cycle {st.get('cycle', 0):>2} "
            f"slide {num(st.get('slide_m'), '5.3f')} m  x {num(st.get('x_m'), '6.2f')} y {num(st.get('y_m'), '6.2f')} "
            f"hdg {num(st.get('heading_deg'), '7.1f')}°  {num(st.get('power_w'), '5.1f')} W"
            + (f"  [{'; '.join(reasons)}]" if reasons else ""))


async def watch(client: Client, out: Any = sys.stdout, once: bool = False) -> int:
    tty = out.isatty()
    await client.call("subscribe", {"topics": ["/status"], "max_rate_hz": 10})
    st = await client.call("status")
    while True:
        line = status_line(st)
        out.write(("\r" + line[:200] + "\x1b[K") if tty else line + "\n")
        out.flush()
        if once:
            return 0
        note = await client.notifications.get()
        if note.get("method") == "telemetry":
            st = note["params"]["msg"]


async def hold(client: Client, lease_s: float, out: Any = None) -> int:
    """Heartbeat within the lease until the motion is over; print each state change (on stderr)."""
    out = out if out is not None else sys.stderr
    last = ""
    while True:
        st = await client.call("status")
        if st["state"] != last:
            out.write(status_line(st) + "\n")
            last = st["state"]
        moving = st["state"] == "RUNNING" or (st.get("rpc") or {}).get("motion_owner") is not None
        if not moving:
            return Exit.OK if st["state"] in ("IDLE", "PAUSED") else EXIT_MISSION
        await asyncio.sleep(lease_s / 4)


async def run_ctl(args: argparse.Namespace) -> int:
    if getattr(args, "wait", False) and getattr(args, "no_hold", False):
        raise CtlError(0, "--wait and --no-hold contradict each other: give one", EXIT_USAGE)
    path = client_socket_path(args.socket)
    client = await Client.connect(path, trust_uids=args.trust_uid or ())
    try:
        if args.method == "watch":
            return await watch(client)
        params = parse_params(args.params)
        result = await client.call(args.method, params, timeout=args.timeout)
        print(json.dumps(result, indent=None if args.compact else 2, sort_keys=True))
        if args.method in MOTION:
            lease = float((await client.call("heartbeat"))["lease_s"])
            if not args.wait:
                print(f"accepted; this client's lease ends now: the daemon pauses the motion in {lease:g} s unless a "
                      "client holds it (--wait holds it until the motion is over)", file=sys.stderr)
                return 0
            try:
                return await hold(client, lease)
            except asyncio.CancelledError:
                return 130
        return 0
    finally:
        await client.close()


def cmd_ctl(args: argparse.Namespace) -> int:
    try:
        return asyncio.run(run_ctl(args))
    except CtlError as exc:
        print(f"error {exc.code}: {exc.message}" if exc.code else f"error: {exc.message}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted: the daemon pauses the motion when this client's lease runs out", file=sys.stderr)
        return 130
