"""E-stop before any refusal, and seats shared by uid: the daemon's front under one user's crowd.

In-process on virtual time. Other users are stood in for on the socket by binding the client's end
to an abstract name ``idrive-test-uid-N-...``, which the listener's credentials function (injected
here; ``SO_PEERCRED`` would need root and ``setuid``) reads as uid N; on the web surfaces by the
kernel-table lookup (``loopback_owner``) patched to answer the uid the test says.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import json
import os
import socket
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

import idrive.daemon.operator as operator_mod
import idrive.daemon.seats as seats_mod
from idrive.daemon.listener import FIRST_REQUEST_MAX, ROOM, ROOM_PER_UID, Peer
from idrive.daemon.service import Daemon
from idrive.daemon.webpeer import TcpOwner
from idrive.wire.jsonrpc import AppError
from tests.daemon_helpers import raw_call, run_in_process, sim_cfg
from tests.test_live import SUBPROTOCOL, live_cfg, open_view
from tests.test_operator_bridge import Page, page_cfg

UID = os.getuid()
ESCAPED = b'{"jsonrpc":"2.0","id":8,"method":"\\u0065stop"}\n'
BATCH = b'[{"jsonrpc":"2.0","method":"status","id":1},{"jsonrpc":"2.0","method":"\\u0065stop","id":2}]\n'
_names = itertools.count()


def other_users(d: Daemon) -> None:
    """From now on a peer bound to ``\\0idrive-test-uid-N-...`` is uid N (gid N) to the daemon."""
    assert d.server is not None and d.server._listener is not None
    listener = d.server._listener
    real = listener.credentials

    def credentials(conn: socket.socket, groups: bool) -> Peer:
        peer = real(conn, groups)
        try:
            name = conn.getpeername()
        except OSError:
            return peer
        if isinstance(name, bytes) and name.startswith(b"\0idrive-test-uid-"):
            uid = int(name.split(b"-")[3])
            return dataclasses.replace(peer, uid=uid, gid=uid, groups=(uid,))
        return peer

    listener.credentials = credentials


def as_uid(path: Path, uid: int | None = None) -> socket.socket:
    """A connected socket, as uid ``uid`` (see ``other_users``) or as ourselves."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    if uid is not None:
        s.bind(f"\0idrive-test-uid-{uid}-{os.getpid()}-{next(_names)}".encode())
    s.connect(str(path))
    return s


