"""The figures a run is judged by, accumulated from bus messages only.

It reads what the daemon measured (fused pose, IMU yaw, prism track, power, FSM transitions),
never the simulator's truth, so the same code summarises a field run or a recorded log.

Headings: ``heading_change_deg`` is the pose estimate's (``/pose``: the gyro with its bias estimated,
held to the grid by the prism track), which is the robot's. The IMU's own yaw drifts with the gyro's
bias (0.01 °/s made 70–150° of turn out of each straight 80 m row of a field); its change is kept
under its own name, ``gyro_heading_change_deg``, to show that drift. Another heading source, such as a simulation's
ground truth, can be set beside them over the same spans (``reference_heading``): the caller names
it and feeds it; this module never reads one by itself.

Cross-track, on rows: of the reference point (``cross_track_*``, what the row controller steers)
and of the tool point (``tool_cross_track_*``, what weeds: ``tool_x_m`` behind it on the frame's axis,
so a heading error swings it off the line), both from the pose estimate. The tool point's figure is
only as good as the estimate's heading: it counts the poses taken while the heading's sigma
(``/nav/estimate``) is within ``TOOL_HEADING_SIGMA_DEG``, which keeps the heading's doubt under
half a centimetre at the tool; the first strokes of a run, which learn the heading from the prism
track, are left out (there the estimate's heading is degrees off, and so would the figure be).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from hal.messages import ImuSample, PrismFix
from idrive.control.pose import YawUnwrapper
from idrive.control.records import (
    EstimateRecord,
    FaultInjected,
    FaultRecord,
    LegRecord,
    PoseRecord,
    PowerRecord,
    PowerStatus,
    StrokeRecord,
)
from idrive.control.row import Line
from idrive.control.sequence import Transition

PATH_STEP_M = 0.05  # ignore jitter below this (prism noise is ±4 mm per fix) when adding up the path
TOOL_HEADING_SIGMA_DEG = 0.25  # 0.95 m behind the reference point: 4 mm (1 sigma) at the tool


@dataclass
class _Span:
    """Figures over one interval (the whole mission or one step)."""

    t0: float
    heading0: float | None  # the pose estimate's heading (unwrapped)
    pose0: PoseRecord | None = None
    pose1: PoseRecord | None = None
    path_m: float = 0.0
    path_anchor: tuple[float, float] | None = None
    energy0: float | None = None
    energy1: float = 0.0
    peak_w: float = 0.0
    t1: float = 0.0
    heading1: float | None = None
    gyro0: float | None = None  # the IMU's yaw (unwrapped)
    gyro1: float | None = None
    refs: dict[str, list[float]] = field(default_factory=dict)  # another heading source: [first, last]
    cycles: int = 0
    prism: list[tuple[float, float]] = field(default_factory=list)
    strokes: list[StrokeRecord] = field(default_factory=list)
    label: dict[str, Any] = field(default_factory=dict)
    line: Line | None = None  # a row leg's line: cross-track figures
    xt_sq: float = 0.0
    xt_n: int = 0
    xt_max: float = 0.0
    tool_x_m: float | None = None  # body x of the tool (None: not known, no tool figures)
    tool_sq: float = 0.0
    tool_n: int = 0
    tool_max: float = 0.0
    rows: list[dict[str, Any]] = field(default_factory=list)
    area_m2: float = 0.0

    def add_pose(self, p: PoseRecord, heading_known: bool = False) -> None:
        if not p.valid:
            return
        if self.line is not None:
            e = self.line.cross_track(p.x_m, p.y_m)
            self.xt_sq += e * e
            self.xt_n += 1
            self.xt_max = max(self.xt_max, abs(e))
            a = self.tool_x_m
            if a is not None and heading_known:
                h = math.radians(p.heading_deg)
                e = self.line.cross_track(p.x_m + a * math.cos(h), p.y_m + a * math.sin(h))
                self.tool_sq += e * e
                self.tool_n += 1
                self.tool_max = max(self.tool_max, abs(e))
        if self.pose0 is None:
            self.pose0 = p
        self.pose1 = p
        if self.path_anchor is None:
            self.path_anchor = (p.x_m, p.y_m)
        else:
            d = math.hypot(p.x_m - self.path_anchor[0], p.y_m - self.path_anchor[1])
            if d >= PATH_STEP_M:
                self.path_m += d
                self.path_anchor = (p.x_m, p.y_m)

    def add_power(self, p: PowerRecord) -> None:
        if self.energy0 is None:
            self.energy0 = p.energy_wh
        self.energy1 = p.energy_wh
        self.peak_w = max(self.peak_w, p.power_w)

    def figures(self) -> dict[str, Any]:
        duration = max(0.0, self.t1 - self.t0)
        energy = self.energy1 - (self.energy0 if self.energy0 is not None else self.energy1)
        dist = 0.0
        if self.pose0 is not None and self.pose1 is not None:
            dist = math.hypot(self.pose1.x_m - self.pose0.x_m, self.pose1.y_m - self.pose0.y_m)
        heading = 0.0
        if self.heading0 is not None and self.heading1 is not None:
            heading = self.heading1 - self.heading0
        gyro = self.gyro1 - self.gyro0 if self.gyro0 is not None and self.gyro1 is not None else 0.0
        refs = {f"{key}_heading_change_deg": round(h1 - h0, 3) for key, (h0, h1) in sorted(self.refs.items())}
        nav: dict[str, Any] = {}
        if self.xt_n:
            nav = {"cross_track_rms_m": round(math.sqrt(self.xt_sq / self.xt_n), 4),
                   "cross_track_max_m": round(self.xt_max, 4)}
            if self.tool_n:
                nav.update(tool_cross_track_rms_m=round(math.sqrt(self.tool_sq / self.tool_n), 4),
                           tool_cross_track_max_m=round(self.tool_max, 4))
        if self.rows:
            nav["rows"] = self.rows
            nav["rows_completed"] = len(self.rows)
            nav["area_m2"] = round(self.area_m2, 2)
        return {
            **self.label,
            **nav,
            "distance_m": round(dist, 4),
            "path_m": round(max(self.path_m, dist), 4),
            "heading_change_deg": round(heading, 3),
            "gyro_heading_change_deg": round(gyro, 3),
            **refs,
            "duration_s": round(duration, 3),
            "cycles": self.cycles,
            "energy_wh": round(energy, 4),
            "mean_power_w": round(energy * 3600.0 / duration, 3) if duration > 0 else 0.0,
            "peak_power_w": round(self.peak_w, 3),
            "footprint_m": [round(v, 4) for v in self._footprint()],
        }

    def _footprint(self) -> tuple[float, float]:
        """Extent of the prism track in the start frame: x along the start heading, y to its left."""
        if not self.prism:
            return (0.0, 0.0)
        h = math.radians(self.heading0 or 0.0)
        c, s = math.cos(h), math.sin(h)
        xs = [c * x + s * y for x, y in self.prism]
        ys = [-s * x + c * y for x, y in self.prism]
        return (max(xs) - min(xs), max(ys) - min(ys))


class Summary:
    """Feed it (topic, message) pairs; ``result()`` gives simulate's JSON object."""

    def __init__(self, imu_device: str = "imu", position_device: str = "position",
                 tool_x_m: float | None = None) -> None:
        self.imu_topic = f"/{imu_device}/imu"
        self.fix_topic = f"/{position_device}/fix"
        self.heading = YawUnwrapper()  # the pose estimate's (a recorded /pose is wrapped: unwrapped here)
        self.gyro = YawUnwrapper()  # the IMU's own yaw
        self.refs: dict[str, YawUnwrapper] = {}  # other heading sources (``reference_heading``)
        self.tool_x_m = tool_x_m
        self.heading_known = False  # the estimate's heading sigma within TOOL_HEADING_SIGMA_DEG
        self.mission: _Span | None = None
        self.step: _Span | None = None
        self.steps: list[_Span] = []
        self.faults: list[dict[str, Any]] = []
        self.final_state = "IDLE"
        self.row: _Span | None = None
        self.row_spacing_m = 0.75
        self._stroke_start: tuple[float, str, float | None] | None = None
        self.injected: list[dict[str, Any]] = []  # fault injection (sim_backends.faults), with reactions
        self.power0: PowerStatus | None = None
        self.power1: PowerStatus | None = None
        self._over = False  # the mission span has ended: what comes after it is not the mission's
        self.min_volts = math.inf
        self._t = 0.0

    def topics(self, cfg: Any = None) -> list[str]:
        """The topics the figures come from (everything else need not reach ``feed``)."""
        from idrive.control import records as r

        return [self.imu_topic, self.fix_topic, r.TOPIC_POSE, r.TOPIC_POWER, r.TOPIC_POWER_STATUS,
                r.TOPIC_TRANSITION, r.TOPIC_STROKE, r.TOPIC_FAULT, r.TOPIC_FAULT_INJECTED, r.TOPIC_LEG,
                r.TOPIC_ESTIMATE]

    def use_config(self, cfg: Any) -> None:
        """The robot's geometry from a config (an ``AppConfig`` or its JSON, as a recording attaches it):
        where the tool is, for the tool point's cross-track. Anything unreadable leaves it unknown."""
        robot = getattr(cfg, "robot", None)
        if robot is not None:
            self.tool_x_m = float(robot.tool_x_m)
        elif isinstance(cfg, dict) and isinstance(cfg.get("robot"), dict):
            x = cfg["robot"].get("tool_x_m")
            if isinstance(x, int | float) and not isinstance(x, bool):
                self.tool_x_m = float(x)

    def reference_heading(self, key: str, heading_deg: float) -> None:
        """Another heading source, tracked over the same spans: its change goes under
        ``{key}_heading_change_deg`` in the mission, each step and each row. The caller feeds it."""
        u = self.refs.get(key)
        if u is None:
            u = self.refs[key] = YawUnwrapper()
        h = u.update(heading_deg)
        for sp in self._open():
            if sp is not None:
                r = sp.refs.get(key)
                if r is None:
                    sp.refs[key] = [h, h]
                else:
                    r[1] = h

    def listen(self, bus: Any, cfg: Any = None) -> None:
        """Subscribe to ``bus``: ``feed`` for the rare topics, and one handler per frequent topic (a pose
        and an IMU sample at the IMU's rate, power at the slide's, a fix at the prism's), so those skip
        ``feed``'s chain of type tests. Each handler does what ``feed`` does for its kind (and hands
        anything else to ``feed``): the figures are the same."""
        from idrive.control import records as r

        if cfg is not None:
            self.use_config(cfg)

        fast = {r.TOPIC_POSE: self._feed_pose, self.imu_topic: self._feed_imu, r.TOPIC_POWER: self._feed_power,
                self.fix_topic: self._feed_fix}
        for topic, fn in fast.items():
            bus.listen(fn, [topic])
        bus.listen(self.feed, [t for t in self.topics(cfg) if t not in fast])

    def _feed_pose(self, topic: str, msg: Any) -> None:
        if type(msg) is not PoseRecord:
            self.feed(topic, msg)
            return
        self._t = msg.t
        self._pose_heading(msg.heading_deg)
        if not msg.valid:  # add_pose's own first test, once for every span
            return
        known = self.heading_known
        if self.mission is not None and not self._over:
            self.mission.add_pose(msg, known)
        if self.step is not None:
            self.step.add_pose(msg, known)
        if self.row is not None:
            self.row.add_pose(msg, known)

    def _pose_heading(self, heading_deg: float) -> None:
        """The estimate's heading, valid position or not (the heading is known before the position is)."""
        h = self.heading.update(heading_deg)
        for sp in self._open():
            if sp is not None:
                if sp.heading0 is None:
                    sp.heading0 = h
                sp.heading1 = h

    def _feed_imu(self, topic: str, msg: Any) -> None:
        if type(msg) is not ImuSample:
            self.feed(topic, msg)
            return
        self._t = t = msg.t
        gyro = self.gyro.update(msg.yaw_deg)
        for s in (None if self._over else self.mission, self.step, self.row):
            if s is not None:
                if s.gyro0 is None:
                    s.gyro0 = gyro
                s.gyro1 = gyro
                s.t1 = t

    def _feed_power(self, topic: str, msg: Any) -> None:
        if type(msg) is not PowerRecord:
            self.feed(topic, msg)
            return
        self._t = t = msg.t
        for s in (None if self._over else self.mission, self.step, self.row):
            if s is not None:
                s.add_power(msg)
                s.t1 = t

    def _feed_fix(self, topic: str, msg: Any) -> None:
        if type(msg) is not PrismFix:
            self.feed(topic, msg)
            return
        self._t = msg.t
        if msg.valid:
            xy = (msg.x_m, msg.y_m)
            for s in (None if self._over else self.mission, self.step, self.row):
                if s is not None:
                    s.prism.append(xy)

    def _open(self) -> tuple[_Span | None, _Span | None, _Span | None]:
        """The spans still open, None where there is none: an ended mission takes nothing more (a
        recording goes on after it). A tuple, not a filtered list: ``feed`` asks at the IMU's rate."""
        return None if self._over else self.mission, self.step, self.row

    def spans(self) -> list[_Span]:
        return [s for s in self._open() if s is not None]

    def feed(self, topic: str, msg: Any) -> None:
        t = getattr(msg, "t", self._t)
        self._t = t
        # the frequent kinds first (a pose and an IMU sample at the IMU's rate): the branches exclude
        # each other by type, so their order changes nothing but the cost
        if isinstance(msg, PoseRecord):
            self._pose_heading(msg.heading_deg)
            for s in self._open():
                if s is not None:
                    s.add_pose(msg, self.heading_known)
        elif topic == self.imu_topic and isinstance(msg, ImuSample):
            gyro = self.gyro.update(msg.yaw_deg)
            for s in self._open():
                if s is not None:
                    if s.gyro0 is None:
                        s.gyro0 = gyro
                    s.gyro1 = gyro
                    s.t1 = t
        elif isinstance(msg, PowerRecord):
            for s in self._open():
                if s is not None:
                    s.add_power(msg)
                    s.t1 = t
        elif topic == self.fix_topic and isinstance(msg, PrismFix):
            if msg.valid:
                for s in self.spans():
                    s.prism.append((msg.x_m, msg.y_m))
        elif isinstance(msg, Transition):
            self._on_transition(msg)
        elif isinstance(msg, StrokeRecord):
            if self.step is not None:
                self.step.strokes.append(msg)
            if self.mission is not None:
                self.mission.strokes.append(msg)
        elif isinstance(msg, LegRecord):
            self._on_leg(msg)
        elif isinstance(msg, FaultRecord):
            rec: dict[str, Any] = {"t": round(msg.t, 3), "source": msg.source, "reason": msg.reason,
                                   "state": msg.state}
            if msg.action:
                rec.update(cause=msg.cause, action=msg.action, latency_s=round(msg.t - msg.onset_t, 3),
                           bound_s=round(msg.bound_s, 3))
            self.faults.append(rec)
            self._pair(msg)
        elif isinstance(msg, FaultInjected):
            if msg.event == "begin":
                self.injected.append({"at_s": round(msg.t, 3), "device": msg.device, "kind": msg.kind,
                                      "duration_s": msg.duration_s if msg.duration_s >= 0 else None,
                                      "reaction": None, "cause": None, "latency_s": None, "bound_s": None,
                                      "reactions": []})
        elif isinstance(msg, PowerStatus):
            self._on_power_status(msg)
        elif isinstance(msg, EstimateRecord):
            self.heading_known = msg.heading_sigma_deg <= TOOL_HEADING_SIGMA_DEG

    def _on_power_status(self, msg: PowerStatus) -> None:
        """The power block covers the mission, as the top line does: from the last status before it
        began (or the first one after) to the one published as it ended (``Supervisor._apply``)."""
        if self._over and self.mission is not None and msg.t > self.mission.t1 + 1e-9:
            return
        if self.power0 is None or self.mission is None or msg.t <= self.mission.t0 + 1e-9:
            self.power0 = msg
            self.min_volts = msg.volts
        self.power1 = msg
        self.min_volts = min(self.min_volts, msg.volts)

    def _pair(self, msg: FaultRecord) -> None:
        """A fault record answers the open injections on its device (a CAN fault: any actuator)."""
        for inj in self.injected:
            devs = ("spike_left", "spike_right", "tool") if inj["device"] == "can" else (inj["device"],)
            if msg.source not in devs or msg.t < inj["at_s"] - 1e-6:
                continue
            end = inj["at_s"] + inj["duration_s"] if inj["duration_s"] is not None else math.inf
            if msg.t > end + msg.bound_s:
                continue
            inj["reactions"].append({"action": msg.action, "cause": msg.cause,
                                     "latency_s": round(msg.t - inj["at_s"], 3), "bound_s": round(msg.bound_s, 3)})
            if inj["reaction"] is None:
                inj.update(reaction=msg.action, cause=msg.cause, latency_s=round(msg.t - inj["at_s"], 3),
                           bound_s=round(msg.bound_s, 3))

    def power_figures(self) -> dict[str, Any]:
        p0, p1 = self.power0, self.power1
        if p0 is None or p1 is None:
            return {}

        def num(v: float, nd: int = 3) -> float | None:
            return round(v, nd) if math.isfinite(v) else None

        # the mission's energy is the top line's (the same /power samples), not a second difference of 1 Hz statuses
        energy = self.mission.figures()["energy_wh"] if self.mission is not None else p1.energy_wh - p0.energy_wh
        return {"soc_start": num(p0.soc, 4), "soc_end": num(p1.soc, 4), "energy_wh": num(energy),
                "charge_ah": num(p1.charge_ah - p0.charge_ah, 4), "volts_min": num(self.min_volts, 2),
                "wh_per_cycle": num(p1.wh_per_cycle, 4), "last_cycle_wh": num(p1.cycle_wh, 4),
                "maneuver_wh": num(p1.maneuver_wh, 4), "mean_power_w": num(p1.mean_power_w),
                "autonomy_h": num(p1.autonomy_h), "autonomy_cycles": num(p1.autonomy_cycles, 1),
                "cycles": p1.cycles}

    def _on_leg(self, rec: LegRecord) -> None:
        if rec.kind != "row":
            return
        if rec.event == "begin":
            self.row = self._new_span(rec.t)
            self.row.line = Line(rec.line_ox, rec.line_oy, rec.line_heading_deg)
            self.row.tool_x_m = self.tool_x_m
            self.row.label = {"row": rec.row, "length_m": rec.length_m}
            return
        if self.row is None:
            return
        self.row.t1 = rec.t
        fig = self.row.figures()
        fig.pop("footprint_m", None)
        owner = next((s for s in [self.step, *reversed(self.steps)] if s is not None
                      and s.label.get("index") == rec.step), None)
        if owner is not None:
            owner.rows.append(fig)
            owner.area_m2 += fig["distance_m"] * self.row_spacing_m
            # a row step's own cross-track figures are those of its row(s)
            owner.xt_sq += self.row.xt_sq
            owner.xt_n += self.row.xt_n
            owner.xt_max = max(owner.xt_max, self.row.xt_max)
            owner.tool_x_m = self.row.tool_x_m
            owner.tool_sq += self.row.tool_sq
            owner.tool_n += self.row.tool_n
            owner.tool_max = max(owner.tool_max, self.row.tool_max)
        self.row = None

    def _new_span(self, t: float) -> _Span:
        h, g = self.heading.value, self.gyro.value
        refs = {k: [u.value, u.value] for k, u in self.refs.items() if u.value is not None}
        return _Span(t0=t, heading0=h, heading1=h, gyro0=g, gyro1=g, refs=refs, t1=t)

    def _close_step(self, t: float) -> None:
        if self.step is not None:
            self.step.t1 = t
            self.steps.append(self.step)
            self.step = None

    def _on_transition(self, tr: Transition) -> None:
        if tr.table == "supervisor" and tr.from_state != tr.to_state:
            self.final_state = tr.to_state
            if tr.to_state == "RUNNING" and tr.from_state == "IDLE":
                self.mission = self._new_span(tr.t)
                self.steps = []
                self._over = False
            elif tr.to_state in ("IDLE", "FAULT", "ESTOP"):
                self._close_step(tr.t)
                if self.mission is not None and not self._over:  # a later reset is not the mission's end
                    self.mission.t1 = tr.t
                    self._over = True
        elif tr.table == "sequence" and tr.to_state == "prepare" and tr.from_state in ("none", "step_end"):
            if self.step is not None and self.step.label.get("index") == tr.step:
                return  # the next leg of the same step (a headland's turn, a field's next row)
            self._close_step(tr.t)
            self.step = self._new_span(tr.t)
            self.step.label = {"index": tr.step}
        elif tr.table == "sequence" and tr.to_state == "cycle_end":
            for s in self.spans():
                s.cycles += 1

    def result(self, mission: Any = None) -> dict[str, Any]:
        top = self.mission or self._new_span(self._t)
        out = top.figures()
        steps = []
        for i, span in enumerate(self.steps):
            fig = span.figures()
            if mission is not None and i < len(mission.steps):
                st = mission.steps[i]
                fig = {"maneuver": st.maneuver, **({"direction": st.direction} if st.maneuver == "turn" else {}),
                       **fig}
            fig["strokes"] = [
                {"kind": k.kind, "heading_change_deg": round(k.heading_change_deg, 3),
                 "duration_s": round(k.t - k.t_start, 3)}
                for k in span.strokes
            ]
            steps.append(fig)
        out.pop("index", None)
        out["final_state"] = self.final_state
        out["faults"] = self.faults
        out["power"] = self.power_figures()
        if self.injected:
            out["injected_faults"] = self.injected
        out["steps"] = steps
        return out
