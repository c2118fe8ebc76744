"""The summary's heading is the robot's: the pose estimate's, not the gyro's own integral.

With 0.01 °/s of gyro bias, the IMU's yaw drifts 36° an hour: the summary once integrated it and
reported 67–100° of turn for a straight 80 m row, and 512.6° for a 4-row field that truly turned
180.2°. The pose estimator holds the heading to the grid through the prism track; the summary now
takes its heading from there (``heading_change_deg``), keeps the gyro's under its own name
(``gyro_heading_change_deg``) and, in a simulation, sets the truth's beside them
(``truth_heading_change_deg``, fed by the bench: the daemon never reads the truth). The rows also
give the tool point's cross-track (``tool_cross_track_*``) beside the reference point's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from idrive.bench.nav import TruthLog, config_for
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.cli import main
from idrive.control.mission import parse_mission
from idrive.control.records import EstimateRecord, LegRecord, PoseRecord
from idrive.control.sequence import Transition
from idrive.control.summary import Summary
from idrive.control.supervisor import Supervisor

ROWS, ROW_M, FIELD_HEADING = 4, 4.0, 205.0


@pytest.fixture(scope="module")
def biased_field() -> tuple[dict[str, Any], TruthLog]:
    """A 4-row field at 205° on the bench's hard sensors (0.01 °/s of gyro bias with a walk, 5 s prism
    dropouts every minute, outliers, latency), with the truth's own figures beside it."""
    cfg = config_for(1, True, field=True)
    assert cfg.sim.imu_gyro_bias_fixed_dps == 0.01 and cfg.sim.prism_dropout_s > 0
    mission = parse_mission({"name": "biased", "field": {"origin": [0.0, 0.0], "heading_deg": FIELD_HEADING},
                             "steps": [{"maneuver": "field", "rows": ROWS, "length_m": ROW_M, "first_turn": "left"}]},
                            cfg.robot.stroke_m)
    log = TruthLog(cfg.robot.tool_x_m)

    def setup(sup: Supervisor, bus: Bus) -> None:
        log.attach(bus)

    return simulate(cfg, mission, setup=setup, truth=True), log


def test_the_fields_heading_change_is_the_robots(biased_field: tuple[dict[str, Any], TruthLog]) -> None:
    r, _ = biased_field
    assert r["final_state"] == "IDLE"
    truth = r["truth_heading_change_deg"]
    assert truth == pytest.approx(180.0, abs=5.0)  # three headlands, left, right, left
    assert abs(r["heading_change_deg"] - truth) <= 1.0
    # the gyro's own integral is off by its bias times the run's length (about an hour): named as such
    assert abs(r["gyro_heading_change_deg"] - truth) > 0.5 * 0.01 * r["duration_s"] > 5.0
    (step,) = r["steps"]
    assert abs(step["heading_change_deg"] - step["truth_heading_change_deg"]) <= 1.0


def test_each_rows_heading_is_the_robots(biased_field: tuple[dict[str, Any], TruthLog]) -> None:
    r, _ = biased_field
    rows = r["steps"][0]["rows"]
    assert [row["row"] for row in rows] == [0, 1, 2, 3]
    for row in rows:
        assert abs(row["heading_change_deg"] - row["truth_heading_change_deg"]) <= 1.0, row
        assert abs(row["truth_heading_change_deg"]) < 3.0  # straight rows
    # the gyro's figure drifts by the bias over each row's minutes
    assert max(abs(row["gyro_heading_change_deg"] - row["truth_heading_change_deg"]) for row in rows) > 1.0


def test_the_tool_points_cross_track_is_the_truths(biased_field: tuple[dict[str, Any], TruthLog]) -> None:
    """The tool point, 0.95 m behind the reference point, against the truth's tool point: within 1 cm, as
    the reference point's figures are (the first strokes, which learn the heading, are left out of it)."""
    r, log = biased_field
    own, truth = r["steps"][0]["rows"], log.rows()
    assert len(own) == len(truth) == ROWS
    for mine, true in zip(own, truth, strict=True):
        assert abs(mine["cross_track_max_m"] - true["truth_max_m"]) < 0.01, (mine, true)
        assert abs(mine["tool_cross_track_max_m"] - true["tool_truth_max_m"]) < 0.01, (mine, true)
        assert abs(mine["tool_cross_track_rms_m"] - true["tool_truth_rms_m"]) < 0.01, (mine, true)
    assert any(m["tool_cross_track_max_m"] != m["cross_track_max_m"] for m in own)
    step = r["steps"][0]  # the field step's own figures are its rows'
    assert step["tool_cross_track_max_m"] == max(m["tool_cross_track_max_m"] for m in own)
    assert min(m["tool_cross_track_rms_m"] for m in own) <= step["tool_cross_track_rms_m"] \
        <= max(m["tool_cross_track_rms_m"] for m in own)


ROW_MISSION = """name = "one-row"
[field]
origin = [0.0, 0.0]
heading_deg = 30.0
[[steps]]
maneuver = "row"
length_m = 2.0
"""