class Conn:
    """One raw connection: lines out, reply lines in."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, path: Path, uid: int | None = None) -> Conn:
        return cls(*await asyncio.open_unix_connection(sock=as_uid(path, uid), limit=1 << 22))

    async def send(self, line: bytes) -> Any:
        """The reply to ``line``, or None when the daemon closes or says nothing for 2 s."""
        self.writer.write(line)
        await self.writer.drain()
        try:
            async with asyncio.timeout(2.0):
                got = await self.reader.readline()
        except (TimeoutError, ConnectionError):
            return None
        return json.loads(got) if got else None

    async def status(self, id_: Any = 1) -> Any:
        return await self.send(json.dumps({"jsonrpc": "2.0", "method": "status", "id": id_}).encode() + b"\n")

    def close(self) -> None:
        self.writer.close()


async def read_all(s: socket.socket, data: bytes = b"", wait: float = 1.0) -> list[Any]:
    reader, writer = await asyncio.open_unix_connection(sock=s, limit=1 << 22)
    out = []
    try:
        if data:
            writer.write(data)
            await writer.drain()
        while True:
            async with asyncio.timeout(wait):
                got = await reader.readline()
            if not got:
                break
            out.append(json.loads(got))
    except (TimeoutError, ConnectionError):
        pass
    finally:
        writer.close()
    return out


def estop_line(id_: Any, reason: str = "from the crowd") -> bytes:
    return json.dumps({"jsonrpc": "2.0", "method": "estop", "params": {"reason": reason}, "id": id_}).encode() + b"\n"


# ---- the waiting room ---------------------------------------------------------------------------------
def test_a_full_waiting_room_still_reads_and_executes_every_fresh_estop(tmp_path: Path) -> None:
    """Five viewers (each an uid) hold the slots and fill the room with connect-and-wait sockets; each
    of nine fresh e-stops from us connects, waits a moment in the full room, then sends: all run, all
    answered with their ids."""
    sock = tmp_path / "d.sock"
    users = list(range(2001, 2006))
    cfg = sim_cfg(**{"rpc.max_clients": 3, "rpc.uid_roles": {str(u): "viewer" for u in users}})

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.server is not None and d.server._listener is not None and d.sup is not None
        other_users(d)
        listener = d.server._listener
        # every slot: a viewer's, then two of ours (the reserved one among them)
        viewer = await Conn.open(sock, users[0])
        out: dict[str, Any] = {"held": [await viewer.status()]}
        mine, other = await Conn.open(sock), await Conn.open(sock)
        out["held"] += [await mine.status(), await other.status()]
        out["room"], out["room_by_uid"], out["replies"], out["states"] = [], [], [], []
        for k in range(9):
            waiters = [as_uid(sock, users[i % len(users)]) for i in range(ROOM + 16)]  # silent
            await asyncio.sleep(0.02)
            out["room"].append(len(listener._room))
            out["room_by_uid"].append(max(listener._room_uids.values()))
            fresh = as_uid(sock)  # us, over rpc.max_clients: it waits in the room for its line
            await asyncio.sleep(0.02)
            out["replies"].append(await read_all(fresh, estop_line(f"fresh-{k}")))
            out["states"].append(d.sup.state.value)
            await mine.send(b'{"jsonrpc":"2.0","method":"estop.reset","id":"r"}\n')
            if k == 0:  # the first viewer's oldest socket was pushed out, with a refusal
                out["evicted_reply"] = await read_all(waiters[0], wait=0.5)
            for w in waiters:
                w.close()
            await asyncio.sleep(0.3)  # the room's waits run out
        out["summary"] = d.server.summary()
        for c in (mine, other, viewer):
            c.close()
        return out

    out = run_in_process(cfg, sock, scenario)
    assert all("result" in r for r in out["held"])
    assert out["room"] == [ROOM] * 9 and max(out["room_by_uid"]) <= ROOM_PER_UID
    for k, reply in enumerate(out["replies"]):  # every one executed and answered with its own id
        assert len(reply) == 1 and reply[0]["id"] == f"fresh-{k}" and reply[0]["result"]["state"] == "ESTOP", reply
    assert out["states"] == ["ESTOP"] * 9
    assert out["summary"]["estops_over_cap"] == 9 and out["summary"]["room_evicted"] == 9 * (16 + 1)
    (refusal,) = out["evicted_reply"]
    assert refusal["error"]["code"] == AppError.TOO_MANY_CLIENTS and refusal["id"] is None
    assert "only estop is served" in refusal["error"]["message"]


def test_a_waiter_pushed_out_of_the_room_is_still_served_the_estop_it_sent(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.max_clients": 1, "rpc.uid_roles": {"2001": "viewer"}})

    async def scenario(d: Daemon) -> tuple[list[Any], str]:
        assert d.sup is not None
        other_users(d)
        mine = await Conn.open(sock)
        await mine.status()
        slow = as_uid(sock, 2001)  # half a line: it waits in the room
        slow.sendall(b'{"jsonrpc":"2.0","method":"estop","id":"slow",')
        await asyncio.sleep(0.02)
        slow.sendall(b'"params":{"reason":"slow"}}\n')
        crowd = [as_uid(sock, 2001) for _ in range(ROOM_PER_UID)]  # its own newer sockets push it out
        await asyncio.sleep(0.02)
        reply = await read_all(slow, wait=0.5)
        for c in crowd:
            c.close()
        mine.close()
        return reply, d.sup.state.value

    reply, state = run_in_process(cfg, sock, scenario)
    assert state == "ESTOP" and reply[0]["id"] == "slow" and reply[0]["result"]["state"] == "ESTOP"


# ---- what counts as an e-stop ---------------------------------------------------------------------------
@pytest.mark.parametrize("line", [ESCAPED, BATCH], ids=["escaped", "batch"])
@pytest.mark.parametrize("who", ["role none", "over the cap"])
def test_an_escaped_estop_alone_or_in_a_batch_is_executed(tmp_path: Path, who: str, line: bytes) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**({"rpc.uid_roles": {str(UID): "none"}} if who == "role none" else {"rpc.max_clients": 1}))

    async def scenario(d: Daemon) -> tuple[list[Any], str]:
        assert d.sup is not None
        held = await Conn.open(sock)  # over the cap: this one holds the only slot
        await held.status()
        reply = await raw_call(sock, line)
        held.close()
        return reply, d.sup.state.value

    reply, state = run_in_process(cfg, sock, scenario)
    assert state == "ESTOP"
    if line is ESCAPED:
        assert len(reply) == 1 and reply[0]["id"] == 8 and reply[0]["result"]["state"] == "ESTOP"
        return
    by_id = {r["id"]: r for r in reply[0]}
    assert by_id[2]["result"]["state"] == "ESTOP"
    refused = AppError.FORBIDDEN if who == "role none" else AppError.TOO_MANY_CLIENTS
    assert by_id[1]["error"]["code"] == refused  # the rest of the batch is not served


def test_canned_refusals_carry_the_request_id(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.uid_roles": {str(UID): "none"}, "rpc.max_clients": 1})

    async def scenario(d: Daemon) -> dict[str, Any]:
        held = await Conn.open(sock)  # role none, holding the only slot
        out = {"none": await held.status("abc"),
               "none_escaped_id": await held.send(b'{"jsonrpc":"2.0","method":"status","\\u0069d":7}\n'),
               "over_cap": await raw_call(sock, b'{"jsonrpc":"2.0","method":"status","id":5}\n'),
               "too_long": await raw_call(sock, b'{"jsonrpc":"2.0","method":"status","params":{"pad":"'
                                          + b"x" * FIRST_REQUEST_MAX + b'"},"id":6}\n')}
        held.close()
        return out

    out = run_in_process(cfg, sock, scenario)
    assert out["none"] == {"jsonrpc": "2.0", "id": "abc", "error": {
        "code": AppError.FORBIDDEN, "message": f"this client (uid {UID}) has no role: only estop is served"}}
    assert out["none_escaped_id"]["id"] == 7
    assert out["over_cap"] == [{"jsonrpc": "2.0", "id": 5, "error": {
        "code": AppError.TOO_MANY_CLIENTS, "message": "too many clients (rpc.max_clients = 1): only estop is served"}}]
    (too_long,) = out["too_long"]
    assert too_long["error"]["code"] == AppError.REQUEST_TOO_LARGE
    assert f"first request is over {FIRST_REQUEST_MAX} bytes" in too_long["error"]["message"]


# ---- seats by uid ---------------------------------------------------------------------------------------
async def admitted(sock: Path, uid: int, tries: int = 8) -> tuple[list[Conn], Any]:
    """Connect as ``uid`` until refused: the connections it got, and the refusal."""
    got: list[Conn] = []
    for i in range(tries):
        c = await Conn.open(sock, uid)
        reply = await c.status(100 + i)
        if "result" not in reply:
            c.close()
            return got, reply
        got.append(c)
    return got, None


def test_an_operator_gets_in_while_viewers_hold_their_whole_share(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.max_clients": 4, "rpc.uid_roles": {"2001": "viewer", "2002": "viewer", "2003": "operator"}})

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.sup is not None
        other_users(d)
        first, first_no = await admitted(sock, 2001)
        second, second_no = await admitted(sock, 2002)
        operator = await Conn.open(sock, 2003)
        out = {"first": len(first), "first_no": first_no, "second": len(second), "second_no": second_no,
               "operator": await operator.status(),
               "stop": await raw_call(sock, estop_line("v"))}  # ourselves: a maintainer, over the cap now
        out["viewer_stop"] = await read_all(as_uid(sock, 2001), estop_line("viewer over its share"))
        out["state"] = d.sup.state.value
        for c in (*first, *second, operator):
            c.close()
        return out

    out = run_in_process(cfg, sock, scenario)
    assert out["first"] == 2 and out["second"] == 1  # half of the 3 unreserved slots, then what is left
    assert out["first_no"]["id"] == 102 and out["first_no"]["error"]["code"] == AppError.TOO_MANY_CLIENTS
    assert "uid 2001 holds 2 of 4 clients (rpc.max_clients), its share" in out["first_no"]["error"]["message"]
    assert "the last 1 of 4 clients (rpc.max_clients) are kept for operators" in out["second_no"]["error"]["message"]
    assert out["operator"]["result"]["state"] == "IDLE"  # the reserved slot
    assert out["stop"][0]["result"]["state"] == "ESTOP"
    assert out["viewer_stop"][0]["result"]["state"] == "ESTOP" and out["state"] == "ESTOP"


def test_one_viewer_cannot_hold_every_page_and_socket_slot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    who = {"uid": 2001}
    monkeypatch.setattr(operator_mod, "loopback_owner", lambda sock: TcpOwner(who["uid"], (who["uid"],)))
    cfg = page_cfg(**{"rpc.uid_roles": {"2001": "viewer", "2003": "operator"}, "rpc.max_clients_per_uid": 3})

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.operator is not None and d.sup is not None
        other_users(d)
        pages = [await Page.open(d) for _ in range(4)]
        out: dict[str, Any] = {"roles": [p.session["role"] for p in pages], "why": pages[2].session["why"]}
        port = d.operator.bound_port
        ws = await connect(f"ws://127.0.0.1:{port}/rpc", origin=f"http://127.0.0.1:{port}")  # type: ignore[arg-type]
        try:
            await asyncio.wait_for(ws.recv(), 5.0)
            out["fifth"] = "served"
        except ConnectionClosed:
            out["fifth"] = (ws.close_code, ws.close_reason)
        sockets, no = await admitted(tmp_path / "d.sock", 2001)
        out["sockets"], out["socket_no"] = len(sockets), no
        who["uid"] = 2003
        op = await Page.open(d)
        out["operator"] = (op.session["role"], await op.call("status"))
        out["viewer_stop"] = await pages[3].call("estop", {"reason": "from the e-stop-only page"})
        out["state"] = d.sup.state.value
        for p in (*pages, op):
            await p.close()
        for c in sockets:
            c.close()
        return out

    out = run_in_process(cfg, tmp_path / "d.sock", scenario)
    assert out["roles"] == ["viewer", "viewer", "none", "none"]  # its share of 4 pages, then e-stop-only ones
    assert "uid 2001 holds 2 of 4 operator pages (operator.max_clients)" in out["why"]
    assert out["fifth"][0] == 1013 and "uid 2001 holds 2 of 4 e-stop-only operator pages" in out["fifth"][1]
    assert out["sockets"] == 1  # two pages and one socket: rpc.max_clients_per_uid over every surface
    assert "uid 2001 holds 3 connections over the socket, the operator page and the live view" in \
        out["socket_no"]["error"]["message"]
    assert out["operator"][0] == "operator" and out["operator"][1]["result"]["state"] == "IDLE"
    assert out["viewer_stop"]["result"]["state"] == "ESTOP" and out["state"] == "ESTOP"


def test_the_live_view_keeps_a_seat_for_an_operator(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    who = {"uid": 2001}
    monkeypatch.setattr(seats_mod, "loopback_owner", lambda sock: TcpOwner(who["uid"], ()))
    cfg = live_cfg(**{"rpc.uid_roles": {"2001": "viewer", "2002": "viewer"}, "live.max_clients": 4})

    async def refused(d: Daemon) -> tuple[Any, Any]:
        assert d.live is not None
        ws = await connect(f"ws://127.0.0.1:{d.live.bound_port}", subprotocols=[SUBPROTOCOL])  # type: ignore[list-item]
        first = json.loads(await ws.recv())
        await ws.wait_closed()
        return first, ws.close_code

    async def scenario(d: Daemon) -> dict[str, Any]:
        views = [(await open_view(d))[0] for _ in range(2)]
        out: dict[str, Any] = {"third": await refused(d)}
        who["uid"] = 2002
        views.append((await open_view(d))[0])
        out["last"] = await refused(d)
        who["uid"] = UID  # root or the daemon's own user: a maintainer
        ws, info, _ = await open_view(d)
        out["operator"] = info["op"]
        for v in (views[0], ws):
            await v.close()
        who["uid"] = 2001
        await asyncio.sleep(0.1)
        again, info2, _ = await open_view(d)  # the seat it gave back is its own again
        out["again"] = info2["op"]
        for v in (*views[1:], again):
            await v.close()
        return out

    out = run_in_process(cfg, tmp_path / "d.sock", scenario)
    third, code = out["third"]
    assert code == 1013 and "uid 2001 holds 2 of 4 live viewers (live.max_clients), its share" in third["message"]
    assert "the last 1 of 4 live viewers (live.max_clients) are kept for operators" in out["last"][0]["message"]
    assert out["operator"] == "serverInfo" and out["again"] == "serverInfo"
