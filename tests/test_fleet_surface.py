"""The fleet's MQTT surface held shut, against a real Mosquitto on loopback (skipped, with the reason, where
Debian's mosquitto is not installed): the login is the session (a viewer cannot cut a robot off), a
retained command is never run (nor left on the broker by the coordinator), two daemons with one robot
id are named, and a message over the codec's bound never reaches a robot. Every daemon and the broker
are ended in ``finally`` blocks."""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from idrive.fleet.broker import COORDINATOR_USER, VIEWER_USER, Broker, available
from idrive.fleet.coordinator import Coordinator
from idrive.fleet.plan import CoordinatorSettings, FieldPlan
from idrive.fleet.simulate import Fleet
from idrive.wire.fleet import MAX_PAYLOAD, dumps
from tests.fleet_helpers import Robots, all_of

pytestmark = [pytest.mark.skipif(available() is not None, reason=str(available())), pytest.mark.timeout(300)]


def _start(rid: str, mission: dict[str, Any], id_: str) -> bytes:
    return dumps({"jsonrpc": "2.0", "id": id_, "method": "mission.start", "params": mission})


def test_a_viewer_with_a_robots_client_id_cannot_cut_it_off(tmp_path: Path) -> None:
    plan = FieldPlan("two", (0.0, 0.0), 90.0, 0.75, 2, 2.5)
    fleet = Fleet(plan, 1, speed=50.0, workdir=tmp_path)
    kicks: list[str] = []

    async def scenario() -> dict[str, Any]:
        coord = fleet.coordinator
        assert coord is not None
        task = asyncio.create_task(coord.run())
        try:
            async with asyncio.timeout(120):
                while not (coord.robots.get("r1") and coord.robots["r1"].job and coord.robots["r1"].state.state
                           == "RUNNING"):
                    await asyncio.sleep(0.05)
            broker = fleet.broker
            assert isinstance(broker, Broker)
            for ident in ("idrive-r1", "r1", "idrive-r1"):  # the robot's old client id, and its login
                async with aiomqtt.Client("127.0.0.1", broker.port, username=VIEWER_USER,
                                          password=broker.passwords[VIEWER_USER], identifier=ident,
                                          protocol=aiomqtt.ProtocolVersion.V5, timeout=10) as v:
                    await v.subscribe("idrive/fleet/#", qos=1)
                    kicks.append(ident)
                    await asyncio.sleep(0.5)  # connected for a while: long enough for a take-over to be seen
            async with asyncio.timeout(150):  # the field done, or r1 left out of it
                while not coord.finished.is_set() and coord.robots["r1"].out is None:
                    await asyncio.sleep(0.05)
            r, w = await asyncio.open_unix_connection(str(tmp_path / "r1.sock"))
            w.write(b'{"jsonrpc":"2.0","id":1,"method":"status"}\n')
            st = json.loads(await asyncio.wait_for(r.readline(), 20))["result"]
            w.close()
            return {"status": coord.status(), "robot": st}
        finally:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task

    with fleet:
        res = asyncio.run(scenario())
    log = fleet.coordinator.log  # type: ignore[union-attr]
    assert kicks == ["idrive-r1", "r1", "idrive-r1"]
    assert [e for e in log if e["what"] in ("robot_offline", "robot_back", "robot_lost")] == []  # no last will
    assert [e for e in log if e["what"] == "sent"] == []  # no abort
    assert res["status"]["rows_done"] == 2 and res["status"]["reassignments"] == 0
    assert res["robot"]["fleet"]["broker_lost"] == 0 and res["robot"]["fleet"]["connected"] is True


