"""The socket's accept loop, by hand: a connection costs nothing until the gate has admitted it.

``asyncio.start_unix_server`` gives every connection a transport, a stream reader, a writer and
a task before any code of ours sees it; a process connecting in a loop then fills the loop with
thousands of them (measured: 1,000 tasks still queued a second after a 3 s flood, RSS +30 MB).
Here the listening socket is read with ``add_reader``: at most ``ACCEPT_BATCH`` connections per
loop iteration, each one's peer credentials read at once, and only an admitted one becomes a
stream. A refused one waits, without a task, in a small room (``ROOM`` sockets, ``WAIT_S`` each)
for its first line: an ``estop`` there is still served, anything else gets one canned refusal
and the socket is closed. When the room is full the connection is refused at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)  # Linux ≥ 4.13; Python has no constant
# accepts per loop iteration: small, so that under a connect flood the loop still turns every
# millisecond or so and the other clients' requests (an e-stop) wait one short batch, not 32
ACCEPT_BATCH = 4
ROOM = 64
WAIT_S = 0.25
FIRST_LINE_MAX = 65536


@dataclass(frozen=True, slots=True)
class Peer:
    pid: int
    uid: int
    gid: int
    groups: tuple[int, ...]


_UCRED = struct.Struct("3i")


def peer_credentials(sock: socket.socket, groups: bool = True) -> Peer:
    """(pid, uid, gid, supplementary gids) of the peer at connect time.

    ``groups=False`` skips the second call: the gate decides on pid and uid alone, and a refused
    connection of a flood should cost as little as possible."""
    try:
        pid, uid, gid = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
    except OSError:
        return Peer(-1, -1, -1, ())
    return Peer(pid, uid, gid, peer_groups(sock, gid) if groups else (gid,))


def peer_groups(sock: socket.socket, gid: int) -> tuple[int, ...]:
    with contextlib.suppress(OSError):
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * 256)
        return (gid, *struct.unpack(f"{len(raw) // 4}I", raw))
    return (gid,)


@dataclass
class _Waiting:
    sock: socket.socket
    peer: Peer
    why: str
    buf: bytearray = field(default_factory=bytearray)
    timer: asyncio.TimerHandle | None = None


class Listener:
    def __init__(self, path: Path, admit: Callable[[Peer], str], serve: Callable[[socket.socket, Peer], None],
                 serve_first_line: Callable[[socket.socket, Peer, bytes, str], None],
                 refusal: Callable[[str], bytes], backlog: int = 1024) -> None:
        self.path = path
        self.admit = admit
        self.serve = serve
        self.serve_first_line = serve_first_line
        self.refusal = refusal
        self.backlog = backlog
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._room: dict[int, _Waiting] = {}
        self._refusals: dict[str, bytes] = {}
        self.accepted = 0
        self.refused = 0
        self.refused_at_once = 0

    def start(self, mode: int = 0o660) -> None:
        """Bind under a private name, set the mode, listen, then rename into place.

        The path appears only once it accepts, with its final mode: a client (or a unit's
        ``ExecStartPost`` waiting for the file) never meets a socket that refuses connections or is
        briefly open to the umask's default.
        """
        self._loop = asyncio.get_running_loop()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        staging = self.path.with_name(f".{self.path.name}.{os.getpid()}")
        try:
            with contextlib.suppress(FileNotFoundError):
                staging.unlink()
            s.bind(str(staging))
            os.chmod(staging, mode)
            s.listen(self.backlog)
            s.setblocking(False)
            os.replace(staging, self.path)
        except OSError:
            s.close()
            with contextlib.suppress(OSError):
                staging.unlink()
            raise
        self._sock = s
        self._loop.add_reader(s.fileno(), self._on_ready)

    def serving(self) -> bool:
        return self._sock is not None

    def close(self) -> None:
        if self._sock is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None
        for fd in list(self._room):
            self._close_waiting(fd)

    def _on_ready(self) -> None:
        assert self._sock is not None
        for _ in range(ACCEPT_BATCH):  # then yield: the next batch comes on the next loop iteration
            try:
                conn, _addr = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # EMFILE and the like: try again on the next iteration
                return
            peer = peer_credentials(conn, groups=False)
            why = self.admit(peer)
            if not why:
                self.accepted += 1
                self.serve(conn, dataclasses.replace(peer, groups=peer_groups(conn, peer.gid)))
                continue
            self.refused += 1
            conn.setblocking(False)
            if len(self._room) >= ROOM:
                self.refused_at_once += 1
                self._refuse(conn, why)
                continue
            self._wait(conn, peer, why)

    # ---- the waiting room: refused connections, read for one line -----------------------------------
    def _wait(self, conn: socket.socket, peer: Peer, why: str) -> None:
        w = _Waiting(conn, peer, why)
        if self._read_first(w):  # a flooder has closed already, or the line is there: no room needed
            return
        assert self._loop is not None
        fd = conn.fileno()
        self._room[fd] = w
        self._loop.add_reader(fd, self._on_waiting, fd)
        w.timer = self._loop.call_later(WAIT_S, self._expire, fd)

    def _on_waiting(self, fd: int) -> None:
        w = self._room.get(fd)
        if w is not None:
            self._read_first(w, registered=True)

    def _read_first(self, w: _Waiting, registered: bool = False) -> bool:
        """Read what the refused peer sent; True once it is dealt with (served or refused)."""
        try:
            chunk = w.sock.recv(FIRST_LINE_MAX - len(w.buf))
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            chunk = b""
        w.buf += chunk
        nl = w.buf.find(b"\n")
        if nl < 0 and chunk and len(w.buf) < FIRST_LINE_MAX:
            return False
        if registered:
            self._forget(w.sock.fileno())
        line = bytes(w.buf[: nl + 1 if nl >= 0 else len(w.buf)])
        if b'"estop"' in line:
            w.sock.setblocking(True)
            self.serve_first_line(w.sock, w.peer, line, w.why)
        else:
            self._refuse(w.sock, w.why)
        return True

    def _expire(self, fd: int) -> None:
        w = self._room.get(fd)
        if w is not None:
            self._forget(fd)
            self._refuse(w.sock, w.why)

    def _forget(self, fd: int) -> None:
        w = self._room.pop(fd, None)
        if w is None or self._loop is None:
            return
        with contextlib.suppress(Exception):
            self._loop.remove_reader(fd)
        if w.timer is not None:
            w.timer.cancel()

    def _close_waiting(self, fd: int) -> None:
        w = self._room.get(fd)
        self._forget(fd)
        if w is not None:
            w.sock.close()

    def _refuse(self, conn: socket.socket, why: str) -> None:
        reply = self._refusals.get(why)
        if reply is None:  # one JSON encoding per distinct reason, not per refused connection
            if len(self._refusals) >= 256:
                self._refusals.clear()
            reply = self._refusals[why] = self.refusal(why)
        with contextlib.suppress(OSError):
            conn.send(reply, socket.MSG_DONTWAIT)
        conn.close()

