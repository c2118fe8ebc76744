"""``idrive bench [--json] [--quick]``: the performance figures, printed (never asserted in timed tests).

Each figure is measured against a baseline in the same run where one exists, and printed with
the ratio, so a slow shared machine shows up as a slow baseline too. The machine the figures come
from (CPUs, model, Python) is part of the output: a figure without its machine means little.

``--json`` prints one JSON object (progress lines go to stderr); ``headline`` in it holds one
number per figure, the ones the README quotes. ``--quick`` runs a fast subset with small
workloads (for CI and the test): the same keys as far as it goes, the numbers noisier.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import importlib.util
import json
import logging
import os
import platform
import resource
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from idrive.config import ROOT, AppConfig, load_config
from idrive.console.progress import Progress
from idrive.control.mission import Mission, load_mission, parse_mission
from idrive.errors import Exit

# Optional figures from other packages: name -> (module, function, kwargs). Missing ones are skipped.
EXTRA: dict[str, tuple[str, str, dict[str, Any]]] = {
    "roboteq_decode": ("drivers.roboteq.bench", "bench_decode", {"seconds": 0.5}),
    "roboteq_round_trip": ("drivers.roboteq.bench", "bench_round_trip", {}),
    "vn100_decode": ("drivers.vn100.bench", "bench_decode", {"seconds": 0.5}),
    "nmea_gga": ("drivers.trimble.bench", "bench_gga", {"seconds": 0.5}),
    "gsof_decode": ("drivers.trimble.bench", "bench_gsof", {"seconds": 0.5}),
    "la25_decode": ("drivers.la25.bench", "bench_decode", {"seconds": 0.5}),
    "recorder_throughput": ("idrive.bench.recorder", "bench_throughput", {}),
    "recorder_mb_per_field_hour": ("idrive.bench.recorder", "bench_mb_per_hour", {}),
    "rpc_estop_to_wire": ("idrive.bench.daemon", "bench_estop", {"samples": 200, "subscribers": 10}),
    # the tablet's set-up: idrive run on the real drivers, simulators in another process, full rates, recording on
    "daemon_real_drivers": ("idrive.bench.lean", "bench_real_drivers", {}),
    # simulate's speed: paper-straight, paper-turn and the field, each with and without --log
    "simulate_speed": ("idrive.bench.simspeed", "bench_simulate_speed", {"turn": True}),
}

# --quick: which EXTRA entries run, with these kwargs instead (small workloads, same code paths).
QUICK: dict[str, dict[str, Any]] = {
    "roboteq_decode": {"seconds": 0.1},
    "roboteq_round_trip": {"n": 50},
    "vn100_decode": {"seconds": 0.1},
    "nmea_gga": {"seconds": 0.1},
    "gsof_decode": {"seconds": 0.1},
    "la25_decode": {"seconds": 0.1},
    "recorder_throughput": {"n": 10_000},
    "simulate_speed": {"field_minutes": 1.0, "straight_minutes": 1.0},
}

FULL_RATES = {"sim.imu_rate_hz": 400.0, "sim.prism_rate_hz": 20.0}  # the sensors' fastest configured rates
SIM_AIM = 2000  # simulated seconds per wall second: a field hour's what-if in under two seconds
ROBOTEQ_TELEMETRY_PERIOD_MS = 50.0  # 20 Hz: one query round must fit well inside
OPTIONAL_BASELINES = {"pynmea2": "pip install pynmea2", "pynmeagps": "pip install pynmeagps"}


# ---- the machine ---------------------------------------------------------------------------------
def machine() -> dict[str, Any]:
    """Where the figures come from: CPUs usable and their model, memory, Python, load at the start."""
    model = platform.processor() or platform.machine()
    mhz = None
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip().lower() == "model name":
                model = value.strip()
            elif key.strip().lower() == "cpu mhz" and mhz is None:
                mhz = round(float(value))
            if model and mhz is not None and key.strip().lower() == "cpu mhz":
                break
    mem_gb = None
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/meminfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("MemTotal:"):
                mem_gb = round(int(line.split()[1]) / 1024 / 1024, 1)
    try:
        nproc = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        nproc = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"nproc": nproc, "cpu_count": os.cpu_count(), "cpu": model, "cpu_mhz": mhz, "mem_gb": mem_gb,
            "python": platform.python_version(), "implementation": platform.python_implementation(),
            "system": platform.platform(), "loadavg_1m_at_start": load}


# ---- simulation figures --------------------------------------------------------------------------
def _mission(name: str, cfg: AppConfig) -> Mission:
    if name == "one-cycle":  # --quick: one straight cycle (~70 simulated s)
        return parse_mission({"name": name, "steps": [{"maneuver": "straight", "cycles": 1}]}, cfg.robot.stroke_m)
    return load_mission(ROOT / "configs" / "missions" / f"{name}.toml", cfg.robot.stroke_m)


def _timed_simulation(cfg: AppConfig, mission: Mission) -> dict[str, Any]:
    from idrive.bench.simulate import simulate

    w0, c0 = time.perf_counter(), time.process_time()
    result = simulate(cfg, mission)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    sim_s = result["duration_s"]
    return {"mission": mission.name, "simulated_s": sim_s, "wall_s": round(wall, 3),
            "sim_per_wall": round(sim_s / wall, 1), "cpu_s_per_sim_s": round(cpu / sim_s, 6),
            "final_state": result["final_state"], "result": result}


def bench_simulation(mission: str = "demo", config: str | Path | None = None,
                     overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Simulated seconds per wall second for a mission, and CPU seconds per simulated second."""
    cfg = load_config(config, overrides)
    out = _timed_simulation(cfg, _mission(mission, cfg))
    del out["result"]
    shown = Path(config) if config is not None else Path("configs/sim.toml")
    with contextlib.suppress(ValueError):
        shown = shown.relative_to(ROOT)
    out["config"] = str(shown)
    out["aim_sim_per_wall"] = SIM_AIM
    out["ratio_to_aim"] = round(out["sim_per_wall"] / SIM_AIM, 3)
    return out


