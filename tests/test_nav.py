"""Row following, headland turns and whole fields on the simulated soil.

Kept cheap for a loaded machine: 12 m rows on two seeds (each leaves the 10 cm margin within 12 m
without control), a 3-row field of 5 m rows (both headland sides, both directions). The long rows
and the 6-row field are ``idrive bench nav``'s, against the simulator's truth."""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import pytest

from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import load_config, validate_config
from idrive.control._state import Event
from idrive.control.mission import parse_mission
from idrive.control.nav import row_line
from idrive.control.supervisor import MissionFinished, Supervisor
from idrive.errors import InputError
from tests.conftest import mission

# its module fixtures are costly: under xdist every test of the file runs on one worker
pytestmark = pytest.mark.xdist_group("test_nav")

SEEDS = (3, 5)
ROW_M = 12.0
MARGIN_M = 0.10  # 0.75 m rows, 0.55 m robot: 0.1 m a side


def row_figures(seed: int, control: bool = True) -> dict[str, Any]:
    cfg = validate_config({"sim": {"seed": seed}, "nav": {"row_control": control}})
    m = parse_mission({"field": {"origin": [0.0, 0.0], "heading_deg": 0.0},
                       "steps": [{"maneuver": "row", "length_m": ROW_M}]}, 1.12)
    step = simulate(cfg, m)["steps"][0]
    return {k: step[k] for k in ("cross_track_rms_m", "cross_track_max_m", "cycles", "distance_m")}


