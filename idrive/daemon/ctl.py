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

``idrive ctl mission.start file=configs/missions/row.toml``: a mission file, read and validated
here, its steps sent (``mission_file``).

``idrive ctl watch``: a live status line from ``/status`` telemetry.

``idrive ctl estop`` does not give up on a busy daemon: a refused connection (no listener yet, a
full accept queue), a connection closed without an answer, a ``TOO_MANY_CLIENTS`` refusal (from a
daemon that refuses before reading) are retried, with a short back-off, on a fresh connection until
an answer comes or ``--timeout`` runs out. It exits 0 whenever the daemon reports ESTOP: an e-stop
whose reply is an error all the same (its data says the e-stop ran, or ``status`` says ESTOP) is a
stopped robot, said on stderr, not a failure.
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
    def __init__(self, code: int, message: str, exit_code: int = EXIT_RPC_ERROR, retry: bool = False) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.exit_code = exit_code
        self.retry = retry  # the daemon may answer on another try (refused, no answer): an e-stop tries again


TOO_MANY_CLIENTS = -32004  # idrive.wire.jsonrpc.AppError.TOO_MANY_CLIENTS (ctl imports nothing of the daemon's)
ESTOP_BACKOFF_S = (0.02, 0.05, 0.1, 0.2, 0.3)  # then 0.3 s between tries, until --timeout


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


def mission_file(method: str, params: dict[str, Any]) -> dict[str, Any]:
    """``mission.start file=PATH``: the mission file read and checked here, and its own steps (and
    field) sent, as the operator page sends a listed file's. The daemon never reads a path a client
    names; a bad file is a usage error (exit 2) naming the file and the field, before any connection.
    The steps' strokes are checked against the robot's by the daemon, which knows it."""
    if "file" not in params:
        return params
    if method != "mission.start":
        raise CtlError(0, f"file= (a mission file) is for mission.start, not {method}", EXIT_USAGE)
    rest = dict(params)
    path = Path(str(rest.pop("file")))
    if "steps" in rest or "field" in rest:
        raise CtlError(0, "give file= or steps= (and field=), not both", EXIT_USAGE)
    from idrive.control.mission import parse_mission
    from idrive.errors import InputError, read_toml

    try:
        data = read_toml(path)
        parse_mission(data, math.inf, str(path))
    except InputError as exc:
        raise CtlError(0, exc.report(), EXIT_USAGE) from None
    out: dict[str, Any] = {"name": rest.pop("name", data.get("name", path.stem)), "steps": data["steps"]}
    if data.get("field") is not None:
        out["field"] = data["field"]
    return {**out, **rest}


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
        except FileNotFoundError as exc:
            raise CtlError(0, f"cannot connect to {path}: {exc.strerror} (is `idrive run` running?)",
                           EXIT_UNREACHABLE) from None
        except ConnectionRefusedError as exc:  # a socket file with nobody listening: a daemon (re)starting
            raise CtlError(0, f"cannot connect to {path}: {exc.strerror} (is `idrive run` running?)",
                           EXIT_UNREACHABLE, retry=True) from None
        except PermissionError:
            raise CtlError(0, f"cannot connect to {path}: permission denied (are you in the daemon's group?)",
                           EXIT_UNREACHABLE) from None
        except (BlockingIOError, TimeoutError):
            raise CtlError(0, f"cannot connect to {path}: the daemon's accept queue stayed full for "
                              f"{patience_s:g} s", EXIT_UNREACHABLE, retry=True) from None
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
                    fut.set_exception(CtlError(0, "the daemon closed the connection", EXIT_UNREACHABLE, retry=True))
            self._pending.clear()

    async def call(self, method: str, params: dict[str, Any] | None = None, timeout: float = 10.0) -> Any:
        reply = await self.request(method, params, timeout)
        if "error" in reply:
            err = reply["error"]
            raise CtlError(err.get("code", 0), err.get("message", ""))
        return reply.get("result")

    async def request(self, method: str, params: dict[str, Any] | None = None, timeout: float = 10.0) -> dict[str, Any]:
        """The reply object as it came, error or result."""
        id_ = next(self._ids)
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[id_] = fut
        req: dict[str, Any] = {"jsonrpc": "2.0", "method": method, "id": id_}
        if params:
            req["params"] = params
        try:
            self.writer.write(json.dumps(req, separators=(",", ":")).encode() + b"\n")
            await self.writer.drain()
            async with asyncio.timeout(timeout):
                return await fut
        except TimeoutError:
            raise CtlError(0, f"no reply to {method} in {timeout:g} s", EXIT_UNREACHABLE, retry=True) from None
        except ConnectionError:
            raise CtlError(0, "the daemon closed the connection", EXIT_UNREACHABLE, retry=True) from None
        finally:
            self._pending.pop(id_, None)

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