def bench_full_rate(mission: str = "demo", baseline: dict[str, Any] | None = None) -> dict[str, Any]:
    """CPU seconds per simulated second with the IMU at 400 Hz and the prism at 20 Hz.

    On the tablet the daemon runs in real time, so this is the share of one core it would use at
    those rates (an upper bound: the simulated world's physics is included). The baseline is the
    same mission at the default rates.
    """
    out = bench_simulation(mission, overrides=FULL_RATES)
    out["rates_hz"] = {k.removeprefix("sim.").removesuffix("_rate_hz"): v for k, v in FULL_RATES.items()}
    if baseline is not None and baseline.get("mission") == mission and baseline.get("cpu_s_per_sim_s"):
        out["baseline_cpu_s_per_sim_s"] = baseline["cpu_s_per_sim_s"]
        out["ratio_to_default_rates"] = round(out["cpu_s_per_sim_s"] / baseline["cpu_s_per_sim_s"], 2)
    return out


def bench_field(mission: str = "field") -> dict[str, Any]:
    """Wall time of the 6-row field (configs/missions/field.toml), and what it covered."""
    cfg = load_config(None)
    out = _timed_simulation(cfg, _mission(mission, cfg))
    result = out.pop("result")
    out["simulated_h"] = round(out["simulated_s"] / 3600.0, 2)
    out["path_m"] = result.get("path_m")
    out["energy_wh"] = result.get("energy_wh")
    return out


def _maxrss_mb(who: int = resource.RUSAGE_SELF) -> float:
    return round(resource.getrusage(who).ru_maxrss / 1024, 1)  # ru_maxrss is in kB on Linux


def peak_rss() -> dict[str, Any]:
    """Peak resident set size of this process (everything above ran in it), and of children."""
    return {"mb": _maxrss_mb(), "children_mb": _maxrss_mb(resource.RUSAGE_CHILDREN)}


# ---- driving the figures ---------------------------------------------------------------------------
def _run_extra(name: str, kwargs: dict[str, Any]) -> dict[str, Any] | None:
    module, fn = EXTRA[name][:2]
    try:
        f = getattr(importlib.import_module(module), fn)
    except (ImportError, AttributeError):
        return None
    try:
        result: dict[str, Any] = dict(f(**kwargs))
    except Exception as exc:  # a broken benchmark is reported, not fatal
        return {"error": f"{type(exc).__name__}: {exc}"}
    if name == "nmea_gga":
        for lib, how in OPTIONAL_BASELINES.items():
            if lib not in result and importlib.util.find_spec(lib) is None:
                result[lib] = f"not installed (optional baseline: {how})"
    if name == "roboteq_round_trip" and "round_p99_ms" in result:
        result["telemetry_period_ms"] = ROBOTEQ_TELEMETRY_PERIOD_MS
        result["round_p99_share_of_period"] = round(result["round_p99_ms"] / ROBOTEQ_TELEMETRY_PERIOD_MS, 4)
    return result


