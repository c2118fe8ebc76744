"""The rows are the field's: the row a robot drives is the row the map draws, and a robot that does not
stand at a row's start drives to it (on the row's line behind it) or is refused with the distance.

A row's length once counted from wherever the robot stood, while ``/field/rows`` drew it from the
field's origin: a robot started at x = 0.98 drove to 2.98 where the map's row ended at 2.0, and the
second row of ``configs/missions/headland.toml`` ran from 5.69 to 0.69 (the headland's turns land the
frame past the row's start) where the map drew 5.0 to 0.0. Here the recorded ``/field/rows`` GeoJSON,
turned back into the grid through ``[field] geo_origin`` (``idrive.recording.geo``), is held against
the simulator's ground truth where each row began and ended.
"""

from __future__ import annotations

import asyncio
import bisect
import json
import math
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from idrive.bench.nav import TruthLog
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.cli import main
from idrive.config import AppConfig, load_config
from idrive.control.mission import Mission, load_mission, parse_mission
from idrive.control.nav import RowLeg, mission_rows, row_start
from idrive.control.supervisor import MissionRefused, Supervisor
from idrive.daemon.ctl import Client, CtlError
from idrive.daemon.missions import field_rows as page_rows
from idrive.daemon.service import Daemon
from idrive.errors import InputError
from idrive.recording import geo
from idrive.review.payload import Decoder
from idrive.wire.jsonrpc import AppError
from tests.conftest import mission as shipped
from tests.daemon_helpers import run_in_process

ORIGIN = {"lat": 48.137, "lon": 11.575, "alt": 520.0, "heading_deg": 20.0}
HEADING = 30.0  # the row's direction in the grid: neither axis, so x and y both count
START = (1.5, -2.0)  # the field's origin: the row's start
LENGTH = 2.0
H = math.radians(HEADING)
U = (math.cos(H), math.sin(H))  # along the row
N = (-math.sin(H), math.cos(H))  # to its left


def row_mission(length_m: float = LENGTH) -> Mission:
    return parse_mission({"name": "one-row", "field": {"origin": list(START), "heading_deg": HEADING},
                          "steps": [{"maneuver": "row", "length_m": length_m}]}, 1.12)


def standing(along: float = 0.0, left: float = 0.0) -> dict[str, Any]:
    """The simulated robot's start pose: ``along`` the row from its start, ``left`` of its line, facing along it."""
    return {"sim.start_x_m": START[0] + along * U[0] + left * N[0],
            "sim.start_y_m": START[1] + along * U[1] + left * N[1], "sim.start_heading_deg": HEADING}


def config(**over: Any) -> AppConfig:
    return load_config(None, {"field.geo_origin": ORIGIN, **over})


def drawn_rows(path: Path) -> dict[int, tuple[tuple[float, float], tuple[float, float]]]:
    """The recorded /field/rows, each row's two ends back in the grid through the geo origin."""
    dec, docs = Decoder(), []
    with path.open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=["/field/rows"]):
            assert schema is not None
            docs.append(json.loads(dec.as_json(channel, msg.data, schema)["geojson"]))
    assert len(docs) == 1
    o = geo.origin_of(ORIGIN)
    assert o is not None
    out = {}
    for feat in docs[0]["features"]:
        (lon0, lat0), (lon1, lat1) = feat["geometry"]["coordinates"]
        a, b = geo.geodetic_to_grid(lat0, lon0, 0.0, o), geo.geodetic_to_grid(lat1, lon1, 0.0, o)
        out[feat["properties"]["row"]] = ((a[0], a[1]), (b[0], b[1]))
    return out


def truth_at(log: TruthLog, t: float) -> tuple[float, float]:
    """Where the robot truly was at ``t`` (it stands still as a leg begins or ends)."""
    i = min(bisect.bisect_left(log.t, t), len(log.t) - 1)
    return log.truth[i].x_m, log.truth[i].y_m


def driven_rows(log: TruthLog) -> list[tuple[int, tuple[float, float], tuple[float, float]]]:
    """(row, truth where its row leg began, truth where it ended) for every row driven."""
    begins = [r for r in log.legs if r.kind == "row" and r.event == "begin"]
    ends = {(r.step, r.leg): r for r in log.legs if r.kind == "row" and r.event == "end"}
    return [(b.row, truth_at(log, b.t), truth_at(log, ends[(b.step, b.leg)].t)) for b in begins]


