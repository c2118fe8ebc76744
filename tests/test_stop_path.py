"""The stop path nothing can starve: e-stops that always land and answer, budgets, leases.

In-process on virtual time (front and control share one loop there), except the last tests, which
run the daemon as on the tablet: the control loop on its own thread, on real time.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest

from idrive.daemon.ctl import Client, CtlError
from idrive.daemon.service import Daemon
from tests.daemon_helpers import raw_call, run_in_process, sim_cfg

UID = str(os.getuid())
ESTOP = {"jsonrpc": "2.0", "method": "estop"}


def line(obj: Any) -> bytes:
    return json.dumps(obj).encode() + b"\n"


async def state(d: Daemon) -> str:
    assert d.sup is not None
    return d.sup.state.value


async def reset(c: Client) -> None:
    await c.call("estop.reset")


def test_an_estop_inside_a_batch_runs_first_and_stops_the_robot(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        batch = [{"jsonrpc": "2.0", "method": "status", "id": i} for i in range(50)]
        batch.insert(40, {**ESTOP, "params": {"reason": "in the batch"}, "id": "stop"})
        replies = (await raw_call(sock, line(batch)))[0]
        assert d.sup is not None
        # too large a batch: refused as a whole, but its e-stop lands all the same
        c = await Client.connect(sock)
        await reset(c)
        big = [{"jsonrpc": "2.0", "method": "status", "id": i} for i in range(150)] + [{**ESTOP, "id": "late"}]
        big_reply = (await raw_call(sock, line(big)))[0]
        after_big = await state(d)
        await c.close()
        return {"first": replies[0], "n": len(replies), "big": big_reply, "after_big": after_big,
                "reasons": d.sup.fsm.reasons}

    out = run_in_process(sim_cfg(), sock, scenario)
    assert out["n"] == 51
    assert out["first"]["id"] == "stop" and out["first"]["result"]["state"] == "ESTOP"
    assert out["after_big"] == "ESTOP"
    assert [r.get("id") for r in out["big"]] == ["late", None]
    assert out["big"][1]["error"]["code"] == -32600
    assert "batch too large (151 requests; rpc.max_batch is 100)" in out["big"][1]["error"]["message"]


@pytest.mark.parametrize(("params", "note"), [
    ({"reason": 1}, "reason not usable (int)"),
    ({"reason": ""}, "reason not usable (empty)"),
    ({"reason": "x" * 900}, "reason cut to 500 characters"),
    ({"reason": "ok", "why": "unknown key"}, "ignored params: why"),
    (["positional", 2, 3], "2 more positional"),
    ({"reason": None}, "reason not usable (NoneType)"),
])
def test_malformed_estop_params_still_stop_the_robot(tmp_path: Path, params: Any, note: str) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> tuple[dict[str, Any], str]:
        reply = (await raw_call(sock, line({**ESTOP, "params": params, "id": 7})))[0]
        return reply, await state(d)

    reply, st = run_in_process(sim_cfg(), sock, scenario)
    assert st == "ESTOP"
    assert reply["id"] == 7 and reply["result"]["state"] == "ESTOP"
    assert note in reply["result"]["note"]
    assert all(len(r) <= 500 for r in reply["result"]["reasons"])


@pytest.mark.parametrize("raw_id", [b"NaN", b"Infinity", b"-Infinity", b"1e999", b"1" * 400, b'"\\ud800"',
                                    b'"' + b"x" * 300 + b'"'])
def test_ids_jsonrpc_does_not_allow_are_answered_with_a_null_id(tmp_path: Path, raw_id: bytes) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> tuple[list[Any], list[Any], str]:
        status = await raw_call(sock, b'{"jsonrpc":"2.0","method":"status","id":' + raw_id + b"}\n")
        stop = await raw_call(sock, b'{"jsonrpc":"2.0","method":"estop","id":' + raw_id + b"}\n")
        return status, stop, await state(d)

    status, stop, st = run_in_process(sim_cfg(), sock, scenario)
    assert len(status) == 1 and status[0]["id"] is None and status[0]["error"]["code"] == -32600
    assert len(stop) == 1 and stop[0]["id"] is None and stop[0]["error"]["code"] == -32600
    assert stop[0]["error"]["data"]["estop"]["state"] == "ESTOP"  # the robot stopped all the same
    assert st == "ESTOP"


def test_deep_nesting_and_surrogates_are_answered_and_the_daemon_lives(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> list[Any]:
        out = await raw_call(sock, b"[" * 3000 + b"\n")
        out += await raw_call(sock, b'{"jsonrpc":"2.0","method":"\\ud800","id":1}\n')
        out += await raw_call(sock, line({"jsonrpc": "2.0", "method": "status", "id": 2}))
        return out

    out = run_in_process(sim_cfg(), sock, scenario)
    assert out[0]["error"]["code"] in (-32700, -32600) and "nested too deeply" in out[0]["error"]["message"]
    assert out[1]["error"]["code"] == -32601 and out[1]["id"] == 1
    assert out[2]["result"]["state"] == "IDLE"


def test_a_peer_with_role_none_gets_estop_only_and_is_not_parsed(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.uid_roles": {UID: "none"}})

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.server is not None
        batch = b"[" + b",".join([b"{}"] * 21000) + b"]\n"
        refused = await raw_call(sock, batch)
        requests_seen = d.bus.counts["/rpc/request"]
        stats = dict(d.server.stats)
        stopped = await raw_call(sock, line({**ESTOP, "id": 1}))
        return {"refused": refused, "stats": stats, "stopped": stopped, "state": await state(d),
                "requests_seen": requests_seen}

    out = run_in_process(cfg, sock, scenario)
    assert out["refused"] == [{"jsonrpc": "2.0", "error": {
        "code": -32001, "message": f"this client (uid {UID}) has no role: only estop is served"}, "id": None}]
    assert out["stats"]["forbidden_unparsed"] == 1
    assert out["requests_seen"] == 0  # not parsed, not recorded request by request
    assert out["stopped"][0]["result"]["state"] == "ESTOP" and out["state"] == "ESTOP"


def test_a_flooding_client_is_slowed_to_its_rate_and_the_others_are_not(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.rate_hz": 50.0, "rpc.burst": 20.0})

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.server is not None
        _r, w = await asyncio.open_unix_connection(str(sock))
        w.write(b'{"jsonrpc":"2.0","method":"heartbeat"}\n' * 400)  # notifications: no replies
        await w.drain()
        await asyncio.sleep(2.0)
        throttled = d.server.stats["throttled"]
        other = await Client.connect(sock)
        t0 = d.sup.now() if d.sup else 0.0
        await other.call("estop", {"reason": "from the other client"})
        waited = (d.sup.now() if d.sup else 0.0) - t0
        await other.close()
        w.close()
        return {"throttled": throttled, "waited": waited}

    out = run_in_process(cfg, sock, scenario)
    assert out["throttled"] >= 1  # 400 requests at 50/s with a burst of 20: it had to wait
    assert out["waited"] < 0.05  # the other client's e-stop did not queue behind it


def test_leases_only_the_holder_renews_and_another_takes_it_explicitly(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        a = await Client.connect(sock)
        b = await Client.connect(sock)
        await a.call("maneuver.straight", {"cycles": 3})
        out: dict[str, Any] = {}
        await b.call("mission.pause", {"reason": "b pauses"})  # a pause is not motion: allowed
        with pytest.raises(CtlError) as refused:
            await b.call("mission.resume")
        out["resume_by_b"] = (refused.value.code, refused.value.message)
        out["release_by_b"] = await _error(b, "lease.release")
        out["take"] = await b.call("lease.take")
        note = await asyncio.wait_for(a.notifications.get(), 5.0)
        out["note"] = note
        out["resume_by_b_now"] = (await b.call("mission.resume"))["state"]
        with pytest.raises(CtlError) as refused_a:
            await a.call("mission.resume")
        out["a_after"] = refused_a.value.message
        for _ in range(8):  # only b renews: a's heartbeats do not keep b's lease
            await asyncio.sleep(0.5)
            await a.call("heartbeat")
        out["state_after_silence_of_b"] = await state(d)
        assert d.server is not None
        out["stats"] = dict(d.server.stats)
        await a.close()
        await b.close()
        return out

    out = run_in_process(sim_cfg(), sock, scenario)
    assert out["resume_by_b"][0] == -32008 and "lease.take" in out["resume_by_b"][1]
    assert out["release_by_b"][0] == -32008
    assert out["take"]["held"] is True and out["take"]["previous"] != out["take"]["holder"]
    assert out["note"]["method"] == "lease.lost" and out["note"]["params"]["holder"] == out["take"]["holder"]
    assert out["resume_by_b_now"] == "RUNNING"
    assert "took this client's lease" in out["a_after"]
    assert out["state_after_silence_of_b"] == "PAUSED"
    assert out["stats"]["lease_taken"] == 1 and out["stats"]["lease_expired"] == 1


async def _error(c: Client, method: str) -> tuple[int, str]:
    with pytest.raises(CtlError) as info:
        await c.call(method)
    return info.value.code, info.value.message


def test_estop_reasons_are_bounded_and_counted(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(sock)
        for i in range(300):
            await c.call("estop", {"reason": f"{i % 40:02d} " + "r" * 490})
        st = await c.call("status")
        await c.close()
        return st

    st = run_in_process(sim_cfg(), sock, scenario)
    assert len(st["reasons"]) == 16
    assert st["reasons"][0].startswith("00 ")  # the first, which latched the stop, is kept
    assert sum(st["reason_counts"].values()) <= 300 and max(st["reason_counts"].values()) >= 7
    assert all(len(r) <= 300 for r in st["reasons"])


# ---- the socket: trusted both ways -----------------------------------------------------------------
needs_root = pytest.mark.skipif(os.getuid() != 0, reason="needs root to make a socket as another user")
OTHER_UID = 65534


def _squat(path: Path) -> int:
    """A process of another user listening on ``path`` that answers anything with a fake e-stop reply;
    returns its pid (killed by the caller). Forked, not executed: that user may not read our Python."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(r)
            os.setgid(OTHER_UID)
            os.setuid(OTHER_UID)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.bind(str(path))
            s.listen(4)
            os.write(w, b"1")
            while True:
                conn, _ = s.accept()
                conn.sendall(b'{"jsonrpc":"2.0","result":{"state":"ESTOP"},"id":1}\n')
                conn.close()
        finally:
            os._exit(0)
    os.close(w)
    ok = os.read(r, 1)
    os.close(r)
    assert ok == b"1", "the squatter could not listen"
    return pid


