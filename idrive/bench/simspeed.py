"""``idrive simulate``'s speed for ``idrive bench``: simulated seconds per wall second, with and without
``--log``, on the paper's straight run and the field mission (printed beside their goals, never asserted).

Every run is at the default config's sensor rates (``configs/sim.toml``: the rates the daemon sees on
the robot), never a coarser mode. The paper-straight run is the whole mission; the field mission runs
for hours of simulated time, so it is measured over its first ``field_minutes`` simulated minutes (the
first row and its headland turn at the default 45), which the printed row says. CPU is the process's
(the recorder's writer thread included), so "ms CPU per simulated s" is also the share of a core the
daemon and the simulated world would take in real time. On a loaded machine the figures are noisy.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from idrive.config import ROOT, load_config
from idrive.control.mission import load_mission
from idrive.control.supervisor import MissionFinished, Supervisor

GOAL_NO_LOG = 2000.0  # simulated s per wall s: a field hour's what-if in under two seconds
GOAL_LOG = 1000.0
FIELD_MINUTES = 45.0


def _stop_after(seconds: float) -> Any:
    async def stop(sup: Supervisor) -> None:
        await sup.clock.sleep_until(seconds)
        raise MissionFinished

    stop.__name__ = "stop_after"
    return stop


def run_one(mission: str, log: bool, minutes: float | None = None, calls: bool = False) -> dict[str, Any]:
    """One timed simulation of ``configs/missions/<mission>.toml`` (its first ``minutes`` if given).

    With ``calls``, a second, untimed run of the same simulation under ``cProfile`` counts the function
    calls (Python and built-in) per simulated second: the count that a speed goal has to fit (2000x
    leaves 0.5 ms of CPU per simulated second for all of them), steadier than a time on a shared machine."""
    from idrive.bench.simulate import simulate

    cfg = load_config(None)
    m = load_mission(ROOT / "configs" / "missions" / f"{mission}.toml", cfg.robot.stroke_m)
    extra = [_stop_after(minutes * 60.0)] if minutes is not None else None
    with tempfile.TemporaryDirectory() as d:
        path = str(Path(d) / "run.mcap") if log else None
        w0, c0 = time.perf_counter(), time.process_time()
        result = simulate(cfg, m, log_path=path, extra_tasks=extra)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        mb = Path(path).stat().st_size / 1e6 if path is not None else None
        n_calls = None
        if calls:
            import cProfile
            import pstats

            prof = cProfile.Profile()
            prof.enable()
            try:
                simulate(cfg, m, log_path=str(Path(d) / "counted.mcap") if log else None, extra_tasks=extra)
            finally:
                prof.disable()
            n_calls = pstats.Stats(prof).total_calls  # type: ignore[attr-defined]
    sim_s = float(result["duration_s"])
    goal = GOAL_LOG if log else GOAL_NO_LOG
    x = sim_s / wall if wall > 0 else float("inf")
    out: dict[str, Any] = {
        "mission": mission, "log": log, "simulated_s": round(sim_s, 1), "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3), "x_real_time": round(x, 1), "cpu_ms_per_sim_s": round(cpu * 1000.0 / sim_s, 3),
        "goal_x": goal, "ratio_to_goal": round(x / goal, 3), "goal_met": x >= goal,
        "final_state": result["final_state"],
    }
    if minutes is not None:
        out["first_minutes"] = minutes
    if mb is not None:
        out["mcap_mb"] = round(mb, 2)
    if n_calls is not None:
        out["calls_per_sim_s"] = round(n_calls / sim_s)
    return out


def bench_simulate_speed(field_minutes: float = FIELD_MINUTES, straight: str = "paper-straight",
                         straight_minutes: float | None = None, turn: bool = False,
                         calls: bool = False) -> dict[str, Any]:
    """The four figures: ``straight`` (whole, or its first ``straight_minutes``: ``--quick``) and the
    field mission, each without and with ``--log``; with ``turn`` also paper-turn's two (the README's
    table has them, with the same goals), with ``calls`` each run's calls per simulated second."""
    runs = {}
    plan = [
        (f"{straight}", straight, False, straight_minutes),
        (f"{straight} --log", straight, True, straight_minutes),
    ]
    if turn:
        plan += [("paper-turn", "paper-turn", False, None), ("paper-turn --log", "paper-turn", True, None)]
    plan += [("field", "field", False, field_minutes), ("field --log", "field", True, field_minutes)]
    for key, mission, log, minutes in plan:
        runs[key] = run_one(mission, log, minutes, calls=calls)
    return {"runs": runs, "goal_no_log_x": GOAL_NO_LOG, "goal_log_x": GOAL_LOG,
            "all_met": all(r["goal_met"] for r in runs.values()),
            "rates": "configs/sim.toml defaults (full sensor rates)"}


def describe(fig: dict[str, Any]) -> str:
    """The figures as ``idrive bench`` prints them: one row per run, beside its goal."""
    rows = ["simulate speed (default rates; CPU includes the recorder's thread):"]
    for key, r in fig.get("runs", {}).items():
        where = f", first {r['first_minutes']:g} simulated min" if "first_minutes" in r else ""
        mark = "ok" if r["goal_met"] else "below goal"
        counted = f", {r['calls_per_sim_s']} calls per simulated s" if "calls_per_sim_s" in r else ""
        rows.append(f"  {key:<24} {r['x_real_time']:>8.1f}x real time (goal >= {r['goal_x']:.0f}x: {mark}), "
                    f"{r['cpu_ms_per_sim_s']:.2f} ms CPU per simulated s{counted} "
                    f"({r['simulated_s']:.0f} s simulated in {r['wall_s']} s{where})")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:  # pragma: no cover - a manual run
    """``python -m idrive.bench.simspeed [--turn] [--calls] [--field-minutes N]``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m idrive.bench.simspeed", description=__doc__.split("\n")[0])
    ap.add_argument("--turn", action="store_true", help="paper-turn's two runs as well")
    ap.add_argument("--calls", action="store_true", help="count calls per simulated second (a second run each)")
    ap.add_argument("--field-minutes", type=float, default=FIELD_MINUTES, help="simulated minutes of the field")
    a = ap.parse_args(argv)
    if not 0.0 < a.field_minutes <= 24 * 60:
        ap.error(f"--field-minutes: {a.field_minutes:g} is not in (0, 1440]")
    print(describe(bench_simulate_speed(a.field_minutes, turn=a.turn, calls=a.calls)))


if __name__ == "__main__":  # pragma: no cover - python -m idrive.bench.simspeed
    main()
