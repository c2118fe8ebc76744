"""``idrive log plot FILE --out DIR``: the paper's figures 6–9 from a recording, as PNGs.

fig 6: the track (reference point x/y, prism fixes) with heading marks; fig 7: yaw over time;
fig 8: actuator positions and the slide over time; fig 9: drive current and power. matplotlib
(Agg, headless) is an optional dependency: ``pip install 'idrive[plot]'``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from hal.messages import ActuatorState, ImuSample, PrismFix, SlideTelemetry
from idrive.control.pose import YawUnwrapper
from idrive.control.records import PowerRecord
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
    return files