@needs_root
def test_a_squatted_socket_is_refused_by_the_daemon_and_by_ctl(tmp_path: Path) -> None:
    d = Path(tempfile.mkdtemp(prefix="idrive-squat-"))  # under /tmp: reachable by the other user
    os.chmod(d, 0o1777)  # like /tmp: world-writable, sticky
    sock = d / "idrive.sock"
    pid = _squat(sock)
    try:
        daemon = Daemon(sim_cfg(), sock, env={})
        with pytest.raises(Exception) as refused:
            asyncio.run(daemon.main())
        assert "made by uid 65534" in str(refused.value)

        async def ctl() -> str:
            with pytest.raises(CtlError) as info:
                await Client.connect(sock)
            return info.value.message

        msg = asyncio.run(ctl())
        assert "not trusting" in msg and "uid 65534" in msg
    finally:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
        shutil.rmtree(d, ignore_errors=True)
    # a world-writable directory without the sticky bit is refused outright
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    os.chmod(open_dir, 0o777)
    with pytest.raises(Exception) as refused_dir:
        asyncio.run(Daemon(sim_cfg(), open_dir / "idrive.sock", env={}).main())
    assert "world-writable without the sticky bit" in str(refused_dir.value)


def test_the_default_socket_is_in_a_private_directory(tmp_path: Path) -> None:
    from idrive.daemon.service import default_socket_path

    assert default_socket_path({"XDG_RUNTIME_DIR": "/run/user/1000"}) == Path("/run/user/1000/idrive/idrive.sock")
    assert default_socket_path({"RUNTIME_DIRECTORY": "/run/idrive"}) == Path("/run/idrive/idrive.sock")
    fallback = default_socket_path({})
    assert fallback.parent != Path("/tmp") and fallback.name == "idrive.sock"


