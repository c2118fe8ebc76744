"""The simulated robot reproduces the paper's figures (shared/reference/paper-figures.md), from its
force model (docs/model.md), on the paper's conditions: the straight run on the soil bin (loam), the
turn calibrated on concrete and repeated on the soil bin."""

from __future__ import annotations

import functools
import json
from typing import Any

import pytest

from idrive.bench.paper import paper_figures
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


# the paper's figures the model must reproduce, each within 5 % of the paper's (docs/model.md §6 on the 75 W)
WITHIN_5_PERCENT = (
    "advance, 5 straight cycles", "turn per cycle (3 cycles for 180°)", "turn per cycle, soil bin",
    "power, straight weeding (while pulling)", "drive current pulling the implement",
    "drive current, slide back to the front", "drive current turning",
)


@pytest.fixture(scope="module")
def figures() -> dict[str, dict[str, Any]]:
    return {r["figure"]: r for r in paper_figures()}


@pytest.mark.parametrize("name", WITHIN_5_PERCENT)
def test_paper_figure_within_5_percent(figures: dict[str, dict[str, Any]], name: str) -> None:
    r = figures[name]
    assert abs(r["deviation"]) <= 0.05, r


def test_turning_never_above_100_w_and_the_qualitative_figures(figures: dict[str, dict[str, Any]]) -> None:
    assert figures["power turning, peak"]["simulated"] <= 100.0
    assert figures["180° turn, duration"]["deviation"] == pytest.approx(0.0, abs=0.15)
    assert figures["first turning cycle the smallest"]["simulated"] == "yes"
    assert figures["expansion turns more than contraction"]["simulated"] == "yes"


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
    small, large = sorted(r["footprint_m"])
    assert small == pytest.approx(1.2, abs=0.4) and large == pytest.approx(1.9, abs=0.4)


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
