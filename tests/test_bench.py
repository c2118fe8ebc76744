"""``idrive bench --quick --json``: one JSON object on stdout with every quick figure (no timing thresholds)."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

from tests.daemon_helpers import ROOT

QUICK_FIGURES = ["simulation", "cpu_full_rate", "peak_rss", "nmea_gga", "gsof_decode", "vn100_decode",
                 "roboteq_decode", "roboteq_round_trip", "la25_decode", "recorder_throughput", "simulate_speed"]
QUICK_HEADLINE = ["sim_per_wall", "cpu_s_per_sim_s", "cpu_s_per_sim_s_full_rate", "peak_rss_mb", "nmea_gga_per_s",
                  "gsof_mb_per_s", "vn100_mb_per_s", "vn100_line_rate_multiple", "roboteq_decode_mb_per_s",
                  "roboteq_round_trip_p50_ms", "roboteq_telemetry_round_p99_ms", "la25_frames_per_s",
                  "recorder_msg_per_s", "recorder_vs_bare_writer",
                  "simulate_x_paper_straight", "simulate_x_paper_straight_log", "simulate_x_field",
                  "simulate_x_field_log", "simulate_cpu_ms_per_sim_s_field_log"]


def test_bench_quick_json_has_every_figure() -> None:
    p = subprocess.run([sys.executable, "-m", "idrive.cli", "bench", "--quick", "--json"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    figures: dict[str, Any] = json.loads(p.stdout)  # stdout is the JSON object and nothing else
    assert figures["quick"] is True
    m = figures["machine"]
    assert m["nproc"] >= 1 and m["cpu"] and m["python"].startswith("3.")
    for name in QUICK_FIGURES:
        assert name in figures, name
        assert "error" not in figures[name], (name, figures[name])
    head = figures["headline"]
    for key in QUICK_HEADLINE:
        assert isinstance(head[key], float) and head[key] > 0, (key, head.get(key))
    sim, full = figures["simulation"], figures["cpu_full_rate"]
    assert sim["final_state"] == full["final_state"] == "IDLE"
    assert full["rates_hz"] == {"imu": 400.0, "prism": 20.0}
    assert full["ratio_to_default_rates"] > 0 and full["baseline_cpu_s_per_sim_s"] == sim["cpu_s_per_sim_s"]
    gga = figures["nmea_gga"]
    for lib in ("pynmea2", "pynmeagps"):  # optional baselines: measured, or said to be missing
        assert (isinstance(gga[lib], float) and gga[lib] > 0) or gga[lib].startswith("not installed"), gga
    if isinstance(gga["pynmea2"], float):
        assert gga["ratio"] > 0  # ours / the best measured baseline
    speed = figures["simulate_speed"]  # four runs, each beside its goal
    assert set(speed["runs"]) == {"paper-straight", "paper-straight --log", "field", "field --log"}
    for key, run in speed["runs"].items():
        assert run["goal_x"] == (1000.0 if run["log"] else 2000.0), key
        assert run["simulated_s"] > 30.0 and run["cpu_ms_per_sim_s"] > 0, run
        assert run["goal_met"] == (run["x_real_time"] >= run["goal_x"]), run
        assert ("mcap_mb" in run) == run["log"] and run["first_minutes"] == 1.0, run
    assert "paper-straight --log" in p.stderr and "goal >= 1000x" in p.stderr
    # progress went to stderr, one line per figure
    assert "simulation (one-cycle" in p.stderr and "peak RSS" in p.stderr


def test_bench_nav_table_summary_and_cli(monkeypatch: Any, capsys: Any) -> None:
    """``idrive bench nav``: its table and worst-case summary from the runs' figures, and the CLI
    routing (the runs themselves are minutes: the bench's, not a test's; ``tests/test_pose_sim.py``
    runs one short row through ``nav_run``)."""
    import pytest

    from idrive.bench import nav
    from idrive.cli import main

    assert nav.chi2_quantile(0.025, 30) == pytest.approx(16.791, rel=0.005)  # scipy.stats.chi2.ppf
    assert nav.chi2_quantile(0.975, 30) == pytest.approx(46.979, rel=0.005)
    assert nav.chi2_quantile(0.975, 300) == pytest.approx(349.87, rel=0.002)
    row = {"row": 0, "length_m": 100.0, "truth_rms_m": 0.006, "truth_max_m": 0.031, "end_error_m": -0.004,
           "end_heading_error_deg": 0.1, "max_heading_error_deg": 0.4, "daemon_rms_m": 0.0062, "daemon_max_m": 0.033}
    run = {"seed": 1, "heading_deg": 37.0, "length_m": 100.0, "rows": [row], "final_state": "IDLE",
           "faults": ["stale_prism", "stale_prism"], "gated": 404, "dropped": 3250, "final_heading_error_deg": 0.1,
           "nees": {"mean": 2.9, "in_band": 0.97}}
    lines = nav.table_lines([run])
    assert lines[0].startswith("| run | seed | heading |") and "|   0.60 |   3.10 |  -0.40 |" in lines[2]
    assert "404 | 3250" in lines[2] and "2.90 (97 %)" in lines[2] and "stale_prism ×2" in lines[3]
    s = nav.summarise([run])
    assert s["truth_max_m_max"] == 0.031 and s["end_error_m_max"] == 0.004
    assert s["daemon_vs_truth_m_max"] == pytest.approx(0.002) and s["all_idle"]
    seen: dict[str, Any] = {}

    def fake(**kw: Any) -> dict[str, Any]:
        seen.update(kw)
        return {"runs": [run], "wall_s": 1.0, "jobs": kw["jobs"], "summary": s}

    monkeypatch.setattr(nav, "bench_nav", fake)
    assert main(["bench", "nav", "--quick", "--jobs", "1", "--seeds", "2"]) == 0
    assert seen["seeds"] == 2 and seen["jobs"] == 1 and seen["length_m"] == nav.QUICK["length_m"]
    assert "worst of 1 rows against the truth" in capsys.readouterr().out
