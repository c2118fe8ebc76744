"""``idrive bench nav``: the pose estimator and the row controller against the simulator's truth.

Each run drives the simulated robot with the sensors at their worst (``HARD``): the gyro's bias
at 0.01 °/s (its sign by seed) with a random walk and the VN-100's rate noise, prism dropouts of
5 s every 60 s, 1 % outlier fixes 0.5 m off, and the fixes 0.1 s late (the estimator is told the
latency). The runs: 100 m rows at headings 0°, 37° and 90° on five seeds, and a 6-row × 50 m
field. Per row, against ``/sim/truth`` (which only the bench reads):

- cross-track RMS and max of the true reference point from the row's line, over the whole row, and
  of the true tool point (``robot.tool_x_m`` behind it on the frame's axis: what weeds, swung off the
  line by every heading error);
- the end error: where the row truly ended along its line, minus where it was to end;
- the heading error at the row's end (estimate − truth), and the largest over the run;
- the prism fixes gated (outliers) and dropped (no fix, or none at all);
- the daemon's own cross-track figures (``cross_track_rms_m`` / ``_max_m`` from its estimate, and
  ``tool_cross_track_rms_m`` / ``_max_m`` for the tool point) and how far they are from the truth's;
- NEES of (x, y, heading) at every epoch: its mean, the share of epochs inside the 95 % band of
  χ²(3), and the mean over epochs a minute apart (about independent) with its 95 % band.

The runs go to a process pool (``--jobs``); a 100 m row is about 3 simulated hours, a few minutes
of CPU. The figures are printed, never asserted here (``tests/test_estimator.py`` asserts on
short runs).
"""

from __future__ import annotations

import bisect
import math
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from hal.messages import TOPIC_SIM_TRUTH, SimTruth
from idrive.bus import Bus
from idrive.config import validate_config
from idrive.control.mission import parse_mission
from idrive.control.records import TOPIC_ESTIMATE, TOPIC_LEG, TOPIC_POSE, EstimateRecord, LegRecord, PoseRecord
from idrive.control.row import Line, wrap_deg
from idrive.control.supervisor import Supervisor

HARD: dict[str, Any] = {
    "imu_gyro_bias_walk_dps": 5e-5, "imu_gyro_noise_dps": 0.025,
    "prism_dropout_s": 5.0, "prism_dropout_every_s": 60.0, "prism_outlier_p": 0.01, "prism_outlier_m": 0.5,
    "prism_latency_s": 0.1,
}
BIAS_DPS = 0.01
CHI2_3_95 = (0.2158, 9.348)  # two-sided 95 % band of chi-square with 3 degrees of freedom
INDEPENDENT_S = 60.0


def chi2_quantile(p: float, dof: float) -> float:
    """Wilson–Hilferty: good to a few parts in a thousand for dof ≥ 15 (the independent-epochs
    band has 3 × their number; no SciPy needed). The per-epoch band of χ²(3) is ``CHI2_3_95``."""
    z = _norm_quantile(p)
    a = 2.0 / (9.0 * dof)
    return dof * (1.0 - a + z * math.sqrt(a)) ** 3


