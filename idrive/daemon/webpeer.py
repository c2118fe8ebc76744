"""Who is on the other end of a loopback TCP connection: its uid, from the kernel's socket table.

A unix socket tells the daemon its peer's uid (``SO_PEERCRED``); TCP does not. On one machine the
kernel still knows: ``/proc/net/tcp`` (and ``tcp6``) lists every socket of this network namespace
with its owner's uid, and the browser's end of a loopback connection is the entry whose local
address is our peer's and whose remote address is ours. So a browser on the tablet gets the role its
user would get on the socket (``RpcConfig.role_for``), and another local user gets no more than that.

Only for loopback peers that used a loopback name (``idrive.daemon.admission``'s ``loopback_host``:
a LAN name is the LAN's way in, and that is the token): a remote peer's socket is not in our table.
When the entry cannot be found (not Linux, the table unreadable, the client gone), the answer is
``None`` and the caller gives no role beyond the e-stop.
"""

from __future__ import annotations

import contextlib
import grp
import ipaddress
import os
import pwd
import socket
import struct
from dataclasses import dataclass
from pathlib import Path

PROC_NET = Path("/proc/net")
MAX_TABLE_BYTES = 16 << 20  # a table of ~100k sockets; beyond that, not read (a loopback lookup is a nicety)


@dataclass(frozen=True, slots=True)
class TcpOwner:
    uid: int
    groups: tuple[int, ...]


def _hex_addr(ip: str, port: int) -> tuple[str, str]:
    """An address as the kernel prints it in /proc/net/tcp[6]: 32-bit words in host order, in hex."""
    addr = ipaddress.ip_address(ip.split("%")[0])
    if addr.version == 4:
        words: tuple[int, ...] = struct.unpack("=I", addr.packed)
        table = "tcp"
    else:
        words = struct.unpack("=4I", addr.packed)
        table = "tcp6"
    return "".join(f"{w:08X}" for w in words) + f":{port:04X}", table


def _v4_mapped(ip: str) -> str | None:
    """``::ffff:127.0.0.1`` for ``127.0.0.1``: a dual-stack listener sees v4 peers in tcp6."""
    addr = ipaddress.ip_address(ip.split("%")[0])
    return f"::ffff:{addr}" if addr.version == 4 else None


def socket_owner_uid(peer: tuple[str, int], local: tuple[str, int], proc_net: Path = PROC_NET) -> int | None:
    """The uid owning the socket at ``peer`` that is connected to ``local`` (ours), or None."""
    candidates = [(peer, local)]
    mp, ml = _v4_mapped(peer[0]), _v4_mapped(local[0])
    if mp is not None and ml is not None:
        candidates.append(((mp, peer[1]), (ml, local[1])))
    for (pip, pport), (lip, lport) in candidates:
        want_local, table = _hex_addr(pip, pport)
        want_remote, _ = _hex_addr(lip, lport)
        path = proc_net / table
        try:
            if path.stat().st_size > MAX_TABLE_BYTES:
                continue
            text = path.read_text(encoding="ascii", errors="replace")
        except OSError:
            continue
        for line in text.splitlines()[1:]:
            cols = line.split()
            # sl local_address rem_address st tx:rx tr:when retrnsmt uid timeout inode ...
            if len(cols) >= 8 and cols[1] == want_local and cols[2] == want_remote:
                with contextlib.suppress(ValueError):
                    return int(cols[7])
    return None


def groups_of(uid: int) -> tuple[int, ...]:
    """The uid's primary and supplementary groups, from the user database (the socket reads the
    process's own; for a TCP peer the database is what there is)."""
    try:
        pw = pwd.getpwuid(uid)
    except KeyError:
        return ()
    with contextlib.suppress(OSError, KeyError):
        return tuple(os.getgrouplist(pw.pw_name, pw.pw_gid))
    return (pw.pw_gid, *(g.gr_gid for g in grp.getgrall() if pw.pw_name in g.gr_mem))


def loopback_owner(sock: socket.socket | None, proc_net: Path = PROC_NET) -> TcpOwner | None:
    """The user behind a loopback TCP connection (``sock`` is our end), or None when it is not known."""
    if sock is None:
        return None
    try:
        peer = sock.getpeername()
        local = sock.getsockname()
    except OSError:
        return None
    try:
        if not ipaddress.ip_address(str(peer[0]).split("%")[0]).is_loopback and not _mapped_loopback(peer[0]):
            return None
    except ValueError:
        return None
    uid = socket_owner_uid((str(peer[0]), int(peer[1])), (str(local[0]), int(local[1])), proc_net)
    if uid is None:
        return None
    return TcpOwner(uid, groups_of(uid))


def _mapped_loopback(ip: str) -> bool:
    addr = ipaddress.ip_address(ip.split("%")[0])
    return isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None and addr.ipv4_mapped.is_loopback


def is_loopback_peer(ip: str) -> bool:
    try:
        return ipaddress.ip_address(ip.split("%")[0]).is_loopback or _mapped_loopback(ip)
    except ValueError:
        return False
