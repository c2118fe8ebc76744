"""The simulated robot reproduces the paper's figures (shared/reference/paper-figures.md), from its
force model (docs/model.md), on the paper's conditions: the straight run on the soil bin (loam), the
turn calibrated on concrete and repeated on the soil bin."""

from __future__ import annotations

import functools
import json
from typing import Any

import pytest

from idrive.bench.paper import markdown, paper_figures
from idrive.bench.simulate import simulate
from idrive.config import load_config
from idrive.control.mission import Mission, TurnStep, parse_mission
from tests.conftest import mission

# its module fixtures are costly: under xdist every test of the file runs on one worker
pytestmark = pytest.mark.xdist_group("test_paper")


@functools.cache
def run(name: str, seed: int = 1) -> dict[str, Any]:
    return simulate(load_config(None, {"sim.seed": seed}), mission(name))


def run_mission(m: Mission, seed: int = 1) -> dict[str, Any]:
    return simulate(load_config(None, {"sim.seed": seed}), m)


# The figures a constant was set to produce (docs/model.md §6): they agree by construction, so within 5 %
# here checks only that nothing moved them. Each is named with the constant in the table.
FITTED = (
    "advance, 5 straight cycles", "time per straight cycle", "drive current pulling the implement",
    "drive current, slide back to the front", "turn per cycle (3 cycles for 180°)", "turn per cycle, soil bin",
    "drive current turning",
)
# The figures nothing was fitted to: the model's predictions. Each is reported with its deviation, whatever it
# is; the ones that come out within 5 % are listed here, the others (the run's mean power, the footprint in
# the start frame) are reported outside it and checked to be reported so, not hidden.
PREDICTED_WITHIN_5_PERCENT = ("power, straight weeding (contraction strokes)", "180° turn, duration")
PREDICTED = (*PREDICTED_WITHIN_5_PERCENT, "power, straight run's mean", "power, straight run's peak",
             "power turning, peak", "turn footprint x, along the start heading (prism)",
             "turn footprint y, across it (prism)", "first turning cycle the smallest",
             "expansion turns more than contraction")


@pytest.fixture(scope="module")
def figures() -> dict[str, dict[str, Any]]:
    return {r["figure"]: r for r in paper_figures()}


def test_every_figure_is_labelled_fitted_or_predicted(figures: dict[str, dict[str, Any]]) -> None:
    assert set(figures) == set(FITTED) | set(PREDICTED)
    for name in FITTED:
        assert figures[name]["kind"] == "fitted" and figures[name]["basis"], figures[name]
    for name in PREDICTED:
        assert figures[name]["kind"] == "predicted" and figures[name]["basis"], figures[name]
    # the printed table says which is which
    table = markdown(list(figures.values()), [])
    for name in (*FITTED, *PREDICTED):
        line = next(ln for ln in table.splitlines() if ln.startswith(f"| {name} |"))
        assert f"| {figures[name]['kind']} |" in line, line


# the slide's speed was set for "about 70 s per cycle", a loose fit: the actuators' moves (their speed
# assumed) add to the slide's strokes, and the cycle comes out about 6 % long
LOOSE_FIT = {"time per straight cycle": 0.10}


@pytest.mark.parametrize("name", FITTED + PREDICTED_WITHIN_5_PERCENT)
def test_paper_figure_within_5_percent(figures: dict[str, dict[str, Any]], name: str) -> None:
    r = figures[name]
    assert abs(r["deviation"]) <= LOOSE_FIT.get(name, 0.05), r


def test_both_power_readings_and_the_peak_are_shown(figures: dict[str, dict[str, Any]]) -> None:
    pulling = figures["power, straight weeding (contraction strokes)"]
    mean = figures["power, straight run's mean"]
    peak = figures["power, straight run's peak"]
    assert mean["paper"] == pulling["paper"] == 75.0 and peak["paper"] is None and peak["deviation"] is None
    assert mean["simulated"] < pulling["simulated"] < peak["simulated"]
    # the run's mean is a prediction the model misses (about -24 %): reported with its deviation
    assert mean["deviation"] == pytest.approx((mean["simulated"] - 75.0) / 75.0, abs=1e-3)
    assert mean["deviation"] < -0.05


