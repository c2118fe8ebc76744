"""The fleet against a real Mosquitto on a free loopback port, started by each test (skipped, with the
reason, where Debian's mosquitto is not installed). Robots are ``idrive run``'s daemon in processes of
their own (``idrive.fleet.simrobot``: the simulated robot at a fixed speed-up); every process and the
broker are ended in ``finally`` blocks."""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from idrive.daemon.mqtt import CONTRACTION, EXPANSION
from idrive.fleet.broker import COORDINATOR_USER, VIEWER_USER, available
from idrive.fleet.plan import FieldPlan, swept
from idrive.fleet.simulate import Fleet
from idrive.wire.fleet import dumps
from tests.fleet_helpers import Robots, all_of

pytestmark = [pytest.mark.skipif(available() is not None, reason=str(available())), pytest.mark.timeout(400)]
ROW_M = 2.5


def headland_intervals(log: list[dict[str, Any]]) -> list[tuple[str, int, float, float, set[int], set[int]]]:
    """(robot, edge, from, to, cells held, rows swept) of every headland, on the coordinator's clock:
    from the job's dispatch to the robot's report that it ended (the turn lies inside)."""
    out, open_ = [], {}
    for e in log:
        if e["what"] == "job" and e["job"] == "headland":
            open_[e["robot"]] = e
        elif e["what"] == "headland_end":
            j = open_.pop(e["robot"])
            out.append((e["robot"], j["edge"], j["wall"], e["wall"], set(j["cells"]), swept(j["from_row"], j["row"])))
    return out


def test_three_robots_share_nine_rows(tmp_path: Path) -> None:
    plan = FieldPlan("nine", (0.0, 0.0), 90.0, 0.75, 9, ROW_M)
    with Fleet(plan, 3, speed=100.0, workdir=tmp_path) as fleet:
        out = asyncio.run(fleet.run(240))
        assert not fleet.dead(), fleet.dead()
    coord = fleet.coordinator
    assert coord is not None
    print(json.dumps({k: out[k] for k in ("rows_per_robot", "conflicts_avoided", "reassignments", "field_time_s",
                                          "one_robot_estimate_s", "ratio_to_one_robot", "energy_wh", "wall_s")}))
    assert out["rows_done"] == 9
    for i, book in coord.rows.items():  # every row worked exactly once, end to end
        assert len(book.spans) == 1, (i, book.spans)
        _, lo, hi = book.spans[0]
        assert lo <= 0.05 and hi >= ROW_M - 0.05, (i, book.spans)
    assert sorted(len(v) for v in out["rows_per_robot"].values()) == [3, 3, 3]
    assert out["reassignments"] == 0
    # no two robots in one headland cell at once (cells held with their margin, and the rows swept)
    heads = headland_intervals(coord.log)
    assert len(heads) == 6
    for a in heads:
        for b in heads:
            if a[0] < b[0] and a[1] == b[1] and a[2] < b[3] and b[2] < a[3]:
                assert not (a[4] & b[4]) and not (a[5] & b[5]), (a, b)
    # three robots take less than half of one robot's time for the same rows and headlands
    assert out["one_robot_estimate_s"] and out["field_time_s"]
    assert out["field_time_s"] < 0.5 * out["one_robot_estimate_s"], out


