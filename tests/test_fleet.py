"""The fleet without a broker: its config section, its messages (Hypothesis: nothing from the network
raises anything but a FleetMessageError, and an e-stop always decodes), the field's geometry and
missions, and the coordinator's sharing rules on a picture of the field it is handed."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from idrive.config import validate_config
from idrive.control.mission import parse_mission
from idrive.daemon.fleetseat import DUPLICATE_RETRY_S, Seat
from idrive.errors import InputError
from idrive.fleet.broker import Broker
from idrive.fleet.coordinator import TOL_M, Coordinator
from idrive.fleet.plan import (
    CoordinatorSettings,
    FieldPlan,
    cells_for,
    covered,
    load_field,
    overlap,
    row_parts,
    split_rows,
)
from idrive.wire.fleet import (
    FLEET_METHODS,
    MAX_PACKET,
    MAX_PAYLOAD,
    FleetMessageError,
    RobotState,
    Topics,
    decode_command,
    decode_estop,
    decode_event,
    decode_state,
    dumps,
    offline_state,
)

PLAN = FieldPlan("t", (0.0, 0.0), 90.0, 0.75, 9, 2.5)


def fleet_cfg(tmp_path: Path, **kw: Any) -> dict[str, Any]:
    return {"fleet": {"broker": "mqtt://127.0.0.1:1883", "robot_id": "r1", **kw}}


def errors_of(data: dict[str, Any]) -> str:
    with pytest.raises(InputError) as exc:
        validate_config(data)
    return "\n".join(exc.value.errors)


def test_fleet_section_is_optional_and_validated(tmp_path: Path) -> None:
    assert validate_config({}).fleet is None
    pw = tmp_path / "pw"
    pw.write_text("secret\n")
    pw.chmod(0o600)
    cfg = validate_config(fleet_cfg(tmp_path, username="r1", password_file=str(pw))).fleet
    assert cfg is not None and cfg.password() == "secret" and cfg.on_broker_loss == "finish_stroke"
    assert cfg.lease_s == 60.0


@pytest.mark.parametrize(("over", "expect"), [
    ({"broker": "http://x"}, "fleet.broker: 'http://x': the scheme must be mqtt:// or mqtts://"),
    ({"broker": "mqtt://h:99999"}, "the port must be a number from 1 to 65535"),
    ({"broker": "mqtt://user:pw@h"}, "credentials go in username and password_file"),
    ({"robot_id": "a/b"}, "fleet.robot_id: 'a/b': only letters, digits"),
    ({"topic_prefix": "farm/#"}, "fleet.topic_prefix"),
    ({"username": "r1"}, "username and password_file go together"),
    ({"status_period_s": "1"}, "fleet.status_period_s: Input should be a valid number"),
    ({"lease_s": math.nan}, "fleet.lease_s"),
    ({"lease_s": 0.1}, "fleet.lease_s: Input should be greater than or equal to 0.5"),
    ({"on_broker_loss": "drive_on"}, "fleet.on_broker_loss"),
    ({"role": "maintainer"}, "fleet.role"),
    ({"colour": "red"}, "fleet.colour: Extra inputs are not permitted"),
    ({"ca_file": "/etc/hostname"}, "need an mqtts:// broker"),
    ({"broker": "mqtts://127.0.0.1:8883", "ca_file": "/etc/hostname"},
     "fleet: ca_file /etc/hostname: no PEM CA certificate could be read from it"),
])
def test_fleet_section_errors_name_the_field(tmp_path: Path, over: dict[str, Any], expect: str) -> None:
    assert expect in errors_of(fleet_cfg(tmp_path, **over))


def test_fleet_secrets_must_be_private(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("secret\n")
    pw.chmod(0o644)
    assert "readable by every user" in errors_of(fleet_cfg(tmp_path, username="r1", password_file=str(pw)))
    assert "No such file" in errors_of(fleet_cfg(tmp_path, username="r1", password_file=str(tmp_path / "no")))
    pw.chmod(0o600)
    remote = fleet_cfg(tmp_path, broker="mqtt://farm.example:1883", username="r1", password_file=str(pw))
    assert "in clear: use mqtts://" in errors_of(remote)


# ---- messages ---------------------------------------------------------------------------------------
@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_network_bytes_never_raise_anything_else(payload: bytes) -> None:
    for decode in (decode_command, decode_state, decode_event):
        try:
            decode(payload)
        except FleetMessageError as exc:
            assert str(exc).split(":")[0] in ("cmd", "state", "event", "cmd.method", "cmd.id", "cmd.params")
    reason, seq = decode_estop(payload)  # an e-stop always lands
    assert 0 < len(reason) <= 300 and (seq is None or seq >= 0)


scalars = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20)
json_values = st.recursive(scalars,
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                           max_leaves=20)


@given(st.dictionaries(st.sampled_from(["jsonrpc", "id", "method", "params", "x"]), json_values, max_size=5))
def test_commands_are_fleet_methods_or_refused(msg: dict[str, Any]) -> None:
    try:
        out = decode_command(dumps(msg))
    except FleetMessageError:
        return
    assert out["method"] in FLEET_METHODS and isinstance(out["params"], dict) and set(out) == {
        "jsonrpc", "id", "method", "params"}


@given(st.builds(RobotState, robot=st.from_regex(r"[a-z0-9]{1,10}", fullmatch=True), online=st.booleans(),
                 seq=st.integers(0, 10**9), x_m=st.none() | st.floats(-1e4, 1e4), state=st.sampled_from(
                     ["IDLE", "RUNNING", "PAUSED"]), reasons=st.lists(st.text(max_size=20), max_size=3)))
def test_state_round_trip(state: RobotState) -> None:
    assert decode_state(dumps(state)) == state


def test_big_and_odd_messages() -> None:
    with pytest.raises(FleetMessageError, match="over the 65536"):
        decode_state(b" " * 70_000)
    with pytest.raises(FleetMessageError, match=r"cmd\.method: 'config\.get' is not a fleet method"):
        decode_command(b'{"method": "config.get", "id": 1}')
    assert decode_estop(b"\xff\xfe")[0].startswith("fleet e-stop")
    assert decode_estop(b'{"reason": "person in row 4", "seq": 7}') == ("person in row 4", 7)
    assert decode_state(offline_state("r9")).online is False
    t = Topics("farm/fleet")
    assert t.robot_of(t.state("r1")) == ("r1", "state") and t.robot_of("farm/fleet/estop") is None
    assert dumps({"x": math.nan}) == b'{"x":null}'


# ---- the field and its missions ------------------------------------------------------------------
def test_row_and_headland_missions_are_missions_the_robot_takes() -> None:
    m = PLAN.row_mission("a", 4, -1, 1.0, "raised")
    parsed = parse_mission(m, 1.12)
    assert parsed.steps[0].maneuver == "field" and parsed.steps[0].tool.value == "raised"
    # driven far to near: the frame's origin is row 4's far end, looking back, stopping 1.0 m from the near edge
    x, y = PLAN.point(4, 2.5)
    assert m["field"]["origin"] == [round(x, 4), round(y, 4)] and m["field"]["heading_deg"] == -90.0
    assert m["steps"][0]["length_m"] == 1.5
    h = PLAN.headland_mission("b", 2, 1, 5)
    assert parse_mission(h, 1.12).steps[0].rows == 3 and h["steps"][0]["side"] == "left"
    h = PLAN.headland_mission("c", 5, -1, 4)  # looking back along the field, its left is the field's right
    assert h["steps"][0] == {"maneuver": "headland", "side": "left", "rows": 1}
    row, along = PLAN.locate(*PLAN.point(7, 1.25))
    assert abs(row - 7) < 1e-9 and abs(along - 1.25) < 1e-9


def test_field_file(tmp_path: Path) -> None:
    plan, settings = load_field(Path(__file__).parent.parent / "configs" / "fields" / "fleet-9.toml")
    assert plan.rows == 9 and settings.margin_rows == 1
    bad = tmp_path / "f.toml"
    bad.write_text('[field]\n[[steps]]\nmaneuver = "field"\nrows = 3\nlength_m = 2.0\n'
                   '[coordinator]\nmargin_rows = -1\n')
    with pytest.raises(InputError, match=r"coordinator\.margin_rows"):
        load_field(bad)


def test_sharing_rules() -> None:
    assert split_rows(9, {"a": 0, "b": 3, "c": 6}) == {"a": [0, 1, 2], "b": [3, 4, 5], "c": [6, 7, 8]}
    assert split_rows(4, {"a": 0, "b": 3}) == {"a": [0, 1], "b": [2, 3]}
    assert cells_for(3, 4, 1) == {2, 3, 4, 5}
    assert covered([(0, 1.2), (1.21, 2.5)], 2.5, 0.05) and not covered([(0, 1.0), (1.2, 2.5)], 2.5, 0.05)
    assert math.isclose(overlap([(0, 1.3), (1.2, 2.5)]), 0.1)
    # a row half worked by another robot: over its part with the tool raised, then work the rest
    assert row_parts([(0.0, 1.1)], 2.5, 1, TOL_M) == [(1.1, "raised"), (2.5, None)]
    assert row_parts([(0.0, 1.1)], 2.5, -1, TOL_M) == [(1.1, None), (0.0, "raised")]
    assert row_parts([], 2.5, 1, TOL_M) == [(2.5, None)]


def _state(rid: str, row: int, along: float, heading: float, state: str = "IDLE", t: float = 0.0,
           assignment: str | None = None, instance: str | None = None, **kw: Any) -> RobotState:
    x, y = PLAN.point(row, along)
    return RobotState(robot=rid, online=True, state=state, x_m=x, y_m=y, heading_deg=heading, t=t,
                      energy_wh=0.0, assignment=assignment, instance=instance, **kw)


def test_coordinator_holds_a_turn_until_its_cells_are_free() -> None:
    c = Coordinator(PLAN, CoordinatorSettings(), expected=2)
    c.on_state("r1", _state("r1", 0, -0.2, 90.0))
    c.on_state("r2", _state("r2", 3, -0.2, 90.0))
    jobs = dict(c.plan_step())
    assert set(jobs) == {"r1", "r2"} and jobs["r1"]["method"] == "mission.start"
    assert c.robots["r1"].block == [0, 1, 2] and c.robots["r2"].block == [3, 4, 5, 6, 7, 8]  # r2 keeps its row
    for rid, row in (("r1", 0), ("r2", 3)):  # both rows done, both robots at the far edge at once
        job = c.robots[rid].job
        assert job is not None and job.kind == "row" and job.row == row
        c.on_state(rid, _state(rid, row, 2.6, 90.0, t=100.0))
        c.on_event(rid, {"kind": "mission_end", "assignment": job.id, "outcome": "done", "t": 100.0,
                         "x_m": c.robots[rid].state.x_m, "y_m": c.robots[rid].state.y_m, "energy_wh": 1.0})
    jobs = dict(c.plan_step())
    assert list(jobs) == ["r1"]  # r1 turns 0 -> 1 holding cells -1..2; r2's 3 -> 4 needs 2..5: it waits
    assert jobs["r1"]["params"]["steps"][0]["maneuver"] == "headland"
    assert c.stats["conflicts_avoided"] == 1 and "headland cells [2]" in (c.robots["r2"].waiting or "")
    j = c.robots["r1"].job
    assert j is not None
    c.on_event("r1", {"kind": "mission_end", "assignment": j.id, "outcome": "done", "t": 300.0})
    jobs = dict(c.plan_step())
    assert jobs["r2"]["params"]["steps"][0]["maneuver"] == "headland"
    assert jobs["r1"]["params"]["steps"][0]["maneuver"] == "field"  # r1 into row 1 while r2 turns


class Clock:
    """The coordinator's clock, advanced by hand."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Wire:
    """The coordinator's MQTT client, as far as it publishes: every message kept."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes, bool]] = []

    async def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False) -> None:
        self.sent.append((topic, payload, retain))

    def methods(self, topic: str) -> list[str]:
        return [json.loads(p)["method"] for t, p, _ in self.sent if t == topic and p]


def test_coordinator_hands_on_the_rows_of_a_robot_gone_offline() -> None:
    clock = Clock()
    c = Coordinator(PLAN, CoordinatorSettings(offline_grace_s=15.0), expected=2, clock=clock)
    c.on_state("r1", _state("r1", 0, -0.2, 90.0))
    c.on_state("r2", _state("r2", 4, -0.2, 90.0))
    c.plan_step()
    c.on_state("r2", _state("r2", 4, 1.0, 90.0, state="RUNNING", assignment=c.robots["r2"].job.id))  # type: ignore
    c.on_state("r2", decode_state(offline_state("r2")))
    clock.t += 14.9  # within the grace: its job and rows wait for its fresh state
    c.plan_step()
    assert c.stats["offline"] == 1 and c.robots["r2"].out is None and c.robots["r2"].job is not None
    assert c.stats["reassignments"] == 0 and c.rows[4].claimed == "r2"
    clock.t += 0.1
    c.plan_step()
    assert c.robots["r2"].out == "offline (last will)" and c.robots["r2"].job is None
    book = c.rows[4]
    assert len(book.spans) == 1 and book.spans[0][:2] == ("r2", 0.0) and abs(book.spans[0][2] - 1.0) < 1e-6
    assert book.orphan and c.stats["reassignments"] == 5  # rows 4 (the rest of it) to 8


async def test_coordinator_status_over_jsonrpc(tmp_path: Path) -> None:
    import asyncio
    import contextlib
    import json
    import os
    import stat

    from idrive.fleet.cli import serve_status

    c = Coordinator(PLAN, CoordinatorSettings(), expected=1)
    path = str(tmp_path / "c.sock")
    task = asyncio.create_task(serve_status(c, path))
    try:
        for _ in range(500):
            if os.path.exists(path):
                break
            await asyncio.sleep(0.01)
        r, w = await asyncio.open_unix_connection(path)
        w.write(b'{"jsonrpc":"2.0","id":1,"method":"status"}\n{"jsonrpc":"2.0","id":2,"method":"mission.start"}\n')
        await w.drain()
        status, other = json.loads(await r.readline()), json.loads(await r.readline())
        w.close()
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    res = status["result"]
    assert res["rows"] == 9 and res["rows_done"] == 0 and res["robots"] == {} and res["finished"] is False
    assert set(res["energy_per_row_wh"]) == {str(i) for i in range(9)} and "m_per_h" in res
    assert other["error"]["code"] == -32601


def test_fleet_verbs_refuse_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from idrive.cli import main

    field = str(Path(__file__).parent.parent / "configs" / "fields" / "fleet-9.toml")
    assert main(["fleet", "run", str(tmp_path / "none.toml")]) == 2
    assert main(["fleet", "run", field, "--broker", "http://x"]) == 2
    assert "--broker: 'http://x': the scheme must be mqtt://" in capsys.readouterr().err
    assert main(["fleet", "simulate", field, "--robots", "0"]) == 2
    assert main(["fleet", "run", str(Path(__file__).parent.parent / "configs" / "missions" / "demo.toml")]) == 2
    assert "a field file has exactly one step" in capsys.readouterr().err


def test_coordinator_hands_on_the_rows_of_a_robot_that_faults() -> None:
    c = Coordinator(PLAN, CoordinatorSettings(), expected=2)
    c.on_state("r1", _state("r1", 0, -0.2, 90.0))
    c.on_state("r2", _state("r2", 5, -0.2, 90.0))
    c.plan_step()
    job = c.robots["r2"].job
    assert job is not None
    c.on_state("r2", _state("r2", 5, 0.8, 90.0, state="FAULT", assignment=job.id))
    assert c.robots["r2"].out == "FAULT" and c.robots["r2"].job is None
    assert [i for i, b in c.rows.items() if b.orphan] == [4, 5, 6, 7, 8]  # r2's block
    assert c.rows[5].spans == [("r2", 0.0, pytest.approx(0.8))]
    # r1, done with its own block (0-3) at row 3's far end, takes the nearest of them next
    for i in range(4):
        c.rows[i].spans.append(("r1", 0.0, 2.5))
    c.robots["r1"].job = None
    c.robots["r1"].row, c.robots["r1"].end, c.robots["r1"].facing_in, c.robots["r1"].travel = 3, 1, False, 1
    jobs = dict(c.plan_step())
    assert jobs["r1"]["params"]["steps"][0] == {"maneuver": "headland", "side": "left", "rows": 1}
    assert c.rows[4].claimed == "r1"


# ---- flaps, restarts and a robot id used twice -------------------------------------------------------
T = Topics("idrive/fleet")


def _two_robots(clock: Clock, wire: Wire) -> tuple[Coordinator, str, RobotState]:
    """r1 and r2 placed, each on its first row; r2 running its job, 0.6 m in. Returns (c, job id, r2's state)."""
    c = Coordinator(PLAN, CoordinatorSettings(offline_grace_s=15.0), expected=2, clock=clock)
    c.client = wire  # type: ignore[assignment]
    c.on_state("r1", _state("r1", 0, -0.2, 90.0, instance="tab1:11:aa"))
    c.on_state("r2", _state("r2", 4, -0.2, 90.0, instance="tab2:22:bb"))
    c.plan_step()
    job = c.robots["r2"].job
    assert job is not None
    running = _state("r2", 4, 0.6, 90.0, state="RUNNING", assignment=job.id, instance="tab2:22:bb")
    c.on_state("r2", running)
    return c, job.id, running


async def _sent(c: Coordinator) -> None:
    await asyncio.gather(*list(c._tasks))


async def test_a_robot_that_flaps_keeps_its_job_and_is_not_aborted() -> None:
    clock, wire = Clock(), Wire()
    c, job_id, running = _two_robots(clock, wire)
    for _ in range(3):  # cut off the broker three times in a few seconds: its will, then its fresh state
        c.on_state("r2", decode_state(offline_state("r2", "tab2:22:bb")))
        clock.t += 1.5
        c.plan_step()
        c.on_state("r2", running)
    await _sent(c)
    r2 = c.robots["r2"]
    assert wire.methods(T.cmd("r2")) == []  # no abort, no second job
    assert c.stats["offline"] == 3 and r2.out is None and r2.job is not None and r2.job.id == job_id
    assert c.stats["reassignments"] == 0 and not any(b.orphan for b in c.rows.values())
    backs = [e for e in c.log if e["what"] == "robot_back"]
    assert [(e["resumed"], e["offline_s"]) for e in backs] == [(True, 1.5)] * 3
    # the bookkeeping went on: the row ends and is booked once, whole
    c.on_state("r2", _state("r2", 4, 2.5, 90.0, state="IDLE", t=50.0, instance="tab2:22:bb"))
    x, y = PLAN.point(4, 2.5)
    c.on_event("r2", {"kind": "mission_end", "assignment": job_id, "outcome": "done", "t": 50.0, "x_m": x, "y_m": y,
                      "energy_wh": 1.0})
    assert c.rows[4].spans == [("r2", 0.0, pytest.approx(2.5))] and r2.job is None


async def test_a_robot_back_too_late_or_restarted_is_left_out() -> None:
    clock, wire = Clock(), Wire()
    c, _, running = _two_robots(clock, wire)
    # r2 gone longer than the grace: its rows go on, and back still driving it is told to abort
    c.on_state("r2", decode_state(offline_state("r2", "tab2:22:bb")))
    clock.t += 15.0
    c.plan_step()
    assert c.robots["r2"].out == "offline (last will)" and c.rows[4].orphan
    c.on_state("r2", running)
    await _sent(c)
    assert wire.methods(T.cmd("r2")) == ["mission.abort"]
    # r1 restarted within the grace (another instance, idle): its job is gone, it is out, nothing aborted
    c.on_state("r1", _state("r1", 0, 0.5, 90.0, state="RUNNING", assignment=c.robots["r1"].job.id,  # type: ignore
                            instance="tab1:11:aa"))
    c.on_state("r1", decode_state(offline_state("r1", "tab1:11:aa")))
    clock.t += 3.0
    c.on_state("r1", _state("r1", 0, 0.5, 90.0, instance="tab1:99:cc"))
    await _sent(c)
    assert c.robots["r1"].out is not None and c.robots["r1"].out.startswith("restarted while offline")
    assert wire.methods(T.cmd("r1")) == [] and [i for i, b in c.rows.items() if b.orphan][:1] == [0]


async def test_coordinator_names_a_robot_id_two_daemons_answer_to() -> None:
    clock, wire = Clock(), Wire()
    c, _, running = _two_robots(clock, wire)
    other = running.model_copy(update={"instance": "spare:33:dd"})
    for seen in (other, running, other):  # two daemons taking turns on r2's topic
        c.on_state("r2", seen)
    dup = [e for e in c.log if e["what"] == "robot_duplicate"]
    assert len(dup) == 1 and dup[0]["robot"] == "r2"
    assert "spare:33:dd" in dup[0]["detail"] and "tab2:22:bb" in dup[0]["detail"]
    assert (c.robots["r2"].out or "").startswith("duplicate robot id") and c.robots["r2"].job is None
    # the robot's own word is enough: r1 says its id is in use elsewhere
    c.on_state("r1", _state("r1", 0, 0.2, 90.0, instance="tab1:11:aa", duplicate="spare:44:ee: publishes ..."))
    assert c.robots["r1"].out == "duplicate robot id: spare:44:ee: publishes ..."
    assert c.plan_step() == []


def test_seat_finds_a_second_daemon_with_its_robot_id() -> None:
    def state(inst: str, online: bool = True) -> RobotState:
        return RobotState(robot="r1", online=online, instance=inst)

    seat = Seat("r1", "tab:100:aa", clock=Clock())
    seat.joined()
    assert not seat.on_own_state(state("tab:99:zz"), retained=True)  # the previous run's last state
    seat.sent_state()
    assert not seat.on_own_state(state("tab:100:aa"), retained=False)  # its own, back from the broker
    assert not seat.on_own_state(state("tab:99:zz", online=False), retained=False)  # the previous run's late will
    seat.joined()  # the network lost: its own will is what it finds
    assert not seat.on_own_state(state("tab:100:aa", online=False), retained=True)
    assert seat.duplicate is None and seat.refuses("mission.start") is None and seat.retry_s(1.0) == 1.0
    seat.joined()  # taken over: the other's will is there
    assert seat.on_own_state(state("spare:7:bb", online=False), retained=True)
    d = seat.duplicate
    assert d is not None and d["other"] == "spare:7:bb" and "took this robot's broker session" in d["how"]
    assert "spare:7:bb" in (seat.refuses("mission.start") or "") and seat.refuses("mission.resume")
    assert seat.refuses("mission.pause") is None and seat.refuses("mission.abort") is None
    assert seat.retry_s(1.0) == DUPLICATE_RETRY_S and "spare:7:bb" in (seat.state_note() or "")
    live = Seat("r1", "a:1:aa")
    live.joined()
    live.sent_state()
    assert live.on_own_state(state("b:2:bb"), retained=False) and live.duplicate is not None


def test_broker_config_ties_sessions_to_logins_and_bounds_messages(tmp_path: Path) -> None:
    lines = Broker(["r1"], workdir=tmp_path).config_lines(tmp_path / "passwd")
    assert "use_username_as_clientid true" in lines and "persistence false" in lines
    assert f"message_size_limit {MAX_PAYLOAD}" in lines and f"max_packet_size {MAX_PACKET}" in lines
    assert "persistence true" in Broker(["r1"], workdir=tmp_path, persistence=True).config_lines(tmp_path / "p")
    # the bound holds the longest messages of ours: a full state, an assignment
    full = RobotState(robot="r" * 64, online=True, state="S" * 32, phase="p" * 32, mission="m" * 200,
                      assignment="a" * 100, reasons=["x" * 200] * 20, policy="p" * 300, instance="i" * 120,
                      duplicate="d" * 500)
    assert len(dumps(full)) < MAX_PAYLOAD // 4
    job = dumps({"jsonrpc": "2.0", "id": "r1-1", "method": "mission.start",
                 "params": PLAN.row_mission("r1-1", 4, -1, 1.0, "raised")})
    assert len(job) < MAX_PAYLOAD // 16
    assert len(Topics("p" * 200).reply("r" * 64)) + 200 < MAX_PACKET - MAX_PAYLOAD



def test_the_coordinators_retained_status_stays_within_the_brokers_limit() -> None:
    small = Coordinator(PLAN, CoordinatorSettings())
    assert json.loads(small.status_payload())["spans"] == {str(i): [] for i in range(9)}
    big = Coordinator(FieldPlan("wide", (0.0, 0.0), 90.0, 0.75, 4000, 2.5), CoordinatorSettings())
    assert len(dumps(big.status())) > MAX_PAYLOAD  # a wide field's ledger is over what the broker relays
    out = big.status_payload()
    assert len(out) <= MAX_PAYLOAD and "spans" not in json.loads(out) and json.loads(out)["rows"] == 4000
