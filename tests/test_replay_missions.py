"""``idrive log replay`` on every mission the project ships, and on a seeded random one: 0 differences.

A replay feeds a fresh machine what the control loop fed the recorded one (``idrive.control.feed``)
and the calls it got (``/fsm/input``). It once missed the estimate's drift since the last fix: at a
row's cycle end the recorded machine went on (``next_cycle``) while the replayed one waited for a
fix that it would never be handed (``wait_fix`` → ``await_fix``), and every navigation recording
differed from there on (12 of 790 decisions for ``row.toml``, 349 of 448 for ``headland.toml``),
while straight and turn recordings, the only ones replayed then, had none.

Each mission is simulated with ``--log`` (``simulate(log_path=...)``), then replayed. A file is
replayed as shipped where that takes a few seconds; the long ones with their rows shortened
(``SHORTENED``: the same steps and field, fewer or shorter rows). Measured, CPU seconds for the
simulation with its recording + the replay: demo 4.9 + 2.6, headland 7.3 + 3.1, paper-straight
2.0 + 0.9, paper-turn 1.0 + 0.5, as shipped. Shortened: row.toml (30 m: 11.9 + 6.6) to 3 m,
1.1 + 0.6; fields/fleet-9 (9 rows of 2.5 m: 28.7 + 13.9) to 2 rows, 4.0 + 2.1; field.toml (6 rows
of 30 m, 5650 decisions: minutes) to 3 rows of 2 m, 8.6 + 3.2 (a headland to each side).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from idrive.bench.simulate import simulate
from idrive.config import ROOT, load_config
from idrive.control._state import Event
from idrive.control.fsm import Machine
from idrive.control.mission import Mission, parse_mission
from idrive.errors import read_toml
from idrive.review.replay import FIELDS, _key, replay_fsm

SHIPPED = sorted([*(ROOT / "configs" / "missions").glob("*.toml"), *(ROOT / "configs" / "fields").glob("*.toml")])
# too long to replay as shipped in a test (measured above): (rows kept, metres a row) for each
SHORTENED: dict[str, tuple[int | None, float | None]] = {"row": (None, 3.0), "field": (3, 2.0), "fleet-9": (2, None)}


def shipped_mission(path: Path, stroke_m: float) -> Mission:
    """The mission of a shipped file: as shipped, or shortened (``SHORTENED``) with the same steps and field.

    A field file (``configs/fields``) is a mission plus a fleet's ``[coordinator]`` table, which
    ``idrive simulate`` refuses; its mission is replayed without it."""
    data = read_toml(path)
    data.pop("coordinator", None)
    rows, length = SHORTENED.get(path.stem, (None, None))
    for step in data["steps"]:
        if length is not None and "length_m" in step:
            step["length_m"] = min(step["length_m"], length)
        if rows is not None and step.get("maneuver") == "field":
            step["rows"] = min(step["rows"], rows)
    return parse_mission(data, stroke_m, str(path))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Callable[[Path], tuple[Path, dict[str, Any]]]:
    """Each shipped mission simulated once with a recording: (the file, simulate's result)."""
    cache: dict[Path, tuple[Path, dict[str, Any]]] = {}
    root = tmp_path_factory.mktemp("replay")

    def get(path: Path) -> tuple[Path, dict[str, Any]]:
        if path not in cache:
            cfg = load_config(None)
            log = root / f"{path.parent.name}-{path.stem}.mcap"
            cache[path] = (log, simulate(cfg, shipped_mission(path, cfg.robot.stroke_m), log_path=str(log)))
        return cache[path]

    return get


def random_mission(seed: int, stroke_m: float) -> Mission:
    """A row, a headland and a field, then straight and turn steps (by cycles and by heading), all short.

    The rows first: a row begins at its start on the field, where the simulation puts the robot, and
    a straight or a turn step before it would leave the robot off the row's line (refused)."""
    rng = random.Random(seed)
    side = rng.choice(["left", "right"])
    other = "right" if side == "left" else "left"
    angle = rng.uniform(20.0, 60.0)
    length = round(rng.uniform(1.0, 1.6), 2)
    steps: list[dict[str, Any]] = [
        {"maneuver": "row", "length_m": length},
        {"maneuver": "headland", "side": side},
        {"maneuver": "field", "rows": 1, "length_m": length},  # back along the next row, to the field's edge
        {"maneuver": "straight", "cycles": 1},
        {"maneuver": "turn", "direction": side, "cycles": 1},
        {"maneuver": "turn", "direction": other, "heading_deg": round(angle, 1)},
    ]
    return parse_mission({"name": f"random-{seed}", "steps": steps,
                          "field": {"origin": [0.0, 0.0], "heading_deg": round(rng.uniform(-180.0, 180.0), 1),
                                    "row_spacing_m": 0.75}}, stroke_m)


def assert_identical(res: dict[str, Any]) -> None:
    assert res["blocks"] == [], res["blocks"][:1]
    assert res["differences"] == 0 and res["replayed_decisions"] == res["recorded_decisions"] > 50
    assert res["partial"] is False


ROW = ROOT / "configs" / "missions" / "row.toml"
ROW_GROUP = pytest.mark.xdist_group("replay-row")  # two tests replay the row's recording: one worker makes it


@pytest.mark.parametrize("path", [pytest.param(p, marks=ROW_GROUP) if p == ROW else p for p in SHIPPED],
                         ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_every_shipped_mission_replays_with_zero_differences(
        path: Path, recorded: Callable[[Path], tuple[Path, dict[str, Any]]]) -> None:
    log, result = recorded(path)
    assert result["final_state"] == "IDLE"
    assert_identical(replay_fsm(log))


def test_the_shortened_missions_keep_their_shape() -> None:
    for path in SHIPPED:
        shipped = Mission.model_validate({k: v for k, v in read_toml(path).items() if k != "coordinator"})
        short = shipped_mission(path, 1.12)
        assert [s.maneuver for s in short.steps] == [s.maneuver for s in shipped.steps] and short.field == shipped.field
        if path.stem not in SHORTENED:
            assert short == shipped, path


class _BlindToDrift(Machine):
    """The replay as it was: never told how much dead reckoning the estimate carries since the last fix."""

    def observe_drift(self, sigma_m: float) -> None:
        pass


@ROW_GROUP
def test_a_replay_that_misses_an_observation_differs_where_the_row_end_waits(
        recorded: Callable[[Path], tuple[Path, dict[str, Any]]]) -> None:
    """The shortened row's recording exercises what the replay once missed: fed without the drift, the
    replayed machine waits for a fix at the row's last cycle end where the recorded one went on."""
    log, _ = recorded(ROW)
    res = replay_fsm(log, machine_factory=_BlindToDrift)
    assert res["differences"] > 0
    first = res["blocks"][0]
    assert first["recorded"][0]["event"] == "next_cycle" and first["replayed"][0]["event"] == "wait_fix"
    assert first["replayed"][1]["to_state"] == "await_fix"


def test_a_seeded_random_mission_replays_with_zero_differences(tmp_path: Path) -> None:
    cfg = load_config(None, {"sim.seed": 11})
    mission = random_mission(11, cfg.robot.stroke_m)
    assert {s.maneuver for s in mission.steps} == {"straight", "turn", "row", "headland", "field"}
    path = tmp_path / "random.mcap"
    assert simulate(cfg, mission, log_path=str(path))["final_state"] == "IDLE"
    res = replay_fsm(path)
    assert_identical(res)
    assert res["recorded_decisions"] > 300


def test_replayed_decisions_hold_names_as_the_record_does() -> None:
    """A decision's states and event are plain strings on the bus and in a replay, as in the record:
    the replay once printed ``<State.RUNNING: 'RUNNING'>`` beside the recorded ``'RUNNING'``."""
    m = Machine(load_config(None).robot)
    m.observe_slide(1.0)
    for side in ("left", "right"):
        m.observe_actuator(side, "retracted")
    m.observe_actuator("tool", "raised")
    m.observe_heading(0.0)
    result = m.handle(Event.START, 1.0, mission=parse_mission({"steps": [{"maneuver": "straight", "cycles": 1}]},
                                                               1.12))
    assert len(result.transitions) >= 5
    for tr in result.transitions:
        for name in ("from_state", "to_state", "event"):
            assert type(getattr(tr, name)) is str, (name, getattr(tr, name))
    first = result.transitions[0]
    recorded = {"t": first.t, **{k: getattr(first, k) for k in FIELDS}}
    assert _key(first) == _key(recorded) and _key(first)[2:5] == ("IDLE", "RUNNING", "start")
