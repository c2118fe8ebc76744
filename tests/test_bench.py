"""``idrive bench --quick --json``: one JSON object on stdout with every quick figure (no timing thresholds)."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

from tests.daemon_helpers import ROOT

QUICK_FIGURES = ["simulation", "cpu_full_rate", "peak_rss", "nmea_gga", "gsof_decode", "vn100_decode",
                 "roboteq_decode", "roboteq_round_trip", "la25_decode", "recorder_throughput"]
QUICK_HEADLINE = ["sim_per_wall", "cpu_s_per_sim_s", "cpu_s_per_sim_s_full_rate", "peak_rss_mb", "nmea_gga_per_s",
                  "gsof_mb_per_s", "vn100_mb_per_s", "vn100_line_rate_multiple", "roboteq_decode_mb_per_s",
                  "roboteq_round_trip_p50_ms", "roboteq_telemetry_round_p99_ms", "la25_frames_per_s",
                  "recorder_msg_per_s", "recorder_vs_bare_writer"]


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
    # progress went to stderr, one line per figure
    assert "simulation (one-cycle" in p.stderr and "peak RSS" in p.stderr