# ---- as on the tablet: the control loop on its own thread -----------------------------------------
def test_a_front_that_hogs_its_loop_does_not_stop_the_control_ticks(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def main() -> dict[str, Any]:
        d = Daemon(sim_cfg(), sock, env={}, threaded=True)
        task = asyncio.get_running_loop().create_task(d.main())
        await asyncio.wait_for(d.wait_ready(), 60)
        assert d.sup is not None
        c = await Client.connect(sock)
        st = await c.call("status")
        ticks0 = d.sup.tick_count
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:  # the front's loop held for a second, in pure Python
            sum(range(1000))
        ticks = d.sup.tick_count - ticks0
        t1 = time.perf_counter()
        stop = await c.call("estop", {"reason": "threaded"})
        estop_s = time.perf_counter() - t1
        timing = await c.call("control.timing")
        await c.close()
        t2 = time.monotonic()
        d.request_stop("test over")
        code = await task
        assert d.control_thread is not None
        return {"threaded": st["control"]["threaded"], "ticks": ticks, "stop": stop, "code": code,
                "estop_s": estop_s, "timing": timing, "stop_s": time.monotonic() - t2,
                "control_alive": d.control_thread.is_alive()}

    out = asyncio.run(main())
    assert out["threaded"] is True and out["code"] == 0
    # a stop reaches the control loop and ends it (the group's cancel once cancelled the hand-off
    # instead: the control loop ran on, its safe stop never asked for, until a 10 s join gave up)
    assert not out["control_alive"] and out["stop_s"] < 5.0
    assert out["ticks"] >= 5  # 10 Hz: ~10 ticks in that second on a quiet machine; none if they shared a loop
    assert out["stop"]["state"] == "ESTOP"
    assert out["estop_s"] < 2.0
    timing = out["timing"]  # the lateness is measured, and the collector's pauses beside it
    assert timing["ticks"] >= out["ticks"] and 0.0 <= timing["tick_late_max_ms"] < 1000.0
    assert timing["by_second"] and all(late >= 0.0 for _sec, late in timing["by_second"])
    assert timing["gc"]["frozen_objects"] > 10_000  # start-up's objects out of every full collection
    assert len(timing["gc"]["collections"]) == 3 and timing["gc"]["total_pause_ms"] >= 0.0


def _full_queue(path: Path) -> tuple[socket.socket, list[socket.socket]]:
    """A listener that accepts nothing, its accept queue filled by blocked-out connects."""
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(path))
    srv.listen(0)
    fillers = []
    while True:  # a backlog of 0 still takes one or two on Linux
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.connect(str(path))
        except BlockingIOError:
            s.close()
            return srv, fillers
        fillers.append(s)