def test_killed_robot_rows_go_on_from_its_prism_track(tmp_path: Path) -> None:
    plan = FieldPlan("four", (0.0, 0.0), 90.0, 0.75, 4, ROW_M)
    fleet = Fleet(plan, 2, speed=100.0, workdir=tmp_path, settings={"offline_grace_s": 3.0})  # a kill is no flap
    killed: dict[str, float] = {}

    async def scenario() -> dict[str, Any]:
        coord = fleet.coordinator
        assert coord is not None
        task = asyncio.create_task(coord.run())
        try:
            async with asyncio.timeout(120):
                while True:  # r2 starts on row 2: kill it once it is a metre into the row
                    r = coord.robots.get("r2")
                    if r is not None and r.job is not None and r.job.kind == "row" and r.state.x_m is not None:
                        along = plan.locate(r.state.x_m, r.state.y_m)[1]  # type: ignore[arg-type]
                        if along > 1.0:
                            fleet.kill("r2")
                            killed["along"] = along
                            break
                    await asyncio.sleep(0.01)
            await asyncio.wait_for(coord.finished.wait(), 200)
            return coord.status()
        finally:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task

    with fleet:
        st = asyncio.run(scenario())
    coord = fleet.coordinator
    assert coord is not None
    log = coord.log
    print(json.dumps({"killed_at_m": killed, "spans": st["spans"], "reassignments": st["reassignments"]}))
    # the last will told the coordinator; r2's rows went to r1
    assert [e["robot"] for e in log if e["what"] == "robot_offline"] == ["r2"]
    assert coord.robots["r2"].online is False
    handed = sorted(e["row"] for e in log if e["what"] == "row_handed_on")
    assert handed == [2, 3]
    assert st["rows_done"] == 4
    # every row but the interrupted one: one span, one row job, one robot
    row_jobs: dict[int, list[dict[str, Any]]] = {}
    for e in log:
        if e["what"] == "job" and e["job"] == "row":
            row_jobs.setdefault(e["row"], []).append(e)
    for i in (0, 1, 3):
        assert len(coord.rows[i].spans) == 1 and len(row_jobs[i]) == 1, (i, coord.rows[i].spans, row_jobs[i])
    assert coord.rows[3].spans[0][0] == "r1"
    # the interrupted row: r2's part up to where its pose says it stopped, then r1 from there
    spans = sorted(coord.rows[2].spans, key=lambda s: s[1])
    assert [s[0] for s in spans] == ["r2", "r1"], spans
    stop = spans[0][2]
    last = coord.robots["r2"].state  # its last pose before the will (at 100x, a loaded machine lets it
    assert last.x_m is not None and last.y_m is not None  # drive on a little after the kill was asked)
    assert abs(stop - plan.locate(last.x_m, last.y_m)[1]) < 0.06, (stop, last)
    assert killed["along"] - 0.06 <= stop < ROW_M, (stop, killed)
    assert abs(spans[1][1] - stop) < 0.06, spans  # r1 works on from r2's stop: no gap, no second pass
    assert spans[1][2] >= ROW_M - 0.05
    r1_parts = [e for e in row_jobs[2] if e["robot"] == "r1"]
    assert [e["tool"] for e in r1_parts] == ["raised", None], r1_parts  # over r2's part with the tool up
    assert abs(r1_parts[0]["to_along"] - stop) < 1e-3


