"""Every figure ``idrive log info`` prints agrees with ``idrive simulate --json`` for the same run.

Log info's power block once read 16.61 Wh against its own top line's 18.04 Wh. Two causes,
both fixed in ``idrive.control.summary``: the mission's span went on taking samples after the mission
ended (a recording goes on: a daemon's, or one past a stop), and the power block was a difference of
the first and last 1 Hz statuses of the whole file rather than the mission's. And ``simulate --log``
now gives the figures of its recording, which keeps each quantity at its stated precision, so the two
commands agree to the last digit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from idrive.cli import main
from idrive.control.records import PowerRecord, PowerStatus
from idrive.control.sequence import Transition
from idrive.control.summary import Summary

MISSION = """name = "short"
[[steps]]
maneuver = "straight"
cycles = 1
[[steps]]
maneuver = "turn"
direction = "left"
cycles = 1
"""


def test_simulate_json_and_log_info_agree_on_every_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "short.toml"
    mission.write_text(MISSION)
    log = tmp_path / "run.mcap"
    assert main(["simulate", str(mission), "--json", "--log", str(log)]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert main(["log", "info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)["summary"]
    assert set(sim) - set(info) == {"mission", "seed"}
    assert {k: v for k, v in sim.items() if k in info} == info  # every figure, steps and power block included
    assert sim["power"]["energy_wh"] == pytest.approx(sim["energy_wh"], abs=1e-3)
    assert sum(s["energy_wh"] for s in sim["steps"]) == pytest.approx(sim["energy_wh"], abs=0.05)
    assert sim["cycles"] == 2 and sim["heading_change_deg"] > 10.0


def _status(t: float, energy: float, soc: float) -> PowerStatus:
    return PowerStatus(t, 25.0, 2.0, 50.0, energy, energy / 25.0, soc, False, 0.0, float("nan"), 0.0, 50.0,
                       5.0, 100.0, 0)


def test_what_comes_after_the_mission_is_not_the_missions() -> None:
    s = Summary()
    feed = s.feed
    feed("/power/status", _status(0.0, 0.0, 0.95))  # before the mission: the daemon was up already
    feed("/power", PowerRecord(5.0, 25.0, 2.0, 50.0, 1.0, 0.95))
    feed("/fsm/transition", Transition(10.0, "supervisor", "IDLE", "RUNNING", "start"))
    for t in range(10, 31):
        feed("/power", PowerRecord(float(t), 25.0, 2.0, 50.0, 1.0 + (t - 10) / 10, 0.95))
        if t % 5 == 0:
            feed("/power/status", _status(float(t), 1.0 + (t - 10) / 10, 0.95 - (t - 10) / 1000))
    feed("/fsm/transition", Transition(30.0, "supervisor", "RUNNING", "IDLE", "mission_done"))
    feed("/power/status", _status(30.0, 3.0, 0.93))  # published as the mission ended
    for t in range(31, 100):  # the recording goes on: an idle robot, then a reset
        feed("/power", PowerRecord(float(t), 25.0, 2.0, 50.0, 3.0 + (t - 30) / 10, 0.93))
        feed("/power/status", _status(float(t), 3.0 + (t - 30) / 10, 0.92))
    feed("/fsm/transition", Transition(99.0, "supervisor", "IDLE", "IDLE", "reset"))
    r = s.result()
    assert r["duration_s"] == 20.0 and r["energy_wh"] == 2.0
    p = r["power"]
    assert p["energy_wh"] == 2.0 and p["soc_start"] == 0.95 and p["soc_end"] == 0.93
