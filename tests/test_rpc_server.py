"""The RPC surface of the daemon, in-process on virtual time: roles, leases, refusals, telemetry,
caps, and bad input that must never take the daemon down."""

from __future__ import annotations

import asyncio
import json
import os
import stat
from pathlib import Path
from typing import Any

import pytest

from idrive.control.records import TOPIC_TRANSITION
from idrive.daemon.ctl import Client, CtlError
from idrive.daemon.service import Daemon
from idrive.wire.jsonrpc import TOPIC_RPC_REPLY, TOPIC_RPC_REQUEST
from tests.daemon_helpers import raw_call, run_in_process, sim_cfg

UID = str(os.getuid())


async def error_of(client: Client, method: str, params: dict[str, Any] | None = None) -> tuple[int, str]:
    with pytest.raises(CtlError) as info:
        await client.call(method, params)
    return info.value.code, info.value.message


async def until(pred: Any, timeout: float = 120.0, step: float = 0.1) -> None:
    async with asyncio.timeout(timeout):
        while not await pred():
            await asyncio.sleep(step)


def test_socket_mode_is_0660_and_removed_at_stop(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> int:
        return stat.S_IMODE(sock.stat().st_mode)

    assert run_in_process(sim_cfg(), sock, scenario) == 0o660
    assert not sock.exists()


def test_viewer_is_denied_motion_but_may_watch_and_estop(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.uid_roles": {UID: "viewer"}})

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(sock)
        out = {
            "start": await error_of(c, "maneuver.straight", {"cycles": 1}),
            "move": await error_of(c, "slide.move", {"position_m": 0.5}),
            "config": await error_of(c, "config.get"),
            "status": (await c.call("status"))["state"],
            "estop": (await c.call("estop", {"reason": "viewer pressed the button"}))["state"],
            "reset": await error_of(c, "estop.reset"),
        }
        await c.close()
        return out

    out = run_in_process(cfg, sock, scenario)
    assert out["start"] == (-32001, f"maneuver.straight needs the operator role; this client (uid {UID}) is viewer")
    assert out["move"][0] == -32001 and out["config"][0] == -32001 and out["reset"][0] == -32001
    assert out["status"] == "IDLE" and out["estop"] == "ESTOP"


def test_lease_expiry_pauses_motion_and_heartbeat_keeps_it(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    transitions: list[Any] = []

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.sup is not None
        d.bus.listen(lambda t, m: transitions.append(m), [TOPIC_TRANSITION])
        c = await Client.connect(sock)
        await c.call("maneuver.straight", {"cycles": 3})
        for _ in range(20):  # 10 s of heartbeats at 0.5 s: the motion goes on
            await asyncio.sleep(0.5)
            await c.call("heartbeat")
        kept = (await c.call("status"))["state"]
        t_silent = d.sup.now()
        while d.sup.state.value == "RUNNING":  # then silence
            await asyncio.sleep(0.05)
        paused_after = d.sup.now() - t_silent
        await asyncio.sleep(1.0)
        st = await c.call("status")
        await c.close()
        return {"kept": kept, "paused_after": paused_after, "state": st["state"], "speed": st["slide_speed_mps"],
                "lease_expired": st["rpc"]["lease_expired"], "estimator": st["estimator"]}

    out = run_in_process(sim_cfg(), sock, scenario)
    est = out["estimator"]  # the pose estimator's figures are in the status too
    assert est["initialised"] and est["fixes_used"] > 50 and est["fixes_gated"] == 0 and est["fixes_dropped"] == 0
    assert 0.0 < est["drift_sigma_m"] < 0.01 and est["heading_sigma_deg"] > 0.0
    assert out["kept"] == "RUNNING"
    assert 2.0 <= out["paused_after"] <= 2.0 + 2.0 / 8 + 0.15  # lease_s plus one watch period and a tick
    assert out["state"] == "PAUSED" and out["speed"] == 0.0 and out["lease_expired"] == 1
    pause = [t for t in transitions if t.table == "supervisor" and t.event == "pause"]
    assert [(t.to_state, t.reason) for t in pause] == [("PAUSED", "lease expired")]


def test_a_vanished_motion_owner_pauses_after_the_lease(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> tuple[str, str]:
        assert d.sup is not None
        c = await Client.connect(sock)
        await c.call("maneuver.straight", {"cycles": 3})
        await c.close()  # gone without a word
        await asyncio.sleep(1.0)
        before = d.sup.state.value
        await asyncio.sleep(2.0)
        return before, d.sup.state.value

    assert run_in_process(sim_cfg(), sock, scenario) == ("RUNNING", "PAUSED")


def test_refusals_name_the_cause(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(sock)
        out: dict[str, Any] = {"pause_idle": await error_of(c, "mission.pause")}
        out["far"] = await error_of(c, "slide.move", {"position_m": 2.0})
        out["bad_mission"] = await error_of(c, "mission.start", {"steps": [{"maneuver": "straight", "cycles": 0}]})
        out["too_long"] = await error_of(c, "maneuver.straight", {"cycles": 1, "stroke_m": 1.5})
        await c.call("maneuver.straight", {"cycles": 1})
        out["manual_running"] = await error_of(c, "spike.set", {"side": "left", "mode": "active"})
        out["estop"] = await c.call("estop", {"reason": "person in the row"})
        out["start_estop"] = await error_of(c, "mission.start", {"steps": [{"maneuver": "straight", "cycles": 1}]})
        out["reset"] = await c.call("estop.reset")
        out["rotate"] = await error_of(c, "log.rotate")
        out["limits"] = await c.call("config.get", {"section": "limits"})
        out["no_section"] = await error_of(c, "config.get", {"section": "nope"})
        await c.close()
        return out

    out = run_in_process(sim_cfg(), sock, scenario)
    assert out["pause_idle"] == (-32000, "nothing to pause: no mission running")
    assert out["far"][0] == -32000 and out["far"][1].startswith("position_m 2.0 is outside the slide's travel")
    assert out["bad_mission"][0] == -32602
    assert "cycles: Input should be greater than or equal to 1" in out["bad_mission"][1]
    assert out["too_long"][0] == -32602 and "longer than the robot's stroke" in out["too_long"][1]
    assert out["manual_running"] == (-32000, "manual moves are allowed only in IDLE")
    assert out["estop"] == {"state": "ESTOP", "reasons": ["person in the row"]}
    assert out["start_estop"] == (-32000, "not allowed in ESTOP: reset first")
    assert out["reset"]["state"] == "IDLE"
    assert out["rotate"][0] == -32003
    assert out["limits"]["stroke_timeout_s"] == 60.0
    assert out["no_section"][0] == -32602


def test_manual_moves_in_idle(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(sock)
        await c.call("spike.set", {"side": "left", "mode": "active"})
        await c.call("tool.set", {"mode": "lowered"})
        await c.call("slide.move", {"position_m": 0.8})
        for _ in range(30):  # hold the lease while it moves (12 s)
            await asyncio.sleep(0.4)
            await c.call("heartbeat")
        st = await c.call("status")
        await c.close()
        return st

    st = run_in_process(sim_cfg(), sock, scenario)
    assert st["state"] == "IDLE" and st["spikes"]["left"] == "active" and st["tool"] == "lowered"
    assert abs(st["slide_m"] - 0.8) < 0.005 and st["slide_speed_mps"] == 0.0


def test_telemetry_rate_cap_and_slow_subscriber_is_dropped_not_waited_on(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.max_write_buffer": 4096})

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.sup is not None and d.server is not None
        c = await Client.connect(sock)
        sub = await c.call("subscribe", {"topics": ["/imu/imu", "/status"], "max_rate_hz": 5})
        # a subscriber that never reads: everything, as fast as allowed
        _, writer = await asyncio.open_unix_connection(str(sock))
        writer.write(b'{"jsonrpc":"2.0","method":"subscribe","params":{"max_rate_hz":200},"id":1}\n')
        await writer.drain()
        ticks0 = d.sup.tick_count
        await asyncio.sleep(10.0)
        ticks = d.sup.tick_count - ticks0
        got: dict[str, int] = {}
        while not c.notifications.empty():
            n = c.notifications.get_nowait()["params"]
            got[n["topic"]] = got.get(n["topic"], 0) + 1
        st = await c.call("status")
        done = await c.call("unsubscribe", {"subscription": sub["subscription"]})
        writer.close()
        await c.close()
        return {"got": got, "ticks": ticks, "rpc": st["rpc"], "done": done}

    out = run_in_process(cfg, sock, scenario)
    assert 48 <= out["got"]["/imu/imu"] <= 51  # 50 Hz IMU capped at 5 Hz for 10 s
    assert 9 <= out["got"]["/status"] <= 11
    assert out["done"]["throttled"] > 400
    assert out["rpc"]["subscribers_dropped"] == 1 and out["rpc"]["telemetry_dropped"] > 0
    assert out["ticks"] >= 99  # the 10 Hz tick never waited for anyone


def test_too_many_clients_still_get_estop(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"rpc.max_clients": 2})

    async def scenario(d: Daemon) -> tuple[Any, ...]:
        a, b = await Client.connect(sock), await Client.connect(sock)
        await a.call("status")
        await b.call("status")
        refused = await raw_call(sock, b'{"jsonrpc":"2.0","method":"status","id":1}\n')
        estop = await raw_call(sock, b'{"jsonrpc":"2.0","method":"estop","params":{"reason":"crowded"},"id":2}\n')
        await a.close()
        await b.close()
        return refused, estop

    refused, estop = run_in_process(cfg, sock, scenario)
    assert refused[0]["error"]["code"] == -32004
    assert estop == [{"jsonrpc": "2.0", "result": {"state": "ESTOP", "reasons": ["crowded"]}, "id": 2}]


def test_batch_and_notification_on_the_socket(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> tuple[Any, ...]:
        batch = await raw_call(sock, b'[{"jsonrpc":"2.0","method":"version","id":1},'
                                     b'{"jsonrpc":"2.0","method":"heartbeat"},'
                                     b'{"jsonrpc":"2.0","method":"nope","id":2}]\n')
        silent = await raw_call(sock, b'{"jsonrpc":"2.0","method":"estop","params":{"reason":"a notification"}}\n')
        state = d.sup.state.value if d.sup else ""
        only_notes = await raw_call(sock, b'[{"jsonrpc":"2.0","method":"status"},{"jsonrpc":"2.0","method":"x"}]\n')
        empty = await raw_call(sock, b"[]\n")
        return batch, silent, state, only_notes, empty

    batch, silent, state, only_notes, empty = run_in_process(sim_cfg(), sock, scenario)
    assert len(batch) == 1 and len(batch[0]) == 2
    by_id = {r["id"]: r for r in batch[0]}
    assert by_id[1]["result"]["api"] == 1 and by_id[2]["error"]["code"] == -32601
    assert silent == [] and state == "ESTOP"  # a notification acts, and gets no reply
    assert only_notes == []
    assert empty == [{"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request: empty batch"},
                      "id": None}]


def test_bad_input_never_stops_the_daemon(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    seen: dict[str, list[Any]] = {TOPIC_RPC_REQUEST: [], TOPIC_RPC_REPLY: []}

    async def scenario(d: Daemon) -> dict[str, Any]:
        d.bus.listen(lambda t, m: seen[t].append(m), list(seen))
        out: dict[str, Any] = {}
        # malformed JSON, then a good request on the same connection
        out["malformed"] = await raw_call(sock, b'{"jsonrpc": "2.0", "method": \n{"jsonrpc":"2.0","method":"version",'
                                                b'"id":"after"}\n')
        # a line over 64 KiB: answered, connection closed
        big = b'{"jsonrpc":"2.0","method":"status","params":{"pad":"' + b"x" * 70_000 + b'"},"id":1}\n'
        out["oversize"] = await raw_call(sock, big)
        out["unknown"] = await raw_call(sock, b'{"jsonrpc":"2.0","method":"fly","id":3}\n')
        out["types"] = await raw_call(sock, b'{"jsonrpc":"2.0","method":"maneuver.straight",'
                                            b'"params":{"cycles":"3"},"id":4}\n')
        out["binary"] = await raw_call(sock, b"\xff\xfe\x00garbage\n")
        # clients that vanish: half a request; a full request then gone before the reply
        for data in (b'{"jsonrpc":"2.0","met', b'{"jsonrpc":"2.0","method":"status","id":9}\n'):
            _, w = await asyncio.open_unix_connection(str(sock))
            w.write(data)
            await w.drain()
            w.close()
        await asyncio.sleep(0.5)
        # and every client after gets normal service
        c = await Client.connect(sock)
        out["after"] = await c.call("maneuver.straight", {"cycles": 1})
        out["clients"] = (await c.call("status"))["rpc"]
        await c.call("mission.abort")
        await c.close()
        return out

    out = run_in_process(sim_cfg(), sock, scenario)
    assert [r.get("error", {}).get("code") for r in out["malformed"]] == [-32700, None]
    assert out["malformed"][1]["result"]["api"] == 1 and out["malformed"][1]["id"] == "after"
    assert len(out["oversize"]) == 1 and out["oversize"][0]["error"]["code"] == -32005
    assert out["unknown"][0]["error"]["code"] == -32601
    assert out["types"][0]["error"]["code"] == -32602
    assert out["types"][0]["error"]["data"] == ["cycles: Input should be a valid integer (got '3')"]
    assert out["binary"][0]["error"]["code"] == -32700
    assert out["after"]["state"] == "RUNNING"
    assert out["clients"]["clients"] == 1 and out["clients"]["oversize"] == 1
    methods = [r.method for r in seen[TOPIC_RPC_REQUEST]]
    assert "fly" in methods and "maneuver.straight" in methods and "status" in methods
    assert any(r.code == -32700 for r in seen[TOPIC_RPC_REPLY])


def test_rpc_discover_lists_every_method_with_its_schema(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> Any:
        c = await Client.connect(sock)
        doc = await c.call("rpc.discover")
        await c.close()
        return doc

    doc = run_in_process(sim_cfg(), sock, scenario)
    by_name = {m["name"]: m for m in doc["methods"]}
    for name in ("status", "version", "config.get", "mission.start", "mission.pause", "mission.resume",
                 "mission.abort", "maneuver.straight", "maneuver.turn", "spike.set", "tool.set", "slide.move",
                 "estop", "estop.reset", "power.status", "log.rotate", "subscribe", "unsubscribe", "heartbeat"):
        assert name in by_name, name
    assert by_name["spike.set"]["params"]["properties"]["mode"]["enum"] == ["retracted", "passive", "active"]
    assert by_name["estop"]["role"] == "none" and by_name["config.get"]["role"] == "maintainer"
    json.dumps(doc)