def _norm_quantile(p: float) -> float:
    """Acklam's rational approximation of the standard normal quantile."""
    a = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02, 1.383577518672690e02,
         -3.066479806614716e01, 2.506628277459239e00)
    b = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02, 6.680131188771972e01,
         -1.328068155288572e01)
    c = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00, -2.549732539343734e00,
         4.374664141464968e00, 2.938163982698783e00)
    d = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
    if p < 0.02425:
        q = math.sqrt(-2 * math.log(p))
        return (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / \
            ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1)
    if p > 1 - 0.02425:
        return -_norm_quantile(1 - p)
    q = p - 0.5
    r = q * q
    return (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q / \
        (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1)


class TruthLog:
    """What a run's figures need from the bus: truth, legs, poses and estimates (all in memory)."""

    def __init__(self, tool_x_m: float | None = None) -> None:
        self.tool_x_m = tool_x_m  # body x of the tool: its point's figures too (None: not asked)
        self.t: list[float] = []
        self.truth: list[SimTruth] = []
        self.legs: list[LegRecord] = []
        self.estimates: list[EstimateRecord] = []
        self.pose: PoseRecord | None = None
        self.heading_sigma_deg = math.inf
        self.heading_err: list[tuple[float, float]] = []  # (t, estimate − truth), once it has converged
        self.heading_err_all: list[tuple[float, float]] = []  # ... and from the start

    def attach(self, bus: Bus) -> None:
        bus.listen(self._on, [TOPIC_SIM_TRUTH, TOPIC_LEG, TOPIC_POSE, TOPIC_ESTIMATE])

    def _on(self, topic: str, msg: Any) -> None:
        if isinstance(msg, SimTruth):
            self.t.append(msg.t)
            self.truth.append(msg)
            p = self.pose
            if p is not None and p.valid:
                err = (msg.t, wrap_deg(p.heading_deg - msg.heading_deg))
                self.heading_err_all.append(err)
                if self.heading_sigma_deg < 1.0:  # past the first strokes (the 30° prior learned)
                    self.heading_err.append(err)
        elif isinstance(msg, PoseRecord):
            self.pose = msg
        elif isinstance(msg, LegRecord):
            self.legs.append(msg)
        elif isinstance(msg, EstimateRecord):
            self.estimates.append(msg)
            self.heading_sigma_deg = msg.heading_sigma_deg

    def at(self, t: float) -> tuple[float, float, float] | None:
        """Truth (x, y, heading in degrees) at ``t``, interpolated."""
        i = bisect.bisect_left(self.t, t)
        if i >= len(self.t) and self.t and t - self.t[-1] < 0.25:
            i = len(self.t) - 1  # just after the last sample (the run's very end)
        if i <= 0 or i >= len(self.t):
            return None
        a, b = self.truth[i - 1], self.truth[i]
        f = (t - a.t) / (b.t - a.t) if b.t > a.t else 0.0
        return (a.x_m + f * (b.x_m - a.x_m), a.y_m + f * (b.y_m - a.y_m),
                a.heading_deg + f * (b.heading_deg - a.heading_deg))

    # ---- figures -----------------------------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        out = []
        begins = [r for r in self.legs if r.kind == "row" and r.event == "begin"]
        ends = {(r.step, r.leg): r for r in self.legs if r.kind == "row" and r.event == "end"}
        for b in begins:
            e = ends.get((b.step, b.leg))
            if e is None:
                continue
            line = Line(b.line_ox, b.line_oy, b.line_heading_deg)
            on_row = [tr for tr in self.truth if b.t <= tr.t <= e.t]
            xt = [line.cross_track(tr.x_m, tr.y_m) for tr in on_row]
            end = self.at(e.t)
            row: dict[str, Any] = {"row": b.row, "length_m": b.length_m}
            if xt:
                row["truth_rms_m"] = math.sqrt(sum(v * v for v in xt) / len(xt))
                row["truth_max_m"] = max(abs(v) for v in xt)
            a = self.tool_x_m
            if on_row and a is not None:
                tool = [line.cross_track(tr.x_m + a * math.cos(math.radians(tr.heading_deg)),
                                         tr.y_m + a * math.sin(math.radians(tr.heading_deg))) for tr in on_row]
                row["tool_truth_rms_m"] = math.sqrt(sum(v * v for v in tool) / len(tool))
                row["tool_truth_max_m"] = max(abs(v) for v in tool)
            if end is not None and math.isfinite(e.end_along_m):
                row["end_error_m"] = line.along(end[0], end[1]) - e.end_along_m
            herr = [h for t, h in self.heading_err if b.t <= t <= e.t]
            if herr:
                row["end_heading_error_deg"] = herr[-1]
                row["max_heading_error_deg"] = max(abs(h) for h in herr)
            out.append(row)
        return out

    def nees(self) -> dict[str, Any]:
        vals: list[tuple[float, float]] = []
        for e in self.estimates:
            tr = self.at(e.measured_t_s)
            if tr is None or e.outcome in ("early",) or not math.isfinite(e.var_x):
                continue
            err = (e.x_m - tr[0], e.y_m - tr[1], math.radians(wrap_deg(e.heading_deg - tr[2])))
            n = _quadratic(err, ((e.var_x, e.cov_xy, e.cov_x_heading), (e.cov_xy, e.var_y, e.cov_y_heading),
                                 (e.cov_x_heading, e.cov_y_heading, e.var_heading)))
            if n is not None:
                vals.append((e.measured_t_s, n))
        vals = vals[len(vals) // 20:]  # the first 5 %: the heading still converging from its prior
        if not vals:
            return {}
        lo, hi = CHI2_3_95
        spaced: list[float] = []
        last = -math.inf
        for t, n in vals:
            if t - last >= INDEPENDENT_S:
                spaced.append(n)
                last = t
        m = len(spaced)
        return {"epochs": len(vals), "mean": sum(n for _, n in vals) / len(vals),
                "in_band": sum(1 for _, n in vals if lo <= n <= hi) / len(vals),
                "above_band": sum(1 for _, n in vals if n > hi) / len(vals),
                "independent_n": m, "independent_mean": sum(spaced) / m,
                "independent_band": (chi2_quantile(0.025, 3 * m) / m, chi2_quantile(0.975, 3 * m) / m)}


def _quadratic(e: tuple[float, float, float], m: tuple[tuple[float, ...], ...]) -> float | None:
    """eᵀ m⁻¹ e for a symmetric 3 × 3 m (None if singular)."""
    (a, b, c), (_, d, f), (_, _, i) = m
    det = a * (d * i - f * f) - b * (b * i - f * c) + c * (b * f - d * c)
    if not det > 0:
        return None
    inv = ((d * i - f * f, c * f - b * i, b * f - c * d),
           (c * f - b * i, a * i - c * c, b * c - a * f),
           (b * f - c * d, b * c - a * f, a * d - b * b))
    return sum(e[r] * inv[r][k] * e[k] for r in range(3) for k in range(3)) / det


FIELD_PACK_AH = 34.0  # a 6 × 50 m field is ~500 Wh: two packs (the paper's one holds 408 Wh)


def config_for(seed: int, hard: bool = True, field: bool = False, **sim: Any) -> Any:
    extra = dict(HARD) if hard else {}
    bias = BIAS_DPS if seed % 2 else -BIAS_DPS
    data: dict[str, Any] = {"sim": {"seed": seed, "imu_gyro_bias_fixed_dps": bias, **extra, **sim},
                            "estimator": {"prism_latency_s": extra.get("prism_latency_s", 0.0)}}
    if field:
        data["sim"]["battery_ah"] = FIELD_PACK_AH
        data["power"] = {"battery_ah": FIELD_PACK_AH}
    return validate_config(data)


def nav_run(seed: int, heading_deg: float, length_m: float, rows: int = 1, hard: bool = True) -> dict[str, Any]:
    """One run: a row (``rows`` 1) or a field, on the hard sensors; its figures against truth."""
    from idrive.bench.simulate import simulate

    cfg = config_for(seed, hard, field=rows > 1)
    step: dict[str, Any] = ({"maneuver": "row", "length_m": length_m} if rows == 1 else
                            {"maneuver": "field", "rows": rows, "length_m": length_m, "first_turn": "left"})
    mission = parse_mission({"name": f"nav-{rows}x{length_m:g}m-{heading_deg:g}deg",
                             "field": {"origin": [0.0, 0.0], "heading_deg": heading_deg}, "steps": [step]},
                            cfg.robot.stroke_m)
    log = TruthLog(cfg.robot.tool_x_m)
    kept: dict[str, Any] = {}

    def setup(sup: Supervisor, bus: Bus) -> None:
        log.attach(bus)
        kept["sup"] = sup

    w0 = time.perf_counter()
    result = simulate(cfg, mission, setup=setup, truth=True)
    wall = time.perf_counter() - w0
    sup: Supervisor = kept["sup"]
    own = result["steps"][0] if result["steps"] else {}
    own_rows = own.get("rows", [own]) if rows > 1 else [own]
    figures = log.rows()
    for fig, mine in zip(figures, own_rows, strict=False):
        fig["daemon_rms_m"] = mine.get("cross_track_rms_m")
        fig["daemon_max_m"] = mine.get("cross_track_max_m")
        fig["daemon_tool_rms_m"] = mine.get("tool_cross_track_rms_m")
        fig["daemon_tool_max_m"] = mine.get("tool_cross_track_max_m")
    f = sup.pose.filter
    herr = [abs(h) for _, h in log.heading_err]
    herr_all = [abs(h) for _, h in log.heading_err_all]
    return {"seed": seed, "heading_deg": heading_deg, "length_m": length_m, "rows": figures,
            "final_state": result["final_state"], "faults": [x["cause"] for x in result["faults"]],
            "gated": f.gated, "dropped": f.invalid + f.missing, "resets": f.resets, "used": f.used,
            "final_heading_error_deg": log.heading_err[-1][1] if log.heading_err else None,
            "max_heading_error_deg": max(herr) if herr else None,
            "max_heading_error_from_start_deg": max(herr_all) if herr_all else None,
            "nees": log.nees(), "simulated_s": result["duration_s"], "wall_s": round(wall, 1),
            "bias_dps": cfg.sim.imu_gyro_bias_fixed_dps, "bias_estimate_dps": f.bias_dps}


def _job(args: tuple[int, float, float, int, bool]) -> dict[str, Any]:
    return nav_run(*args)


def bench_nav(seeds: int = 5, headings: tuple[float, ...] = (0.0, 37.0, 90.0), length_m: float = 100.0,
              field_rows: int = 6, field_length_m: float = 50.0, jobs: int | None = None,
              out: Any = print) -> dict[str, Any]:
    jobs = jobs or max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)
    work: list[tuple[int, float, float, int, bool]] = [(s, h, length_m, 1, True)
                                                       for h in headings for s in range(1, seeds + 1)]
    if field_rows:  # the longest run first, so the pool is not left waiting for it at the end
        work.insert(0, (1, 90.0, field_length_m, field_rows, True))
    w0 = time.perf_counter()
    runs: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for r in pool.map(_job, work):
            runs.append(r)
            for line in table_lines([r], header=not runs[:-1]):
                out(line)
    return {"runs": runs, "wall_s": round(time.perf_counter() - w0, 1), "jobs": jobs,
            "conditions": {**HARD, "imu_gyro_bias_fixed_dps": f"±{BIAS_DPS}"}, "summary": summarise(runs)}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    rows = [(r, row) for r in runs for row in r["rows"]]
    single = [(r, row) for r, row in rows if len(r["rows"]) == 1]
    field = [row for r, row in rows if len(r["rows"]) > 1]
    worst: dict[str, Any] = {
        "rows": len(rows),
        "truth_rms_m_max": max((row.get("truth_rms_m", math.nan) for _, row in rows), default=None),
        "truth_max_m_max": max((row.get("truth_max_m", math.nan) for _, row in rows), default=None),
        "tool_truth_rms_m_max": max((row.get("tool_truth_rms_m", math.nan) for _, row in rows), default=None),
        "tool_truth_max_m_max": max((row.get("tool_truth_max_m", math.nan) for _, row in rows), default=None),
        "end_error_m_max": max((abs(row.get("end_error_m", math.nan)) for _, row in single), default=None),
        "daemon_vs_truth_m_max": max((max(abs((row.get("daemon_rms_m") or math.nan) - row["truth_rms_m"]),
                                          abs((row.get("daemon_max_m") or math.nan) - row["truth_max_m"]))
                                      for _, row in rows if "truth_rms_m" in row), default=None),
        "all_idle": all(r["final_state"] == "IDLE" for r in runs),
    }
    if field:
        worst["field_row_max_m_max"] = max(row.get("truth_max_m", math.nan) for row in field)
        fr = next(r for r in runs if len(r["rows"]) > 1)
        worst["field_final_heading_error_deg"] = fr["final_heading_error_deg"]
    return worst


def _deg(v: float | None) -> str:
    return "-" if v is None else f"{v:+.3f}"


def _cm(v: Any) -> str:
    return f"{100 * v:6.2f}" if isinstance(v, int | float) and math.isfinite(v) else "     -"


def table_lines(runs: list[dict[str, Any]], header: bool = True) -> list[str]:
    lines = []
    if header:
        lines += ["| run | seed | heading | row | RMS cm | max cm | end cm | tool RMS / max cm | hdg err ° (end / max) "
                  "| gated | dropped | daemon RMS / max cm | daemon tool RMS / max cm | NEES mean (in band) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        kind = f"{len(r['rows'])}×{r['length_m']:g} m field" if len(r["rows"]) > 1 else f"{r['length_m']:g} m row"
        nees = r.get("nees") or {}
        ne = f"{nees['mean']:.2f} ({100 * nees['in_band']:.0f} %)" if nees else "-"
        for i, row in enumerate(r["rows"]):
            first = i == 0
            hend, hmax = row.get("end_heading_error_deg"), row.get("max_heading_error_deg")
            hd = f"{hend:+.2f} / {hmax:.2f}" if hend is not None and hmax is not None else "-"
            lines.append(
                f"| {kind if first else ''} | {r['seed'] if first else ''} | {r['heading_deg']:g}° | {row['row']} "
                f"| {_cm(row.get('truth_rms_m'))} | {_cm(row.get('truth_max_m'))} | {_cm(row.get('end_error_m'))} "
                f"| {_cm(row.get('tool_truth_rms_m'))} / {_cm(row.get('tool_truth_max_m'))} | {hd} "
                f"| {r['gated'] if first else ''} "
                f"| {r['dropped'] if first else ''} | {_cm(row.get('daemon_rms_m'))} / {_cm(row.get('daemon_max_m'))} "
                f"| {_cm(row.get('daemon_tool_rms_m'))} / {_cm(row.get('daemon_tool_max_m'))} "
                f"| {ne if first else ''} |")
        if r["final_state"] != "IDLE" or r["faults"]:
            counts = Counter(r["faults"])
            lines.append(f"|   | {r['final_state']}; failsafe records: "
                         f"{', '.join(f'{c} ×{n}' for c, n in sorted(counts.items()))} |")
    return lines


QUICK = {"seeds": 1, "headings": (0.0, 90.0), "length_m": 4.0, "field_rows": 2, "field_length_m": 3.0}


def main(args: Any) -> int:
    """``idrive bench nav``: the table on stdout (``--json``: one object, the table on stderr)."""
    import json
    import sys

    kw: dict[str, Any] = dict(QUICK) if args.quick else {}
    if args.seeds is not None:
        kw["seeds"] = args.seeds
    if args.length_m is not None:
        kw["length_m"] = args.length_m
    out = (lambda s: print(s, file=sys.stderr)) if args.json else print
    from idrive.bench.figures import machine

    m = machine()
    out(f"machine: {m['nproc']} CPUs ({m['cpu']}), Python {m['python']}, load {m['loadavg_1m_at_start']}")
    res = bench_nav(jobs=args.jobs, out=out, **kw)
    res["machine"] = m
    s = res["summary"]
    out(f"worst of {s['rows']} rows against the truth: cross-track RMS {_cm(s['truth_rms_m_max'])} cm, "
        f"max {_cm(s['truth_max_m_max'])} cm (the tool point: RMS {_cm(s['tool_truth_rms_m_max'])} cm, "
        f"max {_cm(s['tool_truth_max_m_max'])} cm); row end {_cm(s['end_error_m_max'])} cm; the daemon's own "
        f"figures within {_cm(s['daemon_vs_truth_m_max'])} cm of the truth's; field: worst row max "
        f"{_cm(s.get('field_row_max_m_max'))} cm, final heading error {_deg(s.get('field_final_heading_error_deg'))}°; "
        f"{res['wall_s']} s wall on {res['jobs']} jobs")
    if args.json:
        print(json.dumps(res, sort_keys=True, default=str))
    return 0