def run(cfg: AppConfig, mission: Mission, path: Path) -> tuple[dict[str, Any], TruthLog]:
    log = TruthLog()

    def setup(_sup: Supervisor, bus: Bus) -> None:
        log.attach(bus)

    return simulate(cfg, mission, log_path=str(path), setup=setup), log


def gap(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def assert_map_is_track(path: Path, log: TruthLog, rows: int) -> None:
    """Each row driven starts and ends, in the truth, within 1 cm of the ends the map draws for it."""
    drawn = drawn_rows(path)
    driven = driven_rows(log)
    assert len(driven) == rows and set(drawn) == {r for r, _, _ in driven}
    for row, start, end in driven:
        ends = drawn[row]  # drawn in the field's heading: a row driven back starts at the far end
        far_first = gap(start, ends[1]) < gap(start, ends[0])
        want_start, want_end = (ends[1], ends[0]) if far_first else ends
        assert gap(start, want_start) < 0.01, (row, start, want_start)
        assert gap(end, want_end) < 0.01, (row, end, want_end)


# ---- the map and the track --------------------------------------------------------------------------
def test_a_robot_at_the_rows_start_drives_the_row_the_map_draws(tmp_path: Path) -> None:
    result, log = run(config(**standing()), row_mission(), tmp_path / "at.mcap")
    assert result["final_state"] == "IDLE" and result["faults"] == []
    assert [r.kind for r in log.legs] == ["row", "row"]  # no drive to the start: it stands there
    assert_map_is_track(tmp_path / "at.mcap", log, 1)
    start, end = drawn_rows(tmp_path / "at.mcap")[0]  # the field's row: its origin, LENGTH along its heading
    assert gap(start, START) < 1e-3 and gap(end, (START[0] + LENGTH * U[0], START[1] + LENGTH * U[1])) < 1e-3


def test_a_robot_behind_the_start_on_the_line_drives_to_it_then_the_row(tmp_path: Path) -> None:
    """0.7 m behind the start (where a headland lands it): the drive there first, tool raised, then the row
    as drawn; the row's own figures cover the row, not the way to it."""
    result, log = run(config(**standing(along=-0.7)), row_mission(), tmp_path / "behind.mcap")
    assert result["final_state"] == "IDLE" and result["faults"] == []
    assert [(r.kind, r.event) for r in log.legs] == [("approach", "begin"), ("approach", "end"), ("row", "begin"),
                                                     ("row", "end")]
    assert_map_is_track(tmp_path / "behind.mcap", log, 1)
    row = result["steps"][0]["rows"][0]
    assert row["distance_m"] == pytest.approx(LENGTH, abs=0.02)  # the row alone, not its 0.7 m approach


def test_the_headland_missions_second_row_is_the_one_on_the_map(tmp_path: Path) -> None:
    """configs/missions/headland.toml: the second row once began where the headland's turns left the
    frame, 0.69 m past the map's row, and ended 0.69 m short of the map's end."""
    result, log = run(config(), shipped("headland"), tmp_path / "headland.mcap")
    assert result["final_state"] == "IDLE" and result["faults"] == []
    assert [r.kind for r in log.legs if r.event == "begin"] == ["row", "headland_turn", "advance", "headland_turn",
                                                                "approach", "row"]
    assert_map_is_track(tmp_path / "headland.mcap", log, 2)


# ---- refused, with the distance and the direction ---------------------------------------------------
def test_a_robot_off_the_rows_line_is_refused_naming_the_distance(tmp_path: Path) -> None:
    with pytest.raises(MissionRefused) as exc:
        simulate(config(**standing(along=-0.2, left=0.3)), row_mission())
    (error,) = exc.value.errors
    assert error.startswith("field.origin: row 0 starts at (1.500, -2.000), heading 30.0°")
    assert "0.30 m to the left of the row's line (0.20 m behind the start)" in error


def test_a_robot_past_the_start_is_refused_by_simulate_with_exit_2_naming_the_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The run that found it: the robot at x = 0.98 on a row from the origin."""
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[sim]\nstart_x_m = 0.98\n")
    path = tmp_path / "row.toml"
    path.write_text('name = "row"\n[field]\norigin = [0.0, 0.0]\n[[steps]]\nmaneuver = "row"\nlength_m = 2.0\n')
    assert main(["simulate", str(path), "--config", str(cfg), "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err.startswith(f"{path}: field.origin: row 0 starts at (0.000, 0.000), heading 0.0°; the robot "
                              "stands 0.98 m past the start, into the row: it cannot drive back to it")
    assert "Traceback" not in out.err


def test_mission_start_answers_the_refusal_and_nothing_moves(tmp_path: Path) -> None:
    cfg = load_config(None, {**standing(along=-0.2, left=-0.12), "daemon.log_dir": ""})

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(tmp_path / "d.sock")
        try:
            with pytest.raises(CtlError) as exc:
                await c.call("mission.start", {"name": "one-row", "field": {"origin": list(START),
                                                                            "heading_deg": HEADING},
                                               "steps": [{"maneuver": "row", "length_m": 2.0}]})
            await asyncio.sleep(2.0)
            return {"code": exc.value.code, "message": exc.value.message, "status": await c.call("status")}
        finally:
            await c.close()

    out = run_in_process(cfg, tmp_path / "d.sock", scenario)
    assert out["code"] == AppError.REFUSED
    assert out["message"].startswith("field.origin: row 0 starts at (1.500, -2.000), heading 30.0°; the robot "
                                     "stands 0.12 m to the right of the row's line (0.20 m behind the start)")
    assert out["status"]["state"] == "IDLE" and out["status"]["mission"] is None


def test_a_row_after_a_straight_step_that_left_the_robot_past_its_start_faults_naming_it() -> None:
    m = parse_mission({"name": "straight-then-row", "field": {"origin": list(START), "heading_deg": HEADING},
                       "steps": [{"maneuver": "straight", "cycles": 1}, {"maneuver": "row", "length_m": 2.0}]}, 1.12)
    result = simulate(config(**standing()), m)
    assert result["final_state"] == "FAULT"
    (fault,) = result["faults"]
    head = "steps.1 (row): row 0 starts at (1.500, -2.000), heading 30.0°; the robot stands "
    tail = " m past the start, into the row: it cannot drive back to it"
    assert fault["reason"].startswith(head) and fault["reason"].endswith(tail), fault["reason"]
    assert 0.8 < float(fault["reason"][len(head):-len(tail)]) < 1.2  # one cycle's advance


# ---- the rule, and one set of numbers for the row controller, the recording and the page -------------
@pytest.mark.parametrize(("along", "left", "check_line", "approach", "says"), [
    (0.0, 0.0, True, 0.0, None),
    (0.04, -0.04, True, 0.0, None),  # within nav.start_tolerance_m: it begins where it stands
    (-0.04, 0.0, True, 0.0, None),
    (-0.7, 0.03, True, 0.7, None),  # on the line behind: drive there
    (-9.5, 0.0, True, 9.5, None),
    (-10.5, 0.0, True, 0.0, "10.50 m behind the start on the row's line, farther than nav.approach_max_m (10 m)"),
    (0.06, 0.0, True, 0.0, "0.06 m past the start, into the row"),
    (-0.7, 0.08, True, 0.0, "0.08 m to the left of the row's line (0.70 m behind the start)"),
    (0.3, -0.5, True, 0.0, "0.50 m to the right of the row's line (0.30 m past the start)"),
    (-0.7, 0.08, False, 0.7, None),  # a headland put it there: the row controller takes in the rest
])
def test_where_the_robot_stands_decides(along: float, left: float, check_line: bool, approach: float,
                                        says: str | None) -> None:
    m = row_mission()
    assert m.field is not None
    leg = mission_rows(m)[0]
    x, y = START[0] + along * U[0] + left * N[0], START[1] + along * U[1] + left * N[1]
    got = row_start(m.field, leg, x, y, 0.05, 10.0, check_line=check_line)
    assert got.ahead_m == pytest.approx(along, abs=1e-9) and got.left_m == pytest.approx(left, abs=1e-9)
    assert got.approach_m == pytest.approx(approach, abs=1e-9)
    if says is None:
        assert got.refused is None
    else:
        assert got.refused is not None and says in got.refused, got.refused


def test_a_row_step_starts_where_the_last_row_ended_and_the_map_and_page_say_so() -> None:
    m = parse_mission({"field": {"origin": [0.0, 0.0], "heading_deg": 0.0, "row_spacing_m": 0.75},
                       "steps": [{"maneuver": "row", "length_m": 3.0}, {"maneuver": "row", "length_m": 2.0},
                                 {"maneuver": "headland", "side": "left"}, {"maneuver": "row", "length_m": 4.0},
                                 {"maneuver": "headland", "side": "right"},
                                 {"maneuver": "field", "rows": 2, "length_m": 6.0}]}, 1.12)
    legs = mission_rows(m)
    assert [(leg.row, leg.travel, leg.start_m, leg.end_m) for leg in legs] == [
        (0, 1, 0.0, 3.0), (0, 1, 3.0, 5.0), (1, -1, 5.0, 1.0), (2, 1, 0.0, 6.0), (3, -1, 6.0, 0.0)]
    assert all(isinstance(leg, RowLeg) and leg.length_m == abs(leg.end_m - leg.start_m) for leg in legs)
    # the field step's rows span its edges, whatever the row steps before it did
    assert geo.field_rows(m) == [(0, (0.0, 0.0), (5.0, 0.0)), (1, (1.0, 0.75), (5.0, 0.75)),
                                 (2, (0.0, 1.5), (6.0, 1.5)), (3, (0.0, 2.25), (6.0, 2.25))]
    assert page_rows(m) == [[0.0, 0.0, 5.0, 0.0], [1.0, 0.75, 5.0, 0.75], [0.0, 1.5, 6.0, 1.5],
                            [0.0, 2.25, 6.0, 2.25]]


def test_the_rules_bounds_are_config_keys() -> None:
    cfg = load_config(None, {"nav.start_tolerance_m": 0.02, "nav.approach_max_m": 0.0})
    assert (cfg.nav.start_tolerance_m, cfg.nav.approach_max_m) == (0.02, 0.0)
    for key, bad in (("nav.start_tolerance_m", 0.0), ("nav.approach_max_m", -1.0)):
        with pytest.raises(InputError) as exc:
            load_config(None, {key: bad})
        assert any(e.startswith(f"{key}: ") for e in exc.value.errors)


def test_with_approach_max_0_a_robot_behind_the_start_is_refused() -> None:
    with pytest.raises(MissionRefused) as exc:
        simulate(config(**standing(along=-0.7), **{"nav.approach_max_m": 0.0}), row_mission())
    assert "0.70 m behind the start on the row's line, farther than nav.approach_max_m (0 m)" in exc.value.errors[0]


def test_every_shipped_row_mission_has_its_first_row_at_the_field_origin() -> None:
    """The simulation puts the robot at the field's origin: every shipped mission with rows starts there."""
    for name in ("row", "headland", "field"):
        m = load_mission(Path(__file__).parent.parent / "configs" / "missions" / f"{name}.toml", 1.12)
        assert m.field is not None
        first = mission_rows(m)[0]
        assert first.start_m == 0.0 and first.row == 0 and first.travel == 1


def test_a_fleet_row_job_in_parts_begins_each_part_where_the_one_before_stops() -> None:
    """A row another robot worked in part is driven in parts (tool raised over the worked stretch): each
    part's mission is the stretch it drives, so the robot stands at its start when it begins."""
    from idrive.fleet.plan import FieldPlan

    plan = FieldPlan("f", (0.0, 0.0), 90.0, 0.75, 4, 20.0)
    whole = parse_mission(plan.row_mission("a", 2, -1, 8.0, "raised"), 1.12)  # far edge to 8 m
    part = parse_mission(plan.row_mission("b", 2, -1, 0.0, None, from_along=8.0), 1.12)  # 8 m on to the near edge
    assert whole.field is not None and part.field is not None
    (a,), (b,) = mission_rows(whole), mission_rows(part)
    assert (a.start_m, a.end_m, b.start_m, b.end_m) == (0.0, 12.0, 0.0, 8.0)
    ends = [geo.field_rows(m)[0] for m in (whole, part)]
    assert gap(ends[0][1], plan.point(2, 20.0)) < 1e-3 and gap(ends[0][2], plan.point(2, 8.0)) < 1e-3
    assert gap(ends[1][1], plan.point(2, 8.0)) < 1e-3 and gap(ends[1][2], plan.point(2, 0.0)) < 1e-3