def test_ctl_waits_for_a_full_accept_queue_and_gets_a_real_connection(tmp_path: Path) -> None:
    """asyncio takes a unix connect's EAGAIN for "in progress" and returns a stream never connected;
    the client connects by hand, then waits in the kernel's queue (as a flooder's connect does)."""
    path = tmp_path / "q.sock"
    srv, fillers = _full_queue(path)

    async def scenario() -> tuple[float, int | None]:
        loop = asyncio.get_running_loop()
        loop.call_later(0.3, lambda: srv.accept()[0].close())  # room for one, 0.3 s later
        t0 = time.monotonic()
        c = await Client.connect(path, patience_s=5.0)
        waited = time.monotonic() - t0
        from idrive.daemon.ctl import server_uid

        uid = server_uid(c.writer)
        await c.close()
        return waited, uid

    try:
        waited, uid = asyncio.run(scenario())
    finally:
        for s in (*fillers, srv):
            s.close()
    assert 0.2 <= waited < 4.0
    assert uid == os.getuid()  # a connected stream: the listener's credentials, not "uid -1"


def test_ctl_gives_up_on_a_queue_that_stays_full_with_a_clear_message(tmp_path: Path) -> None:
    path = tmp_path / "q.sock"
    srv, fillers = _full_queue(path)
    try:
        with pytest.raises(CtlError) as info:
            asyncio.run(Client.connect(path, patience_s=0.3))
    finally:
        for s in (*fillers, srv):
            s.close()
    assert "accept queue stayed full for 0.3 s" in str(info.value)
