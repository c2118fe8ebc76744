"""idrive log: info, check, recover, export, replay, plot, on a recorded simulated run."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import pytest

from idrive.bench.simulate import simulate
from idrive.cli import main
from idrive.config import ROOT, load_config
from idrive.control import _state
from idrive.control._state import Event, Go, Phase
from idrive.control.mission import load_mission
from idrive.errors import Exit
from idrive.review.logs import check, export_csv, export_jsonl, info, recover

# its module fixtures are costly: under xdist every test of the file runs on one worker
pytestmark = pytest.mark.xdist_group("test_logreview")


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("review") / "demo.mcap"
    cfg = load_config(None)
    mission = load_mission(ROOT / "configs" / "missions" / "demo.toml", cfg.robot.stroke_m)
    return path, simulate(cfg, mission, log_path=str(path))


def replay_cli(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any]]:
    """``idrive log replay --json``: its exit code and its report (one replay, the costly part)."""
    capsys.readouterr()
    code = main(["log", "replay", "--json", str(path)])
    return code, json.loads(capsys.readouterr().out)


def test_replay_of_a_simulated_run_has_zero_differences(demo_log: tuple[Path, dict[str, Any]],
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    code, out = replay_cli(demo_log[0], capsys)
    res = out["fsm"]
    assert res["recorded_decisions"] > 300 and res["inputs"] > 50
    assert res["differences"] == 0 and res["replayed_decisions"] == res["recorded_decisions"]
    assert code == 0


def test_a_changed_fsm_is_reported(demo_log: tuple[Path, dict[str, Any]], monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    # the changed code: a cycle's end finishes the step instead of starting the next cycle
    monkeypatch.setitem(_state.SEQUENCE, (Phase.CYCLE_END, Event.NEXT_CYCLE), Go(Phase.STEP_END, "end_step"))
    code, out = replay_cli(demo_log[0], capsys)
    res = out["fsm"]
    assert res["differences"] > 0
    first = res["blocks"][0]
    assert first["recorded"][0]["to_state"] == "set_contract" and first["replayed"][0]["to_state"] == "step_end"
    assert code == Exit.CHECK


def test_info_gives_simulates_figures(demo_log: tuple[Path, dict[str, Any]]) -> None:
    path, result = demo_log
    i = info(path)
    assert i["complete"] and i["dropped"] == 0 and i["faults"] == []
    s = i["summary"]
    for key in ("cycles", "final_state", "duration_s"):
        assert s[key] == result[key]
    for key in ("distance_m", "heading_change_deg", "energy_wh", "path_m"):
        assert s[key] == pytest.approx(result[key], abs=2e-3), key
    assert [st["maneuver"] for st in s["steps"]] == ["straight", "turn", "straight"]
    assert i["topics"]["/imu/imu"]["rate_hz"] == pytest.approx(50.0, rel=0.01)


def test_check_and_recover_a_truncated_copy(demo_log: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    path = demo_log[0]
    assert check(path)["ok"]
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    c = check(cut)
    assert c["truncated"] and not c["indexed"] and not c["ok"] and c["partial"]
    assert main(["log", "check", str(cut)]) == Exit.PARTIAL
    res = recover(cut, tmp_path / "ok.mcap")
    assert res["lossy"] and 0 < res["messages"] < info(path)["messages"]
    fixed = check(tmp_path / "ok.mcap")
    assert fixed["ok"] and not fixed["partial"]  # whole: its recovery is shown, not counted as damage
    assert fixed["recovered_from"]["source"] == str(cut) and fixed["recovered_from"]["damaged_spans"] == 1
    assert main(["log", "check", str(tmp_path / "ok.mcap")]) == Exit.OK


def test_export_csv(demo_log: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    buf = io.StringIO()
    n = export_csv(demo_log[0], "/pose", buf)
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert n == len(rows) > 1000
    assert {"log_time_s", "pose.position.x", "pose.orientation.w"} <= set(rows[0])
    out = tmp_path / "p.csv"
    assert main(["log", "export", str(demo_log[0]), "--topic", "/power", "--csv", "--out", str(out)]) == 0
    assert out.read_text().splitlines()[0].startswith("log_time_s,t,volts")
    assert main(["log", "export", str(demo_log[0]), "--topic", "/nope", "--csv"]) == 0  # no messages: a note


def test_export_json_lines_are_the_csv_rows_unflattened(demo_log: tuple[Path, dict[str, Any]], tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    buf = io.StringIO()
    n = export_jsonl(demo_log[0], "/power", buf)
    objs = [json.loads(line) for line in buf.getvalue().splitlines()]
    assert n == len(objs) > 100
    assert all(set(o) == {"topic", "log_time_ns", "log_time_s", "message"} and o["topic"] == "/power" for o in objs)
    ns = [o["log_time_ns"] for o in objs]
    assert ns == sorted(ns) and ns[0] > 1_000_000_000 * 10**9  # Unix nanoseconds, in order
    rows = list(csv.DictReader(io.StringIO(export_csv_text(demo_log[0], "/power"))))
    assert len(rows) == n  # the same messages as the CSV, the same times, the same values
    for o, r in zip(objs, rows, strict=True):
        assert o["log_time_s"] == float(r["log_time_s"])
        assert o["message"]["volts"] == float(r["volts"]) and o["message"]["t"] == float(r["t"])
    # a nested message stays nested (the CSV dots it): /pose is a foxglove.PoseInFrame
    pose = io.StringIO()
    export_jsonl(demo_log[0], "/pose", pose)
    first = json.loads(pose.getvalue().splitlines()[0])["message"]
    assert set(first["pose"]["orientation"]) == {"x", "y", "z", "w"}

    out = tmp_path / "power.jsonl"
    capsys.readouterr()
    assert main(["log", "export", str(demo_log[0]), "--topic", "/power", "--json", "--out", str(out)]) == 0
    assert out.read_text() == buf.getvalue()
    assert f"{n} messages (JSON lines) to {out}" in capsys.readouterr().err
    assert main(["log", "export", str(demo_log[0]), "--topic", "/power", "--json"]) == 0
    assert capsys.readouterr().out == buf.getvalue()
    assert main(["log", "export", str(demo_log[0]), "--topic", "/nope", "--json"]) == 0
    printed = capsys.readouterr()
    assert printed.out == "" and "note: no messages on /nope" in printed.err
    # one format or the other: a usage error naming both
    assert main(["log", "export", str(demo_log[0]), "--topic", "/power", "--csv", "--json"]) == 2
    assert "--json: not allowed with argument --csv" in capsys.readouterr().err


def export_csv_text(path: Path, topic: str) -> str:
    buf = io.StringIO()
    export_csv(path, topic, buf)
    return buf.getvalue()


def test_plot_writes_the_four_figures_and_the_estimates_error(demo_log: tuple[Path, dict[str, Any]],
                                                               tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from idrive.review.plot import plot

    files = plot(demo_log[0], tmp_path / "figs")
    assert [f.name for f in files] == ["fig6_track.png", "fig7_yaw.png", "fig8_actuators.png", "fig9_power.png",
                                       "estimate_error.png"]
    assert all(f.read_bytes()[:4] == b"\x89PNG" and f.stat().st_size > 10_000 for f in files)


def test_the_recording_holds_the_truth_beside_the_estimate(demo_log: tuple[Path, dict[str, Any]]) -> None:
    """simulate --log records /sim/truth; the estimate's error against it is inside its own 2 sigma
    almost always (across the frame's axis: what weeding needs)."""
    from hal.messages import SimTruth
    from idrive.control.records import EstimateRecord
    from idrive.review.logs import iter_messages
    from idrive.review.plot import estimate_errors

    truth, estimates = [], []
    for _topic, _t, m in iter_messages(demo_log[0], {"/sim/truth", "/nav/estimate"}):
        (truth if isinstance(m, SimTruth) else estimates).append(m)
    assert all(isinstance(e, EstimateRecord) for e in estimates) and len(truth) > 9000  # 10 Hz, 1000 s
    errors = estimate_errors(truth, estimates)
    assert len(errors) > 4000
    inside = [abs(e["across"]) <= 2 * e["s_across"] for e in errors]
    assert sum(inside) / len(inside) > 0.9
    assert max(abs(e["across"]) for e in errors[100:]) < 0.01


def test_plot_without_matplotlib_says_how_to_install(demo_log: tuple[Path, dict[str, Any]], tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert main(["log", "plot", str(demo_log[0]), "--out", str(tmp_path)]) == 2
    assert "pip install" in capsys.readouterr().err


def test_bad_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "info", str(tmp_path / "missing.mcap")]) == 2
    assert "cannot read" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["log", "check", str(junk), "--json"]) == Exit.USAGE
    assert "not an MCAP recording" in capsys.readouterr().err


def test_replay_reads_recorded_can_frames_one_by_one_and_rejects_foreign_ones() -> None:
    """CAN raw frames are frames, not a byte stream: each goes through the LA25 codec, attributed as the
    recorded config's actuators were; a frame from another source or a short one is rejected."""
    from collections import Counter

    from drivers.la25.feedback import encode_feedback
    from drivers.la25.j1939 import proprietary_b_id
    from drivers.la25.layout import FeedbackLayout
    from idrive.review.replay import _replay_can

    cfg = load_config(ROOT / "configs" / "sim-drivers.toml")
    good = encode_feedback(FeedbackLayout(), position_mm=12.5)
    frames = [(0.05 * i, proprietary_b_id(0x20, 0xFF00), good) for i in range(7)]
    frames.append((0.4, proprietary_b_id(0x30, 0xFF00), good))  # someone else's feedback
    frames.append((0.45, proprietary_b_id(0x20, 0xFF00), b"\x01"))  # cut short
    out = _replay_can(cfg, {"spike_left": frames}, Counter({"spike_left": 7}))
    assert out["spike_left"] == {"decoder": "la25", "frames": 9, "bytes": 7 * len(good) + len(good) + 1,
                                 "decoded": 7, "rejected": 2, "recorded_messages": 7}