async def watch(client: Client, out: Any = None, once: bool = False) -> int:
    out = out if out is not None else sys.stdout  # the one in force now, not at import (a redirect, a test)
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


async def estop(path: str | Path, params: dict[str, Any] | None, timeout: float, trust_uids: Iterable[int] = (),
                err: Any = None) -> dict[str, Any]:
    """``idrive ctl estop``: e-stop, trying again on a fresh connection until the daemon answers or
    ``timeout`` runs out; the robot's e-stop as the daemon reports it (CtlError when it does not)."""
    err = err if err is not None else sys.stderr
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    last = "no answer"
    for attempt in itertools.count():
        if attempt:
            await asyncio.sleep(min(ESTOP_BACKOFF_S[min(attempt - 1, len(ESTOP_BACKOFF_S) - 1)],
                                    max(0.0, deadline - loop.time())))
        left = deadline - loop.time()
        if left <= 0:
            break
        try:
            client = await Client.connect(path, trust_uids=trust_uids, patience_s=min(2.0, left))
        except CtlError as exc:
            if not exc.retry:
                raise
            last = exc.message
            continue
        try:
            try:
                reply = await client.request("estop", params, timeout=max(0.05, deadline - loop.time()))
            except CtlError as exc:  # closed without a word, or silent: try again
                last = exc.message
                continue
            if "result" in reply:
                return dict(reply["result"])
            error = reply.get("error") or {}
            if error.get("code") == TOO_MANY_CLIENTS:  # refused before it was read: not an answer to it
                last = f"error {error.get('code')}: {error.get('message', '')}"
                continue
            ran = (error.get("data") or {}).get("estop") if isinstance(error.get("data"), dict) else None
            state = ran.get("state") if isinstance(ran, dict) else await _state_of(client, path, trust_uids)
            if state == "ESTOP":
                err.write(f"the daemon reports ESTOP; its reply to the estop was error {error.get('code')}: "
                          f"{error.get('message', '')}\n")
                return dict(ran) if isinstance(ran, dict) else {"state": "ESTOP"}
            raise CtlError(error.get("code", 0), error.get("message", ""))
        finally:
            await client.close()
    raise CtlError(0, f"no answer to estop from {path} in {timeout:g} s (last: {last})", EXIT_UNREACHABLE)


async def _state_of(client: Client, path: str | Path, trust_uids: Iterable[int]) -> str | None:
    """The robot's state now: on this connection, else on a fresh one (the first may be closed); None if
    neither answers."""
    try:
        return str((await client.call("status", timeout=2.0))["state"])
    except (CtlError, KeyError, TypeError):
        pass
    try:
        other = await Client.connect(path, trust_uids=trust_uids, patience_s=1.0)
    except CtlError:
        return None
    try:
        return str((await other.call("status", timeout=2.0))["state"])
    except (CtlError, KeyError, TypeError):
        return None
    finally:
        await other.close()


async def run_ctl(args: argparse.Namespace) -> int:
    if getattr(args, "wait", False) and getattr(args, "no_hold", False):
        raise CtlError(0, "--wait and --no-hold contradict each other: give one", EXIT_USAGE)
    path = client_socket_path(args.socket)
    if args.method == "estop":
        result = await estop(path, parse_params(args.params), args.timeout, args.trust_uid or ())
        print(json.dumps(result, indent=None if args.compact else 2, sort_keys=True))
        return 0
    params = mission_file(args.method, parse_params(args.params)) if args.method != "watch" else {}
    client = await Client.connect(path, trust_uids=args.trust_uid or ())
    try:
        if args.method == "watch":
            return await watch(client)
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