def test_footprint_axis_by_axis_in_the_start_frame(figures: dict[str, dict[str, Any]]) -> None:
    x = figures["turn footprint x, along the start heading (prism)"]
    y = figures["turn footprint y, across it (prism)"]
    fx, fy = run("paper-turn")["footprint_m"]  # the defaults: loam, seed 1
    assert (x["simulated"], y["simulated"]) == (pytest.approx(fx, abs=1e-3), pytest.approx(fy, abs=1e-3))
    assert (x["paper"], y["paper"]) == (1.2, 1.9)
    # not sorted into agreement: the simulated turn is longer along the start heading than across it, the
    # paper's the other way round; both deviations are printed, outside 5 %
    assert fx > fy
    assert x["deviation"] > 0.05 and y["deviation"] < -0.05
    # the start frame: the same turn started facing another way has the same extents
    turned = simulate(load_config(None, {"sim.seed": 1, "sim.start_heading_deg": 90.0}), mission("paper-turn"))
    assert turned["footprint_m"] == [pytest.approx(fx, abs=0.02), pytest.approx(fy, abs=0.02)]


def test_straight_five_cycles() -> None:
    r = run("paper-straight")
    assert r["final_state"] == "IDLE" and r["faults"] == []
    assert r["cycles"] == 5
    assert r["distance_m"] == pytest.approx(4.98, rel=0.05)
    assert abs(r["heading_change_deg"]) < 2.0
    assert r["duration_s"] / r["cycles"] == pytest.approx(70.0, rel=0.15)
    # over the whole run (spikes and tool moving, the slide returning) less than the 75 W while pulling
    assert 45.0 <= r["mean_power_w"] <= 70.0


def test_turn_left_180_in_three_cycles() -> None:
    r = run("paper-turn")
    assert r["cycles"] == 3
    assert r["heading_change_deg"] == pytest.approx(180.0, rel=0.10)
    assert r["duration_s"] == pytest.approx(220.0, rel=0.15)
    assert r["peak_power_w"] <= 100.0
    x, y = r["footprint_m"]  # the start frame (x along the start heading); the paper's 1.2 x 1.9: see above
    assert 0.5 < y < x < 3.0


def test_turn_strokes_first_cycle_least_and_expansion_more() -> None:
    strokes = run("paper-turn")["steps"][0]["strokes"]
    assert [s["kind"] for s in strokes] == ["contraction", "expansion"] * 3
    per_cycle = [strokes[i]["heading_change_deg"] + strokes[i + 1]["heading_change_deg"] for i in (0, 2, 4)]
    assert per_cycle[0] < min(per_cycle[1:])
    for c, e in zip(strokes[::2], strokes[1::2], strict=True):
        assert e["heading_change_deg"] > c["heading_change_deg"] > 0


def test_turn_right_is_the_mirror() -> None:
    m = Mission(name="r", steps=[TurnStep(maneuver="turn", direction="right", cycles=3)])
    r = run_mission(m)
    assert r["heading_change_deg"] == pytest.approx(-180.0, rel=0.10)
    assert all(s["heading_change_deg"] < 0 for s in r["steps"][0]["strokes"])


def test_right_turn_to_heading_90() -> None:
    m = parse_mission({"steps": [{"maneuver": "turn", "direction": "right", "heading_deg": 90}]}, 1.12)
    r = run_mission(m)
    assert r["final_state"] == "IDLE"
    assert r["heading_change_deg"] == pytest.approx(-90.0, abs=3.0)
    # the last stroke was shortened: it turned less than a full expansion of the same cycle would
    strokes = r["steps"][0]["strokes"]
    assert abs(strokes[-1]["heading_change_deg"]) < abs(strokes[1]["heading_change_deg"])


def test_same_seed_identical_json() -> None:
    a = run_mission(mission("paper-straight"), seed=7)
    b = run_mission(mission("paper-straight"), seed=7)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_other_seed_differs_only_within_noise() -> None:
    a, b = run("paper-turn", 1), run("paper-turn", 2)
    assert json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True)
    assert a["heading_change_deg"] == pytest.approx(b["heading_change_deg"], abs=8.0)  # soil patches
    assert a["distance_m"] == pytest.approx(b["distance_m"], abs=0.1)
    assert a["duration_s"] == pytest.approx(b["duration_s"], rel=0.02)
    assert a["energy_wh"] == pytest.approx(b["energy_wh"], rel=0.03)


def test_demo_drives_there_and_back() -> None:
    r = run("demo")
    assert r["final_state"] == "IDLE" and len(r["steps"]) == 3
    out, turn, back = r["steps"]
    assert turn["heading_change_deg"] == pytest.approx(180.0, abs=3.0)
    assert out["distance_m"] == pytest.approx(back["distance_m"], abs=0.25)
    assert r["distance_m"] < 2.0  # back near where it started