def headline(figures: dict[str, Any]) -> dict[str, float]:
    """One number per figure (what the README quotes); absent when its figure is."""
    picks = {
        "sim_per_wall": ("simulation", "sim_per_wall"),
        "cpu_s_per_sim_s": ("simulation", "cpu_s_per_sim_s"),
        "cpu_s_per_sim_s_full_rate": ("cpu_full_rate", "cpu_s_per_sim_s"),
        "field_wall_s": ("field", "wall_s"),
        "sim_per_wall_real_drivers": ("simulation_real_drivers", "sim_per_wall"),
        "peak_rss_mb": ("peak_rss", "mb"),
        "nmea_gga_per_s": ("nmea_gga", "ours"),
        "nmea_gga_vs_pynmea2": ("nmea_gga", "ratio"),
        "gsof_mb_per_s": ("gsof_decode", "mb_per_s"),
        "vn100_mb_per_s": ("vn100_decode", "mb_per_s"),
        "vn100_line_rate_multiple": ("vn100_decode", "line_rate_multiple_921600"),
        "roboteq_decode_mb_per_s": ("roboteq_decode", "mb_per_s"),
        "roboteq_round_trip_p50_ms": ("roboteq_round_trip", "p50_ms"),
        "roboteq_telemetry_round_p99_ms": ("roboteq_round_trip", "round_p99_ms"),
        "la25_frames_per_s": ("la25_decode", "frames_per_s"),
        "recorder_msg_per_s": ("recorder_throughput", "recorder_msg_per_s"),
        "recorder_vs_bare_writer": ("recorder_throughput", "ratio"),
        "recorder_mb_per_field_hour": ("recorder_mb_per_field_hour", "mb_per_field_hour"),
        "estop_to_wire_p50_ms": ("rpc_estop_to_wire", "p50_ms"),
        "estop_to_wire_p99_ms": ("rpc_estop_to_wire", "p99_ms"),
        "daemon_cpu_idle_pct_real_drivers": ("daemon_real_drivers", "idle_pct"),
        "daemon_cpu_mission_pct_real_drivers": ("daemon_real_drivers", "mission_pct"),
        "grid_floor_pct": ("daemon_real_drivers", "grid_floor_pct"),
        "recording_mb_per_field_hour_real_drivers": ("daemon_real_drivers", "mb_per_field_hour"),
        "slim_mb_per_field_hour_real_drivers": ("daemon_real_drivers", "slim_mb_per_field_hour"),
        "slim_mb_per_field_hour_simulated_full_rates": ("recorder_mb_per_field_hour",
                                                        "slim_mb_per_field_hour_full_rates"),
        "recorder_vs_bare_writer_real_mix": ("daemon_real_drivers", "recorder_ratio"),
    }
    out: dict[str, float] = {}
    for key, (fig, field) in picks.items():
        value = figures.get(fig, {}).get(field) if isinstance(figures.get(fig), dict) else None
        if isinstance(value, int | float) and not isinstance(value, bool):
            out[key] = round(float(value), 6)
    for key, run in (figures.get("simulate_speed") or {}).get("runs", {}).items():  # each run's speed and CPU
        slug = key.replace(" --log", "_log").replace("-", "_")
        out[f"simulate_x_{slug}"] = run["x_real_time"]
        out[f"simulate_cpu_ms_per_sim_s_{slug}"] = run["cpu_ms_per_sim_s"]
    return out


def _line(name: str, f: dict[str, Any]) -> str:
    """A human line per figure; anything unknown printed as its dict."""
    if "error" in f:
        return f"{name}: FAILED {f['error']}"
    if name in ("simulation", "simulation_real_drivers"):
        return (f"{name} ({f['mission']}, {f['config']}): {f['sim_per_wall']}x real time "
                f"({f['simulated_s']:.0f} s simulated in {f['wall_s']} s wall; aim {f['aim_sim_per_wall']}x), "
                f"{f['cpu_s_per_sim_s'] * 1000:.2f} ms CPU per simulated s")
    if name == "cpu_full_rate":
        ratio = f" ({f['ratio_to_default_rates']}x the default rates)" if "ratio_to_default_rates" in f else ""
        return (f"{name}: {f['cpu_s_per_sim_s'] * 1000:.2f} ms CPU per simulated s at IMU "
                f"{f['rates_hz']['imu']:.0f} Hz, prism {f['rates_hz']['prism']:.0f} Hz{ratio}")
    if name == "field":
        return (f"field ({f['mission']}.toml): {f['wall_s']} s wall for {f['simulated_h']} simulated h "
                f"({f['sim_per_wall']}x)")
    if name == "simulate_speed":
        from idrive.bench.simspeed import describe

        return describe(f)
    if name == "peak_rss":
        return f"peak RSS: {f['mb']} MB"
    if name == "daemon_real_drivers":
        from idrive.bench.lean import line

        return line(f)
    return f"{name}: {human(f)}"


