"""``idrive paper``: the paper's figures next to what the simulator makes of them, and energy per soil.

Every figure is measured the way the daemon measures it (the summary, the slide telemetry, the
power monitor), on the paper's conditions: the straight run on the soil bin's compacted soil
(``loam``), the 180° turn calibrated on ``concrete`` and repeated on the soil bin. The currents
are stroke means of the Roboteq's motor amps while the slide runs (the paper logged motor torque,
which is motor current); the 75 W is the vehicle's power while it pulls the implement, the
paper's "weeding task", shown beside the whole run's mean and its peak (docs/model.md §6 says why the
paper's figure cannot be the run's mean). Each row says whether a constant was fitted to it or it is a
prediction, and names the constant or what it rests on. The turn footprint is compared axis by axis in
the robot's start frame, as the summary measures it: x along the start heading, y across it.

The README's table comes from one run of this command (``--markdown``).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from dataclasses import dataclass, field
from typing import Any

from hal.messages import SlideTelemetry
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import AppConfig, load_config
from idrive.control.mission import Mission, StraightStep, TurnStep
from idrive.control.records import TOPIC_POWER, TOPIC_STROKE, PowerRecord, StrokeRecord
from idrive.control.supervisor import Supervisor

SOILS = ("concrete", "loam", "sand", "wet_clay")
BOUNDS = {"power turning, peak"}  # the paper gives an upper bound ("never exceeding 100 W"), not a value
RUNNING = 0.5  # a telemetry sample counts for a stroke's mean once the slide runs at half its full speed


@dataclass
class Electrical:
    """Per-stroke electrical figures gathered from the bus during one simulated run."""

    strokes: list[StrokeRecord] = field(default_factory=list)
    slide: list[tuple[float, float, float]] = field(default_factory=list)  # t, motor amps, speed
    power: list[tuple[float, float]] = field(default_factory=list)  # t, W
    world: Any = None

    def listen(self, sup: Supervisor, bus: Bus) -> None:
        bus.listen(self._on, [TOPIC_STROKE, TOPIC_POWER, "/slide/telemetry"])

        def grab(s: Supervisor) -> None:
            if self.world is None and s.resources is not None:
                self.world = s.resources.get("sim.world")

        sup.on_tick.append(grab)

    def _on(self, topic: str, msg: Any) -> None:
        if isinstance(msg, StrokeRecord):
            self.strokes.append(msg)
        elif isinstance(msg, SlideTelemetry):
            self.slide.append((msg.t, msg.motor_amps, msg.speed_mps))
        elif isinstance(msg, PowerRecord):
            self.power.append((msg.t, msg.power_w))

    def stroke_amps(self, kinds: tuple[str, ...], full_speed: float) -> float:
        """Mean motor amps over the strokes of these kinds, while the slide runs."""
        vals = [a for st in self.strokes if st.kind in kinds
                for t, a, v in self.slide if st.t_start <= t <= st.t and abs(v) >= RUNNING * full_speed]
        return statistics.fmean(vals) if vals else math.nan

    def stroke_power(self, kinds: tuple[str, ...]) -> float:
        vals = [w for st in self.strokes if st.kind in kinds for t, w in self.power if st.t_start <= t <= st.t]
        return statistics.fmean(vals) if vals else math.nan


def run(cfg: AppConfig, mission: Mission) -> tuple[dict[str, Any], Electrical]:
    el = Electrical()
    result = simulate(cfg, mission, setup=el.listen)
    return result, el


def straight(cycles: int = 5, tool: str = "lowered") -> Mission:
    return Mission(name=f"straight-{cycles}", steps=[StraightStep(maneuver="straight", cycles=cycles, tool=tool)])


def turn(cycles: int = 3, direction: str = "left") -> Mission:
    return Mission(name=f"turn-{cycles}", steps=[TurnStep(maneuver="turn", direction=direction, cycles=cycles)])


def _cfg(soil: str, seed: int) -> AppConfig:
    return load_config(None, {"sim.seed": seed, "sim.soil.preset": soil})


def per_cycle(result: dict[str, Any]) -> list[float]:
    strokes = result["steps"][0]["strokes"]
    return [strokes[i]["heading_change_deg"] + strokes[i + 1]["heading_change_deg"]
            for i in range(0, len(strokes) - 1, 2)]


# Which constant was set so that a figure comes out ("fitted"), or what a figure rests on when nothing was
# set to it ("predicted"). docs/model.md §6 has the same table with the reasons; hal/config.py and
# sim_backends/soil.py name the figure beside each fitted constant. A fitted figure agrees by construction:
# only a predicted one tests the model.
FITTED = "fitted"
PREDICTED = "predicted"


def paper_figures(seed: int = 1) -> list[dict[str, Any]]:
    """One row per figure of the paper: its value, the simulator's, the deviation, the conditions, and
    whether a constant was fitted to it (``kind``: fitted / predicted, ``basis``: which constant, or what
    the prediction rests on)."""
    speed = load_config(None).sim.slide_speed_mps
    prism = load_config(None).robot.prism
    mount = f"the assumed prism mount ({prism.x_m:+.2f}, {prism.y_m:+.2f}) m"
    st, st_el = run(_cfg("loam", seed), straight())
    tc, _ = run(_cfg("concrete", seed), turn())
    ts, ts_el = run(_cfg("loam", seed), turn())
    cycles_c = per_cycle(tc)
    fx, fy = ts["footprint_m"]  # the start frame: x along the start heading, y to its left (never sorted)
    rows: list[tuple[str, float | None, float, str, str, str, str]] = [
        ("advance, 5 straight cycles", 4.98, st["distance_m"], "m", "loam, tool lowered", FITTED,
         "loam holding_n 131 N (with spike_dig_rate 0.15)"),
        ("time per straight cycle", 70.0, st["duration_s"] / st["cycles"], "s", "loam", FITTED,
         "sim.slide_speed_mps 0.0415 (set for ~70 s per cycle)"),
        ("drive current pulling the implement", 3.0, st_el.stroke_amps(("contraction",), speed), "A", "loam",
         FITTED, "loam draft_n_per_cm 66 N"),
        ("drive current, slide back to the front", 1.5, st_el.stroke_amps(("expansion",), speed), "A", "loam",
         FITTED, "robot.drive.no_load_a 1.28 A"),
        ("power, straight weeding (contraction strokes)", 75.0, st_el.stroke_power(("contraction",)), "W", "loam",
         PREDICTED, "the fitted 3 A pull, the pack's sag, an assumed 0.8 A of electronics"),
        ("power, straight run's mean", 75.0, st["mean_power_w"], "W", "loam", PREDICTED,
         "the fitted currents and cycle time, the assumed electronics"),
        ("power, straight run's peak", None, st["peak_power_w"], "W", "loam", PREDICTED,
         "the paper gives none"),
        ("turn per cycle (3 cycles for 180°)", 60.0, tc["heading_change_deg"] / tc["cycles"], "°", "concrete",
         FITTED, "robot.spike_trail_m 0.065 m"),
        ("turn per cycle, soil bin", 60.0, ts["heading_change_deg"] / ts["cycles"], "°", "loam", FITTED,
         "the same spike trail: this model's turning does not depend on the soil"),
        ("180° turn, duration", 220.0, ts["duration_s"], "s", "loam", PREDICTED,
         "3 cycles at the slide speed fitted to the straight cycle"),
        ("drive current turning", 2.0, ts_el.stroke_amps(("contraction", "expansion"), speed), "A", "loam",
         FITTED, "robot.drive.guide_friction 0.2, guide_base_m 0.10"),
        ("power turning, peak", 100.0, ts["peak_power_w"], "W", "loam", PREDICTED, "a bound, not a value"),
        ("turn footprint x, along the start heading (prism)", 1.2, fx, "m", "loam", PREDICTED, mount),
        ("turn footprint y, across it (prism)", 1.9, fy, "m", "loam", PREDICTED, mount),
    ]
    out: list[dict[str, Any]] = [
        {"figure": name, "paper": paper, "simulated": round(sim, 3), "unit": unit, "conditions": cond,
         "deviation": None if paper is None else round((sim - paper) / paper, 4), "bound": name in BOUNDS,
         "kind": kind, "basis": basis}
        for name, paper, sim, unit, cond, kind, basis in rows]
    out.append({"figure": "first turning cycle the smallest", "paper": "yes", "conditions": "concrete",
                "simulated": "yes" if cycles_c[0] < min(cycles_c[1:]) else "no",
                "per_cycle_deg": [round(c, 2) for c in cycles_c], "kind": PREDICTED,
                "basis": "the castors' swivel (assumed trail and reach)"})
    strokes = tc["steps"][0]["strokes"]
    larger = all(e["heading_change_deg"] > c["heading_change_deg"] for c, e in zip(strokes[::2], strokes[1::2],
                                                                                   strict=True))
    out.append({"figure": "expansion turns more than contraction", "paper": "yes", "conditions": "concrete",
                "simulated": "yes" if larger else "no", "kind": PREDICTED,
                "basis": "equations (1), (2) with the shift set to the paper's beta = 32°"})
    return out


def soil_figures(seed: int = 1, cycles: int = 3) -> list[dict[str, Any]]:
    """One row per soil: energy per metre (straight, tool lowered) and per degree (turn, tool raised)."""
    speed = load_config(None).sim.slide_speed_mps
    rows = []
    for soil in SOILS:
        st, st_el = run(_cfg(soil, seed), straight(cycles))
        tu, tu_el = run(_cfg(soil, seed), turn(cycles))
        world = st_el.world
        rows.append({
            "soil": soil,
            "advance_per_cycle_m": round(st["distance_m"] / max(1, st["cycles"]), 3),
            "wh_per_m": round(st["energy_wh"] / st["distance_m"], 3) if st["distance_m"] > 0.05 else math.inf,
            "pull_a": round(st_el.stroke_amps(("contraction",), speed), 2),
            "turn_deg_per_cycle": round(tu["heading_change_deg"] / max(1, tu["cycles"]), 1),
            "wh_per_deg": round(tu["energy_wh"] / abs(tu["heading_change_deg"]), 4)
            if abs(tu["heading_change_deg"]) > 1 else math.inf,
            "turn_a": round(tu_el.stroke_amps(("contraction", "expansion"), speed), 2),
            "tearouts": getattr(world, "tearouts", 0),
            "retries": sum(1 for f in st["faults"] if f.get("cause") == "spike_tearout"),
            "final_state": st["final_state"],
            "faults": sorted({f.get("cause", "") for f in st["faults"] + tu["faults"]}),
        })
    return rows


def markdown(paper: list[dict[str, Any]], soils: list[dict[str, Any]]) -> str:
    lines = ["| figure | conditions | paper | simulated | deviation | fitted or predicted | by |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in paper:
        kind = f"{r['kind']} | {r['basis']}"
        if isinstance(r["paper"], str):
            lines.append(f"| {r['figure']} | {r['conditions']} | {r['paper']} | {r['simulated']} | — | {kind} |")
            continue
        sim = f"{r['simulated']:.3g} {r['unit']}"
        if r["paper"] is None:
            lines.append(f"| {r['figure']} | {r['conditions']} | — | {sim} | — | {kind} |")
            continue
        if r.get("bound"):
            within = "within" if r["simulated"] <= r["paper"] else "above"
            lines.append(f"| {r['figure']} | {r['conditions']} | ≤ {r['paper']:g} {r['unit']} | {sim} | {within} "
                         f"| {kind} |")
            continue
        lines.append(f"| {r['figure']} | {r['conditions']} | {r['paper']:g} {r['unit']} | {sim} | "
                     f"{r['deviation']:+.1%} | {kind} |")
    lines += ["", "| soil | advance per cycle | Wh per metre | pull current | tear-outs (retries) | turn per cycle "
              "| Wh per degree | turn current |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in soils:
        lines.append(f"| {s['soil']} | {s['advance_per_cycle_m']:.2f} m | {s['wh_per_m']:.2f} | {s['pull_a']:.2f} A | "
                     f"{s['tearouts']} ({s['retries']}) | {s['turn_deg_per_cycle']:.1f}° | {s['wh_per_deg']:.4f} | "
                     f"{s['turn_a']:.2f} A |")
    return "\n".join(lines)


def cmd_paper(args: argparse.Namespace) -> int:
    paper = paper_figures(args.seed)
    soils = soil_figures(args.seed)
    if args.json:
        print(json.dumps({"paper": paper, "soils": soils}, sort_keys=True, default=str))
    else:
        print(markdown(paper, soils))
    return 0