# ---- broker loss and auth: robots driven by hand over MQTT ------------------------------------------
def test_broker_loss_each_robot_applies_its_policy_and_rejoins(tmp_path: Path) -> None:
    fleet = {"r1": {"on_broker_loss": "finish_stroke", "lease_s": 60.0},
             "r2": {"on_broker_loss": "pause"},
             "r3": {"on_broker_loss": "finish_stroke", "lease_s": 4.0}}
    ids = list(fleet)
    robots = Robots(tmp_path, fleet, speed=10.0)

    async def scenario() -> dict[str, Any]:
        async with robots.client() as c:
            await c.subscribe(robots.topics.all_robots("state"), qos=1)
            await robots.states(c, lambda s: all_of(s, ids, lambda x: x.get("online") and x["state"] == "IDLE"
                                                  and x.get("x_m") is not None), 90)  # a row needs its fix
            for i, rid in enumerate(ids):
                mission = robots.plan.row_mission(f"m{rid}", i, 1, 15.0)
                await c.publish(robots.topics.cmd(rid), dumps({"jsonrpc": "2.0", "id": f"a{rid}",
                                                               "method": "mission.start", "params": mission}), qos=1)
            strokes = CONTRACTION | EXPANSION
            await robots.states(c, lambda s: all_of(s, ids, lambda x: x["state"] == "RUNNING"
                                                  and x["phase"] in strokes), 120)
        robots.broker.kill()  # mid-stroke, every robot
        out: dict[str, Any] = {}
        async with asyncio.timeout(120):
            while len(out) < len(ids):
                for rid in ids:
                    st = await robots.rpc(rid)
                    loss = st["fleet"]["loss"]
                    if rid not in out and loss and loss.get("action"):
                        out[rid] = {**loss, "state_now": st["state"]}
                await asyncio.sleep(0.2)
        robots.broker.start()  # the same port and credentials
        async with robots.client() as c:
            await c.subscribe(robots.topics.all_robots("state"), qos=1)
            back = await robots.states(c, lambda s: all_of(s, ids, lambda x: x.get("online")
                                                         and x.get("broker_lost") == 1), 90)
            # back in the fleet, still paused: nothing moves without a fresh command; then one resumes
            await c.publish(robots.topics.cmd("r1"), dumps({"jsonrpc": "2.0", "id": "go", "method": "mission.resume",
                                                            "params": {}}), qos=1)
            resumed = await robots.states(c, lambda s: s.get("r1", {}).get("state") == "RUNNING", 60)
        still = await robots.rpc("r2")
        return {"loss": out, "back": back, "resumed": resumed, "r2": still}

    try:
        robots.start()
        res = asyncio.run(scenario())
    finally:
        robots.close()
    loss = res["loss"]
    print(json.dumps(loss))
    for rid in ids:
        assert loss[rid]["action"] == "pause" and loss[rid]["state_now"] == "PAUSED", loss[rid]
        assert loss[rid]["state"] == "RUNNING"  # it was driving when the broker went
        assert res["back"][rid]["state"] == "PAUSED" and res["back"][rid]["policy"] == "pause"
    # r1 finished the stroke under way: it paused in the phase after it, within its 60 s lease
    r1 = loss["r1"]
    assert r1["why_now"] == "stroke finished" and r1["after_contact_s"] <= 60.0
    strokes = {p: "c" for p in CONTRACTION} | {p: "e" for p in EXPANSION}
    assert strokes.get(r1["action_phase"]) != strokes.get(r1["phase"]), r1
    # r2 paused at once (within the policy's poll and the loss's detection)
    assert loss["r2"]["why_now"] == "at once" and loss["r2"]["after_contact_s"] <= 2.0, loss["r2"]
    # r3's lease (4 s) ended its stroke first: never longer than the lease, plus one look (0.25 s)
    assert loss["r3"]["why_now"] == "lease over", loss["r3"]
    assert 4.0 <= loss["r3"]["after_contact_s"] <= 4.0 + 1.0, loss["r3"]
    assert res["resumed"]["r1"]["state"] == "RUNNING"
    assert res["r2"]["state"] == "PAUSED" and res["r2"]["fleet"]["connected"]  # no command, no motion