@pytest.fixture(scope="module")
def rows() -> dict[tuple[int, bool], dict[str, Any]]:
    """The 12 m row on every seed, with and without the controller, two at a time."""
    jobs = [(s, c) for s in SEEDS for c in (True, False)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        results = pool.map(row_figures, [s for s, _ in jobs], [c for _, c in jobs])
        return dict(zip(jobs, results, strict=True))


@pytest.mark.parametrize("seed", SEEDS)
def test_a_row_stays_on_the_line_and_ends_at_its_length(rows: dict[tuple[int, bool], dict[str, Any]],
                                                         seed: int) -> None:
    r = rows[(seed, True)]
    assert r["cross_track_rms_m"] <= 0.02
    assert r["cross_track_max_m"] <= 0.05
    assert r["distance_m"] == pytest.approx(ROW_M, abs=0.03)  # the last stroke shortened to the row's end
    # the paper's ~1 m per cycle, and at most one short cycle more at the end: the last contraction's travel
    # is capped near what is left (a dropout must not carry it past), so a slip may leave a little for one more
    assert ROW_M / 1.05 <= r["cycles"] <= ROW_M / 0.95 + 1


@pytest.mark.parametrize("seed", SEEDS)
def test_without_control_the_same_seeds_drift_at_least_twice_as_far(
    rows: dict[tuple[int, bool], dict[str, Any]], seed: int
) -> None:
    # on these 12 m rows the soil's patches drift the robot 5-23 cm uncontrolled (measured with seeds 3, 5);
    # what control must show here is that it takes most of that drift away
    assert rows[(seed, False)]["cross_track_max_m"] > 0.025
    assert rows[(seed, False)]["cross_track_max_m"] > 2 * rows[(seed, True)]["cross_track_max_m"]


def test_headland_ends_on_the_next_row_heading_the_other_way() -> None:
    m = mission("headland")
    assert m.field is not None
    captured: dict[str, float] = {}

    def setup(sup: Supervisor, bus: Bus) -> None:
        def on_leg(topic: str, rec: Any) -> None:
            if rec.kind == "headland_turn" and rec.event == "end" and rec.leg == 3:
                w = sup.devices.slide.backend.world  # type: ignore[union-attr]
                line = row_line(m.field, 1, -1)  # type: ignore[arg-type]
                captured["xt"] = line.cross_track(w.pose.x, w.pose.y)
                captured["hdg"] = (math.degrees(w.pose.theta) - line.heading_deg + 180) % 360 - 180
        bus.listen(on_leg, ["/nav/leg"])

    r = simulate(load_config(None), m, setup=setup)
    assert r["final_state"] == "IDLE"
    assert abs(captured["xt"]) <= 0.05
    assert abs(captured["hdg"]) <= 3.0
    back = r["steps"][2]
    assert back["cross_track_max_m"] <= 0.08


def test_a_field_of_three_rows_ends_every_row_on_the_fields_edge() -> None:
    """Rows back and forth with headlands on both sides between: every row on its line, and every
    row ending on the field's edge (length_m from the first row's start), however far past the
    edge the headland's turns on the spot left the frame when the row began."""
    m = parse_mission({"field": {"origin": [0.0, 0.0], "heading_deg": 90.0, "row_spacing_m": 0.75},
                       "steps": [{"maneuver": "field", "rows": 3, "length_m": 5.0, "first_turn": "left"}]}, 1.12)
    legs: list[Any] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        bus.listen(lambda t, rec: legs.append(rec), ["/nav/leg"])

    r = simulate(load_config(None), m, setup=setup)
    assert r["final_state"] == "IDLE" and r["faults"] == []
    field = r["steps"][0]
    assert field["rows_completed"] == 3
    rows = field["rows"]
    assert field["area_m2"] == pytest.approx(sum(row["distance_m"] for row in rows) * 0.75, abs=0.01)
    assert rows[0]["distance_m"] == pytest.approx(5.0, abs=0.03)
    for row in rows:
        assert row["cross_track_max_m"] <= 0.05
        assert 5.0 - 0.03 <= row["distance_m"] <= 6.0  # from past the edge (the headland) to the edge
        assert row["energy_wh"] > 0 and row["duration_s"] > 0
    ends = [rec for rec in legs if rec.kind == "row" and rec.event == "end"]
    assert [round(rec.end_along_m, 6) for rec in ends] == [5.0, 0.0, 5.0]  # the field's edges on each line


def test_rows_need_a_field_table() -> None:
    with pytest.raises(InputError) as exc:
        parse_mission({"steps": [{"maneuver": "row", "length_m": 30}]}, 1.12)
    assert "steps.0 (row) needs a [field] table" in exc.value.errors[0]


def test_pause_and_resume_a_row_resumes_on_the_line() -> None:
    """Paused mid-row and pushed 6 cm aside and 3° off while paused: it steers back to the line."""
    m = parse_mission({"field": {"origin": [0.0, 0.0], "heading_deg": 0.0},
                       "steps": [{"maneuver": "row", "length_m": 12.0}]}, 1.12)
    seen: dict[str, float] = {}

    async def nudge(sup: Supervisor) -> None:
        import asyncio

        from sim_backends.kinematics import Pose

        while not (sup.fsm.phase.value == "contracting" and sup.fsm.cycle >= 3):
            await asyncio.sleep(0.5)
        await asyncio.sleep(10.0)
        assert sup.dispatch(Event.PAUSE, reason="operator").ok
        await asyncio.sleep(5.0)
        w = sup.devices.slide.backend.world  # type: ignore[union-attr]
        w.pose = Pose(w.pose.x, w.pose.y + 0.06, w.pose.theta + math.radians(3.0))
        await asyncio.sleep(30.0)
        seen["paused_xt"] = w.pose.y
        assert sup.dispatch(Event.RESUME).ok
        while sup.fsm.mission is not None:
            await asyncio.sleep(1.0)
        seen["end_xt"] = w.pose.y
        seen["end_hdg"] = math.degrees(w.pose.theta)
        raise MissionFinished

    r = simulate(load_config(None), m, extra_tasks=[nudge], until_done=False)
    assert r["final_state"] == "IDLE"
    assert seen["paused_xt"] > 0.05
    assert abs(seen["end_xt"]) < 0.03 and abs(seen["end_hdg"]) < 2.0


def test_rpc_mission_start_takes_a_field() -> None:
    from idrive.daemon.methods import MissionStartParams

    p = MissionStartParams.model_validate({"field": {"heading_deg": 90.0},
                                           "steps": [{"maneuver": "row", "length_m": 5.0}]})
    assert p.field == {"heading_deg": 90.0}
