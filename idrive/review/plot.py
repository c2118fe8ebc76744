"""``idrive log plot FILE --out DIR``: the paper's figures 6–9 from a recording, as PNGs.

fig 6: the track (reference point x/y, prism fixes) with heading marks; fig 7: yaw over time;
fig 8: actuator positions and the slide over time; fig 9: drive current and power. A simulated
run's recording also holds the simulator's truth (``/sim/truth``): then ``estimate_error.png``
draws the pose estimator's error against it — across and along the frame's axis, and the
heading — inside its own ±2σ (``/nav/estimate``), with the gated fixes and the dropouts marked.
matplotlib (Agg, headless) is an optional dependency: ``pip install 'idrive[plot]'``.
"""

from __future__ import annotations

import bisect
import math
from pathlib import Path
from typing import Any

from hal.messages import ActuatorState, ImuSample, PrismFix, SimTruth, SlideTelemetry
from idrive.control.pose import YawUnwrapper
from idrive.control.records import EstimateRecord, PowerRecord
from idrive.errors import InputError
from idrive.review.logs import iter_messages, pose_from_foxglove


def _matplotlib() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise InputError("idrive log plot", [
            "matplotlib is not installed: pip install 'idrive[plot]' (or pip install matplotlib)"]) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot(path: str | Path, out_dir: str | Path) -> list[Path]:
    plt = _matplotlib()
    out = Path(out_dir)
    pose: list[tuple[float, float, float]] = []
    prism: list[tuple[float, float]] = []
    yaw: list[tuple[float, float]] = []
    acts: dict[str, list[tuple[float, float]]] = {}
    slide: list[tuple[float, float, float]] = []
    power: list[tuple[float, float]] = []
    truth: list[SimTruth] = []
    estimates: list[EstimateRecord] = []
    unwrap = YawUnwrapper()
    for topic, t, m in iter_messages(path):
        if topic == "/pose" and isinstance(m, dict):
            p = pose_from_foxglove(m, t)
            pose.append((p.x_m, p.y_m, p.heading_deg))
        elif isinstance(m, PrismFix) and m.valid:
            prism.append((m.x_m, m.y_m))
        elif isinstance(m, ImuSample):
            yaw.append((m.t, unwrap.update(m.yaw_deg)))
        elif isinstance(m, ActuatorState):
            acts.setdefault(m.device, []).append((m.t, m.position_mm))
        elif isinstance(m, SlideTelemetry):
            slide.append((m.t, m.position_m, m.motor_amps))
        elif isinstance(m, PowerRecord):
            power.append((m.t, m.power_w))
        elif isinstance(m, SimTruth):
            truth.append(m)
        elif isinstance(m, EstimateRecord):
            estimates.append(m)
    if not (pose or yaw or slide):
        raise InputError(str(path), ["nothing to plot: no pose, IMU or slide messages"])
    out.mkdir(parents=True, exist_ok=True)  # only once there is something to put in it
    files: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)

    fig, ax = plt.subplots(figsize=(7, 6))
    if prism:
        ax.plot(*zip(*prism, strict=True), ".", ms=2, color="0.6", label="prism fixes")
    if pose:
        ax.plot([p[0] for p in pose], [p[1] for p in pose], "-", lw=1, label="reference point")
        step = max(1, len(pose) // 40)
        for x, y, h in pose[::step]:
            ax.arrow(x, y, 0.15 * math.cos(math.radians(h)), 0.15 * math.sin(math.radians(h)), width=0.005,
                     color="C3")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Track with heading (fig. 6)")
    ax.set_aspect("equal", "datalim")
    ax.legend()
    save(fig, "fig6_track.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    if yaw:
        ax.plot(*zip(*yaw, strict=True), lw=1)
    ax.set(xlabel="time (s)", ylabel="yaw (deg, unwrapped)", title="Yaw over time (fig. 7)")
    save(fig, "fig7_yaw.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    for dev, series in sorted(acts.items()):
        ax.plot(*zip(*series, strict=True), lw=1, label=f"{dev} (mm)")
    if slide:
        ax2 = ax.twinx()
        ax2.plot([s[0] for s in slide], [s[1] for s in slide], "k--", lw=1, label="slide (m)")
        ax2.set_ylabel("slide position (m)")
    ax.set(xlabel="time (s)", ylabel="actuator extension (mm)", title="Actuators and slide (fig. 8)")
    ax.legend(loc="upper left")
    save(fig, "fig8_actuators.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    if slide:
        a1.plot([s[0] for s in slide], [s[2] for s in slide], lw=1)
    a1.set(ylabel="drive current (A)", title="Drive current and power (fig. 9)")
    if power:
        a2.plot(*zip(*power, strict=True), lw=1, color="C1")
    a2.set(xlabel="time (s)", ylabel="power (W)")
    save(fig, "fig9_power.png")
    errors = estimate_errors(truth, estimates)
    if errors:
        save(_error_figure(plt, errors), "estimate_error.png")
    return files


def estimate_errors(truth: list[SimTruth], estimates: list[EstimateRecord]) -> list[dict[str, float]]:
    """The estimate at each prism epoch against the truth at its measurement time: errors across
    and along the frame's axis (m) and in heading (deg), with their sigmas and the fix's outcome."""
    if len(truth) < 2:
        return []
    ts = [s.t for s in truth]
    out = []
    for e in estimates:
        i = bisect.bisect_left(ts, e.measured_t_s)
        if i <= 0 or i >= len(ts) or not math.isfinite(e.var_x):
            continue
        a, b = truth[i - 1], truth[i]
        f = (e.measured_t_s - a.t) / (b.t - a.t) if b.t > a.t else 0.0
        x, y = a.x_m + f * (b.x_m - a.x_m), a.y_m + f * (b.y_m - a.y_m)
        h = a.heading_deg + f * (b.heading_deg - a.heading_deg)
        c, s = math.cos(math.radians(h)), math.sin(math.radians(h))
        ex, ey = e.x_m - x, e.y_m - y
        var_along = c * c * e.var_x + 2 * c * s * e.cov_xy + s * s * e.var_y
        var_across = s * s * e.var_x - 2 * c * s * e.cov_xy + c * c * e.var_y
        out.append({"t": e.measured_t_s, "along": c * ex + s * ey, "across": -s * ex + c * ey,
                    "heading": (e.heading_deg - h + 180.0) % 360.0 - 180.0,
                    "s_along": math.sqrt(max(0.0, var_along)), "s_across": math.sqrt(max(0.0, var_across)),
                    "s_heading": math.degrees(math.sqrt(max(0.0, e.var_heading))),
                    "gated": 1.0 if e.outcome in ("gated", "reset") else 0.0,
                    "missing": 1.0 if e.outcome == "invalid" else 0.0})
    return out


def _error_figure(plt: Any, errors: list[dict[str, float]]) -> Any:
    t = [e["t"] for e in errors]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, key, scale, unit in ((axes[0], "across", 100.0, "cm"), (axes[1], "along", 100.0, "cm"),
                                 (axes[2], "heading", 1.0, "deg")):
        sig = [2 * scale * e["s_" + key] for e in errors]
        ax.fill_between(t, [-v for v in sig], sig, color="C0", alpha=0.2, lw=0, label="±2σ (the estimator's own)")
        ax.plot(t, [scale * e[key] for e in errors], lw=0.8, color="C0", label="estimate − truth")
        gated = [scale * e[key] for e in errors if e["gated"]]
        if gated:
            ax.plot([e["t"] for e in errors if e["gated"]], gated, "x", color="C3", ms=4, label="fix gated")
        for e in errors:
            if e["missing"]:
                ax.axvspan(e["t"] - 0.1, e["t"] + 0.1, color="0.85", lw=0)
        ax.set(ylabel=f"{key} ({unit})")
    axes[0].set_title("Pose estimate against the simulator's truth (grey: no fix)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[2].set(xlabel="time (s)")
    return fig