def test_only_the_fleet_credentials_may_assign_or_estop(tmp_path: Path) -> None:
    robots = Robots(tmp_path, {"r1": {}, "r2": {"role": "viewer"}}, speed=10.0)

    async def scenario() -> dict[str, Any]:
        refused = []
        for user, pw in ((None, None), (COORDINATOR_USER, "not-the-password")):
            with pytest.raises(aiomqtt.MqttError) as exc:
                async with robots.client(user, pw or None) as c:
                    pass
            refused.append(str(exc.value))
        async with robots.client() as c:
            await c.subscribe(robots.topics.all_robots("state"), qos=1)
            await c.subscribe(robots.topics.all_robots("reply"), qos=1)
            await robots.states(c, lambda s: all_of(s, ["r1", "r2"], lambda x: x.get("online")
                                                  and x["state"] == "IDLE" and x.get("x_m") is not None), 90)
            # the coordinator's own commands go through the robot's JSON-RPC validation and roles
            bad = robots.plan.row_mission("bad", 0, 1, 5.0)
            bad["steps"][0]["stroke_m"] = 3.0
            good = robots.plan.row_mission("ok", 1, 1, 5.0)
            await c.publish(robots.topics.cmd("r1"), dumps({"jsonrpc": "2.0", "id": "v", "method": "mission.start",
                                                            "params": bad}), qos=1)
            await c.publish(robots.topics.cmd("r2"), dumps({"jsonrpc": "2.0", "id": "w", "method": "mission.start",
                                                            "params": good}), qos=1)
            await c.publish(robots.topics.cmd("r1"), dumps({"jsonrpc": "2.0", "id": "x", "method": "config.get"}),
                            qos=1)
            replies: dict[str, Any] = {}
            async with asyncio.timeout(30):
                async for msg in c.messages:
                    if msg.topic.value.endswith("/reply"):
                        r = json.loads(msg.payload)  # type: ignore[arg-type]
                        replies[r["id"] or "null"] = r["error"]
                        if len(replies) == 3:
                            break
        mission = robots.plan.row_mission("sneak", 0, 1, 5.0)
        for user in (VIEWER_USER, "intruder"):  # logged in, but the ACL gives them no say over r1
            async with robots.client(user) as c:
                await c.publish(robots.topics.cmd("r1"), dumps({"jsonrpc": "2.0", "id": "x", "method": "mission.start",
                                                                "params": mission}), qos=1)
                await c.publish(robots.topics.estop, dumps({"reason": "prank"}), qos=1)
        async with robots.client() as c:  # a round trip behind them: the broker has long refused both
            await c.subscribe(robots.topics.reply("r1"), qos=1)
            await c.publish(robots.topics.cmd("r1"), dumps({"jsonrpc": "2.0", "id": "ping", "method": "status"}), qos=1)
            async with asyncio.timeout(30):
                async for msg in c.messages:
                    if json.loads(msg.payload).get("id") == "ping":  # type: ignore[arg-type]
                        break
        before = await robots.rpc("r1")
        async with robots.client() as c:  # the coordinator's credentials: the same e-stop lands
            await c.subscribe(robots.topics.all_robots("state"), qos=1)
            await c.publish(robots.topics.estop, dumps({"reason": "fleet stop"}), qos=1)
            after = await robots.states(c, lambda s: s.get("r1", {}).get("state") == "ESTOP", 30)
        return {"refused": refused, "before": before, "after": after, "replies": replies}

    try:
        robots.start()
        res = asyncio.run(scenario())
    finally:
        robots.close()
    assert len(res["refused"]) == 2
    rep = res["replies"]
    assert rep["v"]["code"] == -32602 and "steps.0.stroke_m: 3.0 m is longer than the robot's stroke" in \
        rep["v"]["message"], rep
    assert rep["w"]["code"] == -32001 and "mission.start needs the operator role" in rep["w"]["message"], rep
    assert rep["null"]["code"] == -32600 and "config.get' is not a fleet method" in rep["null"]["message"], rep
    before = res["before"]
    assert before["state"] == "IDLE" and before["mission"] is None
    assert before["fleet"]["commands"] == 3 and before["fleet"]["estops"] == 0, before["fleet"]  # ours only
    assert res["after"]["r1"]["state"] == "ESTOP"


def test_fleet_estop_reaches_every_robot_on_real_time() -> None:
    """``idrive fleet bench`` in small: every robot acknowledges every e-stop (the figures are the bench's)."""
    from idrive.fleet.bench import bench_estop

    out = asyncio.run(bench_estop(robots=2, tries=3))
    print(json.dumps(out))
    assert out["tries"] == 3 and out["robots"] == 2
    assert 0 < out["all_p50_ms"] <= out["max_ms"]  # each of the 6 acknowledgements came, after its publish


def test_coordinator_resumes_a_robot_its_policy_paused_once_the_broker_is_back(tmp_path: Path) -> None:
    plan = FieldPlan("two", (0.0, 0.0), 90.0, 0.75, 2, ROW_M)
    fleet = Fleet(plan, 1, speed=100.0, workdir=tmp_path)

    async def scenario() -> dict[str, Any]:
        coord = fleet.coordinator
        assert coord is not None
        task = asyncio.create_task(coord.run())
        try:
            async with asyncio.timeout(120):
                while True:
                    r = coord.robots.get("r1")
                    if r is not None and r.job is not None and r.job.kind == "row" and \
                            r.state.phase in CONTRACTION | EXPANSION:
                        break
                    await asyncio.sleep(0.01)
            fleet.broker.kill()
            await asyncio.sleep(1.0)  # 100 robot seconds: the stroke under way ends, the robot pauses
            fleet.broker.start()
            await asyncio.wait_for(coord.finished.wait(), 120)
            return coord.status()
        finally:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task

    with fleet:
        st = asyncio.run(scenario())
    log = fleet.coordinator.log  # type: ignore[union-attr]
    assert st["rows_done"] == 2 and st["reassignments"] == 0
    assert [e["method"] for e in log if e["what"] == "sent"] == ["mission.resume"]
    assert any(e["what"] == "policy" and e["detail"].startswith("pause: stroke finished") for e in log), log
    assert [len(st["spans"][i]) for i in (0, 1)] == [1, 1]  # the paused row was finished, not driven again