def test_log_info_gives_simulates_heading_truth_and_tool_figures(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """The recording side computes them from the file: the tool's place from the attached config, the
    truth's heading from ``/sim/truth``; ``simulate --json --log`` prints the figures of its recording."""
    mission, log = tmp_path / "row.toml", tmp_path / "row.mcap"
    mission.write_text(ROW_MISSION)
    assert main(["simulate", str(mission), "--json", "--log", str(log)]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert main(["log", "info", str(log), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    (row,) = s["steps"][0]["rows"]
    for key in ("heading_change_deg", "gyro_heading_change_deg", "truth_heading_change_deg",
                "tool_cross_track_rms_m", "tool_cross_track_max_m", "cross_track_max_m"):
        assert key in row and row[key] == sim["steps"][0]["rows"][0][key], key
    assert abs(row["heading_change_deg"] - row["truth_heading_change_deg"]) < 1.0
    assert s["truth_heading_change_deg"] == sim["truth_heading_change_deg"]


def _tr(t: float, frm: str, to: str, event: str, table: str = "supervisor") -> Transition:
    return Transition(t, table, frm, to, event, step=0)


def _estimate(t: float, heading_sigma_deg: float) -> EstimateRecord:
    nan = math.nan
    return EstimateRecord(t, t, "used", 0.0, 0.0, 0.0, 0.0, 1.0, nan, nan, nan, nan, nan, nan, 0.004, 0.004,
                          heading_sigma_deg, 0.001, nan, 0.0, 1, 0, 0, 0)


def test_the_summary_reads_the_heading_from_the_pose_and_unwraps_a_recorded_one() -> None:
    """A recorded /pose has its heading wrapped to ±180° (a quaternion): turning left through 180°
    reads 170°, -170°, ... and must still add up; a reference source is tracked over the same spans;
    the tool point, 1 m behind the reference point, swings off the line with the heading."""
    s = Summary(tool_x_m=-1.0)
    s.feed("/nav/estimate", _estimate(0.0, 0.1))  # the heading known to 0.1°
    s.feed("/fsm/transition", _tr(0.0, "IDLE", "RUNNING", "start"))
    s.feed("/fsm/transition", _tr(0.0, "none", "prepare", "begin_step", "sequence"))
    s.feed("/nav/leg", LegRecord(0.0, 0, 0, "row", "begin", 0, 0.0, 0.0, 0.0, 10.0))
    for i in range(0, 21):
        h = 150.0 + 3.0 * i  # 150° .. 210°, recorded wrapped
        wrapped = (h + 180.0) % 360.0 - 180.0
        s.feed("/pose", PoseRecord(float(i), 0.1 * i, 0.02, 0.0, wrapped, 0.0, 0.0, True))
        s.reference_heading("truth", h + 0.5)
    s.feed("/nav/leg", LegRecord(20.0, 0, 0, "row", "end", 0, 0.0, 0.0, 0.0, 10.0))
    s.feed("/fsm/transition", _tr(20.0, "RUNNING", "IDLE", "mission_done"))
    out = s.result()
    assert out["heading_change_deg"] == pytest.approx(60.0)
    assert out["truth_heading_change_deg"] == pytest.approx(60.0)
    assert out["gyro_heading_change_deg"] == 0.0  # no IMU sample fed
    (row,) = out["steps"][0]["rows"]
    assert row["heading_change_deg"] == pytest.approx(60.0) and row["truth_heading_change_deg"] == pytest.approx(60.0)
    assert row["cross_track_max_m"] == pytest.approx(0.02)
    assert row["tool_cross_track_max_m"] == pytest.approx(0.52)  # y = 0.02 - sin(210°)


@pytest.mark.parametrize(("tool_x_m", "heading_sigma_deg", "figures"), [
    (None, 0.1, False),  # the tool's place unknown (a config without it)
    (-0.95, 3.0, False),  # the heading still being learned: 3° would put the tool 5 cm off in the figure
    (-0.95, 0.1, True),
])
def test_tool_figures_need_the_tools_place_and_a_known_heading(tool_x_m: float | None, heading_sigma_deg: float,
                                                               figures: bool) -> None:
    s = Summary()
    s.use_config({"robot": {"tool_x_m": tool_x_m}} if tool_x_m is not None else {"robot": {}})
    assert s.tool_x_m == tool_x_m
    s.feed("/nav/estimate", _estimate(0.0, heading_sigma_deg))
    s.feed("/fsm/transition", _tr(0.0, "IDLE", "RUNNING", "start"))
    s.feed("/fsm/transition", _tr(0.0, "none", "prepare", "begin_step", "sequence"))
    s.feed("/nav/leg", LegRecord(0.0, 0, 0, "row", "begin", 0, 0.0, 0.0, 0.0, 10.0))
    s.feed("/pose", PoseRecord(1.0, 0.1, 0.02, 0.0, 2.0, 0.0, 0.0, True))
    s.feed("/nav/leg", LegRecord(2.0, 0, 0, "row", "end", 0, 0.0, 0.0, 0.0, 10.0))
    s.feed("/fsm/transition", _tr(2.0, "RUNNING", "IDLE", "mission_done"))
    (row,) = s.result()["steps"][0]["rows"]
    assert row["cross_track_max_m"] == pytest.approx(0.02)
    if figures:
        assert row["tool_cross_track_max_m"] == pytest.approx(abs(0.02 - 0.95 * math.sin(math.radians(2.0))), abs=1e-4)
    else:
        assert "tool_cross_track_max_m" not in row