def human(v: Any) -> str:
    """A figure for people: floats to 4 significant digits, dicts as ``key value`` pairs (``--json`` keeps
    every digit)."""
    if isinstance(v, bool) or v is None:
        return str(v).lower() if isinstance(v, bool) else "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {human(x)}" for k, x in v.items())
    if isinstance(v, list | tuple):
        return "[" + ", ".join(human(x) for x in v) + "]"
    return str(v)


def headline_table(figures: dict[str, Any]) -> str:
    """The headline figures as an aligned, rounded table (what ``idrive bench`` ends with on a terminal)."""
    rows = headline(figures)
    if not rows:
        return ""
    width = max(len(k) for k in rows)
    return "\n".join(["headline:", *(f"  {k:<{width}}  {human(v)}" for k, v in rows.items())])


def run_bench(quick: bool = False, out: Callable[[str], None] = print) -> dict[str, Any]:
    """Every figure, in one run; ``out`` gets one progress line per figure."""
    figures: dict[str, Any] = {"machine": machine(), "quick": quick}
    m = figures["machine"]
    out(f"machine: {m['nproc']} CPUs ({m['cpu']}), Python {m['python']}, load {m['loadavg_1m_at_start']}")

    rss_after: dict[str, float] = {}  # peak RSS after each figure: which one needed the memory
    planned = 2 + (0 if quick else 2) + sum(1 for n in EXTRA if not quick or n in QUICK) + 1
    progress = Progress(planned, "bench")
    done = [0]

    def add(name: str, fn: Callable[[], dict[str, Any] | None]) -> None:
        progress.update(done[0], f"{done[0] + 1}/{planned} {name}")
        try:
            value = fn()
        except Exception as exc:  # a broken benchmark is reported, not fatal
            value = {"error": f"{type(exc).__name__}: {exc}"}
        finally:
            done[0] += 1
            progress.close()  # the result line starts clean
        if value is not None:
            figures[name] = value
            rss_after[name] = _maxrss_mb()
            out(_line(name, value))

    mission = "one-cycle" if quick else "demo"
    add("simulation", lambda: bench_simulation(mission))
    add("cpu_full_rate", lambda: bench_full_rate(mission, figures.get("simulation")))
    if not quick:
        add("field", bench_field)
        drivers_cfg = ROOT / "configs" / "sim-drivers.toml"
        add("simulation_real_drivers", lambda: bench_simulation("paper-straight", drivers_cfg))
    for name, (_module, _fn, kwargs) in EXTRA.items():
        if quick and name not in QUICK:
            continue
        add(name, functools.partial(_run_extra, name, QUICK[name] if quick else kwargs))
    add("peak_rss", lambda: {**peak_rss(), "after": dict(rss_after)})
    figures["headline"] = headline(figures)
    return figures


def _quiet_logging() -> None:
    """The daemon benchmark logs every client; keep warnings only, on stderr."""
    import structlog

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING),
                        logger_factory=structlog.PrintLoggerFactory(sys.stderr))


def main(args: argparse.Namespace) -> int:
    """``idrive bench``: text lines, or (``--json``) progress on stderr and one JSON object on stdout."""
    _quiet_logging()
    if getattr(args, "what", "all") == "abuse":
        from idrive.bench.abuse import run_abuse

        seconds = args.seconds if args.seconds is not None else (3.0 if args.quick else 10.0)
        result = run_abuse(seconds, out=lambda s: print(s, file=sys.stderr if args.json else sys.stdout))
        if args.json:
            print(json.dumps(result, sort_keys=True, default=str))
        return Exit.OK if result["all_ok"] else Exit.CHECK
    if args.json:
        with contextlib.redirect_stdout(sys.stderr):
            figures = run_bench(quick=args.quick, out=lambda s: print(s, file=sys.stderr))
        print(json.dumps(figures, sort_keys=True, default=str))
    else:
        figures = run_bench(quick=args.quick)
        print(headline_table(figures))
    return 0