def test_a_retained_start_is_never_run_not_even_after_a_broker_restart(tmp_path: Path) -> None:
    robots = Robots(tmp_path, {"r2": {}}, speed=10.0, persistence=True)  # a farm broker keeps retained ones

    async def scenario() -> dict[str, Any]:
        t = robots.topics
        async with robots.client() as c:
            await c.subscribe(t.all_robots("state"), qos=1)
            await c.subscribe(t.reply("r2"), qos=1)
            await robots.states(c, lambda s: all_of(s, ["r2"], lambda x: x.get("online") and x["state"] == "IDLE"),
                                90)
            await c.publish(t.cmd("r2"), _start("r2", robots.plan.row_mission("stale", 0, 1, 5.0), "stale"), qos=1,
                            retain=True)
            await robots.ping(c, "r2", "p1")
            first = await robots.rpc("r2")
            await c.publish(t.cmd("r2"), dumps({"jsonrpc": "2.0", "id": "ab", "method": "mission.abort"}), qos=1)
            await robots.ping(c, "r2", "p2")
        robots.broker.stop()  # SIGTERM: the broker saves its retained messages, the robot is cut off
        robots.broker.start()
        async with robots.client() as c:
            await c.subscribe(t.all_robots("state"), qos=1)
            await c.subscribe(t.reply("r2"), qos=1)
            await robots.states(c, lambda s: all_of(s, ["r2"], lambda x: x.get("online")
                                                    and x.get("broker_lost") == 1), 90)
            await robots.ping(c, "r2", "p3")
            after = await robots.rpc("r2")
        async with robots.client(VIEWER_USER) as v:  # the retained command is still there: it was offered again
            await v.subscribe(t.cmd("r2"), qos=1)
            async with asyncio.timeout(20):
                kept = await anext(aiter(v.messages))
        return {"first": first, "after": after, "kept": (bool(kept.retain), json.loads(kept.payload)["id"])}

    try:
        robots.start()
        res = asyncio.run(scenario())
    finally:
        robots.close()
    print(json.dumps({k: res[k]["fleet"] for k in ("first", "after")}))
    first, after = res["first"], res["after"]
    assert first["state"] == "IDLE" and first["mission"] is None  # published retained: not run when it came
    assert first["fleet"]["retained_ignored"] == 1 and first["fleet"]["commands"] == 1  # the ping only
    assert res["kept"] == (True, "stale")
    assert after["state"] == "IDLE" and after["mission"] is None and after["fleet"]["broker_lost"] == 1
    assert after["fleet"]["retained_ignored"] == 2  # offered again on the reconnect, and not run


def test_the_coordinator_clears_retained_commands_and_names_a_retained_estop(tmp_path: Path) -> None:
    robots = Robots(tmp_path, {"r1": {}}, speed=10.0)
    t = robots.topics

    async def scenario() -> dict[str, Any]:
        async with robots.client() as c:
            await c.publish(t.cmd("r1"), _start("r1", robots.plan.row_mission("x", 0, 1, 5.0), "left"), qos=1,
                            retain=True)
            await c.publish(t.estop, dumps({"reason": "held"}), qos=1, retain=True)
        settings = CoordinatorSettings(broker=robots.broker.url, username=COORDINATOR_USER,
                                       password_file=robots.broker.password_file(COORDINATOR_USER))
        coord = Coordinator(robots.plan, settings, settings.password(), expected=1)
        task = asyncio.create_task(coord.run())
        try:
            async with asyncio.timeout(30):
                while {"retained_cleared", "retained_estop"} - {e["what"] for e in coord.log}:
                    await asyncio.sleep(0.05)
        finally:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
        async with robots.client() as c:  # what a robot would be offered now, in order, then our marker
            await c.subscribe(t.cmd("r1"), qos=1)
            await c.subscribe(t.estop, qos=1)
            await c.publish(t.cmd("r1"), b'{"marker": 1}', qos=1)
            got = []
            async with asyncio.timeout(20):
                async for msg in c.messages:
                    got.append((msg.topic.value, bool(msg.retain), bytes(msg.payload)))
                    if msg.payload == b'{"marker": 1}':
                        break
        return {"log": coord.log, "got": got}

    try:
        robots.start(spawn=False)
        res = asyncio.run(scenario())
    finally:
        robots.close()
    cleared = [e for e in res["log"] if e["what"] == "retained_cleared"]
    assert len(cleared) == 1 and cleared[0]["robot"] == "r1" and cleared[0]["bytes"] > 100
    # the command is gone; the e-stop is left where it was put (it holds every robot, said in the log)
    assert res["got"] == [(t.estop, True, dumps({"reason": "held"})), (t.cmd("r1"), False, b'{"marker": 1}')]


