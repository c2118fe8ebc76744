"""What a person watching sees: a live one-line status and the run's summary."""

from __future__ import annotations

import asyncio
import math
import sys
from typing import Any

from idrive.config import AppConfig
from idrive.control.mission import Mission
from idrive.control.supervisor import Supervisor
from idrive.errors import Exit


def status_line(sup: Supervisor) -> str:
    st = sup.status_record()
    x = "   -  " if math.isnan(st.x_m) else f"{st.x_m:6.2f}"
    y = "   -  " if math.isnan(st.y_m) else f"{st.y_m:6.2f}"
    step = f"{st.step + 1}" if st.step >= 0 else "-"
    return (
        f"t={st.t:7.1f}s  {st.state:<7} {st.phase:<12} step {step:>2} cycle {st.cycle:>2}  "
        f"slide {st.slide_m:4.2f} m  pose x {x} y {y} hdg {st.heading_deg:7.1f}°  "
        f"power {st.power_w:5.1f} W  {st.energy_wh:6.2f} Wh"
    )


def print_summary(result: dict[str, Any], out: Any = None) -> None:
    out = out or sys.stdout
    w = out.write
    w(f"mission {result.get('mission', '')}: {result['final_state']}"
      f"{'  faults: ' + '; '.join(f['reason'] for f in result['faults']) if result['faults'] else ''}\n")
    w(f"  distance {result['distance_m']:.2f} m (path {result['path_m']:.2f} m), heading "
      f"{result['heading_change_deg']:+.1f}°, {result['cycles']} cycles in {result['duration_s']:.0f} s\n")
    w(f"  energy {result['energy_wh']:.2f} Wh, mean {result['mean_power_w']:.1f} W, peak "
      f"{result['peak_power_w']:.1f} W, footprint {result['footprint_m'][0]:.2f} x {result['footprint_m'][1]:.2f} m\n")
    for i, s in enumerate(result["steps"]):
        label = s.get("maneuver", "?") + (f" {s['direction']}" if "direction" in s else "")
        w(f"  step {i + 1} {label:<11} {s['cycles']} cycles {s['duration_s']:6.0f} s  dist {s['distance_m']:5.2f} m"
          f"  hdg {s['heading_change_deg']:+7.1f}°  {s['mean_power_w']:5.1f} W mean, {s['peak_power_w']:5.1f} W peak\n")
        for r in s.get("rows", []):
            per_cycle = r["distance_m"] / r["cycles"] if r["cycles"] else 0.0
            w(f"      row {r['row']:>2}: {r['duration_s']:6.0f} s  {r['energy_wh']:6.2f} Wh  {r['cycles']:>3} cycles "
              f"({per_cycle:.2f} m/cycle)  cross-track rms {100 * r['cross_track_rms_m']:.1f} cm, "
              f"max {100 * r['cross_track_max_m']:.1f} cm\n")
        if "rows_completed" in s:
            w(f"      {s['rows_completed']} rows, {s['area_m2']:.1f} m² worked\n")


def run_demo(cfg: AppConfig, mission: Mission, speed: float) -> int:
    from idrive.bench.simulate import simulate

    tty = sys.stdout.isatty()

    async def show(sup: Supervisor) -> None:
        while True:
            await asyncio.sleep(0.25 * speed)  # virtual seconds: a quarter of a wall second
            line = status_line(sup)
            if tty:
                sys.stdout.write("\r" + line[:160] + "\x1b[K")
            else:
                sys.stdout.write(line + "\n")
            sys.stdout.flush()

    print(f"idrive demo: {mission.name} on the simulated robot ({len(mission.steps)} steps), "
          f"{speed:g}x real time")
    result = simulate(cfg, mission, speed=speed, extra_tasks=[show])
    if tty:
        sys.stdout.write("\n")
    result["mission"] = mission.name
    print_summary(result)
    return Exit.OK if result["final_state"] == "IDLE" and not result["faults"] else Exit.MISSION
