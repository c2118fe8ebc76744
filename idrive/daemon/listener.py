"""The socket's accept loop, by hand: a connection costs nothing until the gate has admitted it.

``asyncio.start_unix_server`` gives every connection a transport, a stream reader, a writer and
a task before any code of ours sees it; a process connecting in a loop then fills the loop with
thousands of them (measured: 1,000 tasks still queued a second after a 3 s flood, RSS +30 MB).
Here the listening socket is read with ``add_reader``: at most ``ACCEPT_BATCH`` connections per
loop iteration, each one's peer credentials read at once, and only an admitted one becomes a
stream.

**A refused connection is never refused an e-stop.** Refused (over ``rpc.max_clients``, over its
uid's share, connecting too fast), it is read for its first request within a small budget, at most
``FIRST_REQUEST_MAX`` bytes and ``WAIT_S`` seconds, without a task: at once if the line is there
already (``idrive ctl estop`` sends as it connects), else in a *waiting room* of ``ROOM`` sockets.
That line is parsed as JSON (``idrive.wire.jsonrpc.first_look``: ``"\\u0065stop"`` and an e-stop
inside a batch are e-stops too) and, if it holds an ``estop``, served (the e-stop runs, is answered,
the connection closes); anything else gets one canned refusal carrying the request's id, then the
close. The room itself cannot be taken: one uid holds at most ``ROOM_PER_UID`` of its places, and a
newcomer never finds it full. When a uid is over its places, or the room is full, the oldest idle
waiter of the uid holding the most places is evicted (read one last time: an e-stop it sent is still
served) and the newcomer takes its place. A flood of connect-and-wait sockets therefore only pushes
out its own, and an e-stop from anyone else is always read.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import socket
import stat
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from idrive.wire.jsonrpc import first_look

SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)  # Linux ≥ 4.13; Python has no constant
# accepts per loop iteration: small, so that under a connect flood the loop still turns every
# millisecond or so and the other clients' requests (an e-stop) wait one short batch, not 32
ACCEPT_BATCH = 4
ROOM = 64
ROOM_PER_UID = 16  # a quarter of the room: a connect-and-wait flood from one user pushes out its own sockets
WAIT_S = 0.25
# the first request of a refused connection: an e-stop with the longest reason (cut to 500 characters),
# or a batch of a few dozen requests holding one; json.loads of it costs ~50 µs at most
FIRST_REQUEST_MAX = 8192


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


def check_socket_path(path: Path) -> None:
    """The socket's place is ours: refuse before anything starts, rather than serve a squatter's path.

    - its directory is created 0700 if missing; an existing one must not be writable by others
      unless it is sticky and owned by root or us (``/tmp``), and must be owned by root or us;
    - a socket already there that another user made is refused (someone may be posing as the
      daemon), a live one of ours means another daemon; a dead one of ours is removed.
    """
    d = path.parent
    if not d.exists():
        d.mkdir(mode=0o700, parents=True)
    st = d.stat()
    me = os.getuid()
    if st.st_uid not in (0, me):
        raise OSError(f"directory {d} belongs to uid {st.st_uid}, not to root or this user (uid {me}): "
                      "another user could replace the socket")
    if st.st_mode & stat.S_IWOTH and not (st.st_mode & stat.S_ISVTX):
        raise OSError(f"directory {d} is world-writable without the sticky bit: anyone could replace "
                      "the socket; use a private directory (e.g. $XDG_RUNTIME_DIR/idrive)")
    try:
        lst = path.lstat()
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(lst.st_mode):
        raise OSError(f"{path} exists and is not a socket: not removing it")
    if lst.st_uid != me:
        raise OSError(f"{path} is a socket made by uid {lst.st_uid}, not by this daemon's user "
                      f"(uid {me}): refusing to serve where someone else may be posing as the daemon")
    _remove_stale(path)


def _remove_stale(path: Path) -> None:
    """A socket file left by a dead daemon is removed; a live one (or a non-socket) is an error."""
    try:
        st = path.lstat()
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise OSError(f"{path} exists and is not a socket: not removing it")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except OSError:
        path.unlink(missing_ok=True)
        return
    finally:
        probe.close()
    raise OSError(f"{path}: another daemon is listening on this socket")


@dataclass
class _Waiting:
    sock: socket.socket
    peer: Peer
    why: str
    buf: bytearray = field(default_factory=bytearray)
    timer: asyncio.TimerHandle | None = None


class Listener:
    """``admit(peer)`` says '' or why not; ``serve`` takes an admitted socket, ``serve_first_line`` a refused
    one whose first request holds an e-stop; ``refusal(why, id, too_large)`` is the canned answer.

    ``groups_at_accept``: read the peer's supplementary groups before ``admit`` (the server asks for them
    when ``rpc.gid_roles`` can make a peer an operator); otherwise only an admitted peer's are read."""

    def __init__(self, path: Path, admit: Callable[[Peer], str], serve: Callable[[socket.socket, Peer], None],
                 serve_first_line: Callable[[socket.socket, Peer, bytes, str], None],
                 refusal: Callable[[str, Any, bool], bytes], backlog: int = 1024,
                 groups_at_accept: bool = False) -> None:
        self.path = path
        self.admit = admit
        self.serve = serve
        self.serve_first_line = serve_first_line
        self.refusal = refusal
        self.backlog = backlog
        self.groups_at_accept = groups_at_accept
        # who connected: SO_PEERCRED; a test stands in other users here (setuid needs root)
        self.credentials: Callable[[socket.socket, bool], Peer] = peer_credentials
        self.wait_s = WAIT_S
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._room: dict[int, _Waiting] = {}
        self._room_uids: dict[int, int] = {}  # uid -> places it holds in the room
        self._refusals: dict[str, bytes] = {}
        self.accepted = 0
        self.refused = 0
        self.evicted = 0  # waiters pushed out of the room to make place for a newer connection
        self.estops_served = 0  # refused connections whose first request was an e-stop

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
            peer = self.credentials(conn, self.groups_at_accept)
            why = self.admit(peer)
            if not why:
                self.accepted += 1
                if not self.groups_at_accept:
                    peer = dataclasses.replace(peer, groups=peer_groups(conn, peer.gid))
                self.serve(conn, peer)
                continue
            self.refused += 1
            conn.setblocking(False)
            self._wait(conn, peer, why)

    # ---- the waiting room: refused connections, read for their first request -----------------------
    def _wait(self, conn: socket.socket, peer: Peer, why: str) -> None:
        w = _Waiting(conn, peer, why)
        if self._read_first(w):  # a flooder has closed already, or the line is there: no room needed
            return
        assert self._loop is not None
        self._make_room(peer.uid)
        fd = conn.fileno()
        self._room[fd] = w
        self._room_uids[peer.uid] = self._room_uids.get(peer.uid, 0) + 1
        self._loop.add_reader(fd, self._on_waiting, fd)
        w.timer = self._loop.call_later(self.wait_s, self._expire, fd)

    def _make_room(self, uid: int) -> None:
        """A place for a newcomer of ``uid``: its own oldest waiter goes if it holds its share of the room,
        else, in a full room, the oldest of the uid holding the most places. Idle ones (nothing sent) go first."""
        if self._room_uids.get(uid, 0) >= ROOM_PER_UID:
            victim_uid = uid
        elif len(self._room) >= ROOM:
            victim_uid = max(self._room_uids, key=self._room_uids.__getitem__)
        else:
            return
        fds = [fd for fd, w in self._room.items() if w.peer.uid == victim_uid]
        fd = next((f for f in fds if not self._room[f].buf), fds[0])
        w = self._room[fd]
        self._forget(fd)
        self.evicted += 1
        if not self._read_first(w):  # its last read: an e-stop it has sent is still served
            self._refuse(w.sock, w.why)

    def _on_waiting(self, fd: int) -> None:
        w = self._room.get(fd)
        if w is not None:
            self._read_first(w, registered=True)

    def _read_first(self, w: _Waiting, registered: bool = False) -> bool:
        """Read what the refused peer sent; True once it is dealt with (its e-stop served, or refused)."""
        try:
            chunk = w.sock.recv(FIRST_REQUEST_MAX + 1 - len(w.buf))
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            chunk = b""
        w.buf += chunk
        if w.buf[:1].isspace():  # blank lines before the request, as on an open connection
            del w.buf[: len(w.buf) - len(w.buf.lstrip())]
        nl = w.buf.find(b"\n")
        if nl < 0 and chunk and len(w.buf) <= FIRST_REQUEST_MAX:
            return False
        if registered:
            self._forget(w.sock.fileno())
        if nl < 0 and len(w.buf) > FIRST_REQUEST_MAX:
            self._refuse(w.sock, w.why, too_large=True)
            return True
        line = bytes(w.buf[: nl + 1] if nl >= 0 else w.buf)
        look = first_look(line, FIRST_REQUEST_MAX)
        if look.estop:
            self.estops_served += 1
            self.serve_first_line(w.sock, w.peer, line, w.why)
        else:
            self._refuse(w.sock, w.why, look.id)
        return True

    def _expire(self, fd: int) -> None:
        w = self._room.get(fd)
        if w is not None:
            self._forget(fd)
            self._refuse(w.sock, w.why)

    def _forget(self, fd: int) -> None:
        w = self._room.pop(fd, None)
        if w is None:
            return
        n = self._room_uids.get(w.peer.uid, 0) - 1
        if n > 0:
            self._room_uids[w.peer.uid] = n
        else:
            self._room_uids.pop(w.peer.uid, None)
        if self._loop is None:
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

    def _refuse(self, conn: socket.socket, why: str, id_: Any = None, too_large: bool = False) -> None:
        if id_ is not None or too_large:
            reply = self.refusal(why, id_, too_large)
        else:  # one JSON encoding per distinct reason, not per refused connection of a flood
            cached = self._refusals.get(why)
            if cached is None:
                if len(self._refusals) >= 256:
                    self._refusals.clear()
                cached = self._refusals[why] = self.refusal(why, None, False)
            reply = cached
        with contextlib.suppress(OSError):
            conn.send(reply, socket.MSG_DONTWAIT)
            # what it sent past its first request, out of the way: a socket closed with unread bytes resets
            # the peer's end, which may then lose the refusal it has not read yet
            conn.recv(1 << 16, socket.MSG_DONTWAIT)
        conn.close()