def test_two_daemons_with_one_robot_id_name_each_other_and_take_no_job(tmp_path: Path) -> None:
    robots = Robots(tmp_path, {"r1": {}}, speed=10.0)

    async def scenario() -> dict[str, Any]:
        found: dict[str, Any] = {}
        async with asyncio.timeout(120):
            while len(found) < 2:
                for name in ("a", "b"):
                    with contextlib.suppress(OSError, TimeoutError, KeyError):
                        st = await robots.rpc(name)
                        if st["fleet"]["duplicate"] is not None:
                            found[name] = st["fleet"]
                await asyncio.sleep(0.3)
        t = robots.topics
        async with robots.client() as c:  # a job for r1 reaches whichever holds the seat: refused
            await c.subscribe(t.reply("r1"), qos=1)
            await c.subscribe(t.state("r1"), qos=1)
            reply: dict[str, Any] = {}
            state: dict[str, Any] = {}
            async with asyncio.timeout(90):
                while not reply or not state:
                    await c.publish(t.cmd("r1"), _start("r1", robots.plan.row_mission("j", 0, 1, 5.0), "job"), qos=1)
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(2):
                            async for msg in c.messages:
                                body = json.loads(msg.payload)
                                if msg.topic.value == t.reply("r1") and body.get("id") == "job":
                                    reply = body
                                elif msg.topic.value == t.state("r1") and body.get("duplicate"):
                                    state = body
                                if reply and state:
                                    break
        return {"found": found, "reply": reply, "state": state,
                "now": {name: await robots.rpc(name) for name in ("a", "b")}}

    try:
        robots.start(spawn=False)
        robots.spawn("a", "r1", 0, {})
        robots.spawn("b", "r1", 0, {})
        res = asyncio.run(scenario())
    finally:
        robots.close()
    pids = {name: p.pid for name, p in robots.procs.items()}
    found = res["found"]
    print(json.dumps({n: f["duplicate"] for n, f in found.items()}))
    for me, other in (("a", "b"), ("b", "a")):  # each names the other's run: its host and pid
        dup = found[me]["duplicate"]
        assert f":{pids[other]}:" in dup["other"] and f":{pids[me]}:" in found[me]["instance"], (me, dup)
        assert found[me]["takes_jobs"] is False
        logged = [json.loads(line) for line in robots.logs[me].read_text().splitlines()
                  if "fleet_duplicate_robot_id" in line]
        assert len(logged) == 1 and f":{pids[other]}:" in logged[0]["other"], logged
        assert res["now"][me]["state"] == "IDLE" and res["now"][me]["mission"] is None
    assert res["reply"]["error"]["code"] == -32000 and "used by another daemon" in res["reply"]["error"]["message"]
    assert any(f":{pid}:" in res["state"]["duplicate"] for pid in pids.values()), res["state"]  # told the fleet


def test_a_message_over_the_codec_bound_never_reaches_a_robot(tmp_path: Path) -> None:
    robots = Robots(tmp_path, {"r1": {}}, speed=10.0)
    t = robots.topics

    def cmd(size: int) -> bytes:  # a command of exactly `size` bytes (the robot refuses its params: still read)
        head = dumps({"jsonrpc": "2.0", "id": "big", "method": "status", "params": {"pad": ""}})
        return head.replace(b'"pad":""', b'"pad":"' + b"x" * (size - len(head)) + b'"')

    async def send(c: aiomqtt.Client, payload: bytes, tag: str) -> dict[str, Any]:
        await c.publish(t.cmd("r1"), payload, qos=0)  # QoS 0: dropped silently, the sender keeps its seat
        await robots.ping(c, "r1", tag)  # the same connection: in order behind it
        return dict((await robots.rpc("r1"))["fleet"])

    async def scenario() -> list[dict[str, Any]]:
        async with robots.client() as c:
            await c.subscribe(t.all_robots("state"), qos=1)
            await c.subscribe(t.reply("r1"), qos=1)
            await robots.states(c, lambda s: all_of(s, ["r1"], lambda x: x.get("online")), 90)
            under = await send(c, cmd(MAX_PAYLOAD), "p1")
            over = await send(c, cmd(MAX_PAYLOAD + 1000), "p2")
        # a broker without our limits relays 2 MB; the robot told it its own bound, so it is not sent to it
        robots.broker.limits = False
        robots.broker._write_config()
        robots.broker.stop()
        robots.broker.start()
        async with robots.client(VIEWER_USER) as v, robots.client() as c:
            await v.subscribe(t.cmd("r1"), qos=1)
            await c.subscribe(t.all_robots("state"), qos=1)
            await c.subscribe(t.reply("r1"), qos=1)
            await robots.states(c, lambda s: all_of(s, ["r1"], lambda x: x.get("online")
                                                    and x.get("broker_lost") == 1), 90)
            huge = await send(c, cmd(2_000_000), "p3")
            async with asyncio.timeout(20):
                relayed = len((await anext(aiter(v.messages))).payload)
        return [under, over, huge, {"relayed": relayed}]

    try:
        robots.start()
        under, over, huge, seen = asyncio.run(scenario())
    finally:
        robots.close()
    print(json.dumps({"under": under["commands"], "over": over["commands"], "huge": huge["commands"], **seen}))
    assert under["commands"] == 2 and under["bad_messages"] == 0  # at the bound: read (and answered)
    assert over["commands"] == 3 and over["bad_messages"] == 0  # over it: the broker dropped it, only the ping
    assert seen["relayed"] == 2_000_000
    assert huge["commands"] == 4 and huge["bad_messages"] == 0  # relayed to others, never to the robot
