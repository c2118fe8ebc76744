"""``idrive bench``: the performance figures, printed (never asserted in timed tests).

Each figure is measured against a baseline in the same run where one exists, and printed with
the ratio, so a slow shared machine shows up as a slow baseline too.
"""

from __future__ import annotations

import importlib
import platform
import time
from collections.abc import Callable
from typing import Any

from idrive.config import ROOT, load_config
from idrive.mission import load_mission

# Optional figures from other packages: name -> (module, function, kwargs). Missing ones are skipped.
EXTRA: dict[str, tuple[str, str, dict[str, Any]]] = {
    "roboteq_decode": ("drivers.roboteq.bench", "bench_decode", {"seconds": 0.5}),
    "roboteq_round_trip": ("drivers.roboteq.bench", "bench_round_trip", {}),
    "vn100_decode": ("drivers.vn100.bench", "bench_decode", {"seconds": 0.5}),
    "nmea_gga": ("drivers.trimble.bench", "bench_gga", {"seconds": 0.5}),
    "gsof_decode": ("drivers.trimble.bench", "bench_gsof", {"seconds": 0.5}),
    "la25_decode": ("drivers.la25.bench", "bench_decode", {"seconds": 0.5}),
    "recorder_throughput": ("idrive.bench_recorder", "bench_throughput", {}),
    "recorder_mb_per_field_hour": ("idrive.bench_recorder", "bench_mb_per_hour", {}),
    "rpc_estop_to_wire": ("idrive.daemon_bench", "bench_estop", {"samples": 200, "subscribers": 10}),
}


def bench_simulation(mission: str = "demo") -> dict[str, Any]:
    """Simulated seconds per wall second for a mission, and CPU seconds per simulated second."""
    from idrive.simulate import simulate

    cfg = load_config(None)
    m = load_mission(ROOT / "configs" / "missions" / f"{mission}.toml", cfg.robot.stroke_m)
    w0, c0 = time.perf_counter(), time.process_time()
    result = simulate(cfg, m)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    sim_s = result["duration_s"]
    return {
        "mission": mission,
        "simulated_s": sim_s,
        "wall_s": round(wall, 3),
        "sim_per_wall": round(sim_s / wall, 1),
        "cpu_s_per_sim_s": round(cpu / sim_s, 6),
        "aim_sim_per_wall": 2000,
    }


def run_bench(quick: bool = False, out: Callable[[str], None] = print) -> dict[str, Any]:
    figures: dict[str, Any] = {"machine": {"python": platform.python_version(), "cpu": platform.processor()
                                           or platform.machine(), "system": platform.platform()}}
    sim = figures["simulation_demo"] = bench_simulation("demo")
    out(f"simulation (demo.toml): {sim['sim_per_wall']}x real time "
        f"({sim['simulated_s']:.0f} s simulated in {sim['wall_s']} s wall; aim {sim['aim_sim_per_wall']}x)")
    if quick:
        return figures
    for name, (module, fn, kwargs) in EXTRA.items():
        try:
            f = getattr(importlib.import_module(module), fn)
        except (ImportError, AttributeError):
            continue
        try:
            figures[name] = f(**kwargs)
        except Exception as exc:  # a broken benchmark is reported, not fatal
            figures[name] = {"error": f"{type(exc).__name__}: {exc}"}
        out(f"{name}: {figures[name]}")
    return figures
