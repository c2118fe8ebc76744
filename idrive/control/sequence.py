"""The stroke sequence: what each phase of a cycle commands, and the context the tables need.

``Sequencer`` is the half of the state machine that drives the ``SEQUENCE`` table's actions
(prepare, set the spikes, contract, expand, correct, end the cycle or the step) over the legs
of a mission, and interprets the slide, spike and tool tables. ``idrive.control.fsm.Machine``
adds the supervisor table on top: the one entry point, its actions and the manual moves.
Both halves are pure: no asyncio, no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from hal.config import RobotGeometry
from hal.messages import SpikeMode, ToolMode
from idrive.control._state import (
    SLIDE,
    SPIKE,
    SPIKE_EVENT_FOR,
    TOOL,
    TOOL_EVENT_FOR,
    Event,
    Go,
    Outcome,
    Phase,
    Refuse,
    SlideEvent,
    SlideState,
    SpikeEvent,
    SpikeState,
    State,
    ToolEvent,
    ToolState,
)
from idrive.control.commands import (
    Command,
    HoldActuators,
    SetSpike,
    SetTool,
    SlideHalt,
    SlideTo,
)
from idrive.control.cycle import DEFAULT_TOOL, REVERSE, CyclePlan, StrokeModes, plan_for
from idrive.control.legs import FieldLegs
from idrive.control.limits import Limits
from idrive.control.mission import Mission, StraightStep, TurnStep
from idrive.control.nav import AdvanceLeg, Leg
from idrive.control.records import LegRecord, PoseRecord
from idrive.control.row import Correction, RowController

SIDES = ("left", "right")
MAX_REASONS = 16  # the first (what latched the stop) and the 15 latest distinct others
REASON_CHARS = 300


@dataclass(frozen=True, slots=True)
class Transition:
    """One decision of one table, for the record (every one goes on the bus)."""

    t: float
    table: str
    from_state: str
    to_state: str
    event: str
    action: str = ""
    reason: str = ""
    step: int = -1
    cycle: int = 0


@dataclass
class Result:
    commands: list[Command] = field(default_factory=list)
    transitions: list[Transition] = field(default_factory=list)
    refused: str | None = None
    records: list[LegRecord] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.refused is None

    def extend(self, other: Result) -> None:
        """Take in what a follow-up event decided (its refusal stays its own)."""
        self.commands += other.commands
        self.transitions += other.transitions
        self.records += other.records


class Sequencer(FieldLegs):
    """The sequence over the legs of a mission (the field's legs: ``idrive.control.legs``)."""

    def __init__(self, geometry: RobotGeometry, limits: Limits | None = None) -> None:
        self.geo = geometry
        self.limits = limits or Limits()
        self.state = State.IDLE
        self.phase = Phase.NONE
        self.slide = SlideState.UNKNOWN
        self.spikes: dict[str, SpikeState] = dict.fromkeys(SIDES, SpikeState.UNKNOWN)
        self.spike_target: dict[str, SpikeMode] = {}
        self.tool = ToolState.UNKNOWN
        self.tool_target: ToolMode | None = None
        self.pending: set[str] = set()  # actuators ("left", "right", "tool") we wait for
        self.mission: Mission | None = None
        self.step_index = -1
        self.cycle = 0  # completed cycles in the current step
        self.strokes = 0  # strokes started in the current step
        self.heading_deg: float | None = None  # latest measured, unwrapped
        self.heading_start: float | None = None
        self.heading_target: float | None = None
        self.reasons: list[str] = []  # why we are in FAULT or ESTOP: distinct, bounded (``add_reason``)
        self.reason_counts: dict[str, int] = {}
        self._slide_target: SlideTo | None = None
        self._queue: deque[tuple[Event, dict[str, Any]]] = deque()
        self._t = 0.0
        # field work: the legs of the current step, where we are in the field, the row controller
        self.legs: deque[Any] = deque()  # Leg, or a plain straight/turn step
        self.leg: StraightStep | TurnStep | Leg | None = None
        self.leg_index = -1
        self.nav_row = 0
        self.nav_dir = 1
        self.nav_along = 0.0  # where on its line the last row ended (the next row step starts there)
        self.pose: PoseRecord | None = None
        self.row: RowController | None = None
        self._correction: Correction | None = None
        self._turn_start: tuple[PoseRecord, float] | None = None
        # the headland advance: (x0, y0, ux, uy, distance, reverse), planned when a cycle starts
        self._advance: tuple[float, float, float, float, float, bool] | None = None
        self._records: list[LegRecord] = []
        # spike tear-out: retries in this leg, the stroke's scale, where and what the torn stroke was
        self.retries = 0
        self.stroke_scale = 1.0
        self._regrip_at: float | None = None
        self._retry_target: SlideTo | None = None
        self._event_payload: dict[str, Any] = {}
        self._tool_lifted = False  # the tool was raised for a row correction
        self.slide_m: float | None = None  # measured
        self.drift_sigma_m = math.inf  # what dead reckoning added to the position since the last fix
        self._await_since: float | None = None  # a row's end waits for a fresh fix since then

    @property
    def front_m(self) -> float:
        return self.geo.stroke_m - self.limits.end_margin_m

    @property
    def back_m(self) -> float:
        return self.limits.end_margin_m

    def grid_heading(self) -> float:
        """The heading in the total station's grid: the pose estimator's (gyro bias estimated,
        corrected by the prism track)."""
        return self.heading_deg or 0.0

    def _record(self, result: Result, table: str, frm: str, to: str, ev: str, action: str = "",
                reason: str = "") -> None:
        # states and events as their names (``str`` of a StrEnum): the record, the bus and a replay
        # all hold one type, never an enum on one side and a string on the other
        result.transitions.append(
            Transition(self._t, table, str(frm), str(to), str(ev), action, reason, self.step_index, self.cycle)
        )

    def _step_table(self, name: str, table: dict, state: Any, ev: Any, result: Result, kind: type,
                    who: str = "") -> Any:
        outcome: Outcome = table[(state, ev)]
        label = f"{name}:{who}" if who else name
        if isinstance(outcome, Go):
            if outcome.to == "target":
                target = self.tool_target if name == "tool" else self.spike_target.get(who)
                new = kind(target.value) if target is not None else kind("unknown")
            else:
                new = kind(outcome.to)
            self._record(result, label, state.value, new.value, ev.value, outcome.action)
            return new
        self._record(result, label, state.value, state.value, ev.value, "", outcome.reason)
        return state

    def _halt(self, result: Result, slide_cmd: Command | None = None) -> None:
        result.commands += [slide_cmd or SlideHalt(), HoldActuators()]
        self._slide_target = None
        self.slide = self._step_table("slide", SLIDE, self.slide, SlideEvent.STOP, result, SlideState)
        for side in SIDES:
            self.spikes[side] = self._step_table("spike", SPIKE, self.spikes[side], SpikeEvent.HOLD,
                                                 result, SpikeState, who=side)
        self.tool = self._step_table("tool", TOOL, self.tool, ToolEvent.HOLD, result, ToolState)

    def _clear_mission(self) -> None:
        self.mission = None
        self.phase = Phase.NONE
        self.legs.clear()
        self.leg = None
        self.row = None
        self._correction = None
        self.pending.clear()
        self.heading_target = None
        self.step_index = -1
        self.cycle = self.strokes = 0

    @property
    def step(self) -> Any:
        """The leg being driven: a straight or turn step, or a leg of a field step."""
        assert self.leg is not None
        return self.leg

    @property
    def plan(self) -> CyclePlan:
        s = self.step
        if isinstance(s, AdvanceLeg) and self._advance is not None and self._advance[5]:
            return REVERSE
        return plan_for(s.maneuver, getattr(s, "direction", None) or getattr(s, "side", None))

    def _set_actuators(self, modes: StrokeModes | None, tool: ToolMode | None, result: Result,
                       resumed: bool = False) -> None:
        self.pending.clear()
        if tool is not None:
            self.tool_target = tool
            self.tool = self._step_table("tool", TOOL, self.tool, TOOL_EVENT_FOR[tool.value], result, ToolState)
            if self.tool is ToolState.MOVING:
                result.commands.append(SetTool(tool))
                self.pending.add("tool")
        if modes is not None:
            for side, mode in (("left", modes.left), ("right", modes.right)):
                self.spike_target[side] = mode
                self.spikes[side] = self._step_table("spike", SPIKE, self.spikes[side], SPIKE_EVENT_FOR[mode.value],
                                                     result, SpikeState, who=side)
                if self.spikes[side] is SpikeState.MOVING:
                    result.commands.append(SetSpike(side, mode))
                    self.pending.add(side)
        if not self.pending:
            self._queue.append((Event.ACTUATORS_DONE, {}))

    def _s_prepare(self, result: Result, resumed: bool = False) -> None:
        if not resumed:
            self.cycle = self.strokes = 0
            self.retries, self.stroke_scale = 0, 1.0
            self._tool_lifted = False
            if not self._begin_leg():
                return
            self.heading_start = self.heading_deg
            self.heading_target = self._heading_goal()
        tool = self.step.tool or DEFAULT_TOOL[self.step.maneuver]
        self._set_actuators(StrokeModes(SpikeMode.RETRACTED, SpikeMode.RETRACTED), tool, result, resumed)

    def _send_slide(self, cmd: SlideTo, result: Result) -> None:
        ev = {"contraction": SlideEvent.CONTRACT, "correction": SlideEvent.CONTRACT,
              "expansion": SlideEvent.EXPAND}.get(cmd.stroke, SlideEvent.MOVE)
        before = self.slide
        self.slide = self._step_table("slide", SLIDE, self.slide, ev, result, SlideState)
        outcome = SLIDE[(before, ev)]
        if isinstance(outcome, Refuse):
            # The table refused: the sequence would be wrong here. Stop rather than guess.
            self._queue.append((Event.FAULT, {"reason": f"sequence error: {outcome.reason}"}))
            return
        self._slide_target = cmd
        result.commands.append(cmd)

    def _s_to_front(self, result: Result, resumed: bool = False) -> None:
        if self.slide is SlideState.AT_FRONT:
            self._queue.append((Event.SLIDE_AT_FRONT, {}))
            return
        self._send_slide(SlideTo(self.front_m, "reposition"), result)

    def _s_set_contract(self, result: Result, resumed: bool = False) -> None:
        step = self.step
        if isinstance(step, AdvanceLeg) and not resumed and not self._plan_advance(step):
            self._queue.append((Event.DISTANCE_REACHED, {}))
            return
        self._set_actuators(self.plan.contraction, None, result, resumed)

    def _s_set_expand(self, result: Result, resumed: bool = False) -> None:
        tool = None
        if self._tool_lifted:  # back into the soil for the next contraction, while the spikes come out
            tool, self._tool_lifted = ToolMode.LOWERED, False
        self._set_actuators(self.plan.expansion, tool, result, resumed)

    def _stroke_length(self) -> float:
        """The step's stroke, shortened by the tear-out retries of this leg."""
        length = self.step.stroke_m or self.geo.stroke_m
        return length if self.stroke_scale >= 1.0 else max(self.limits.min_stroke_m, length * self.stroke_scale)

    def _stroke_cmd(self, stroke: str) -> SlideTo:
        length = self._stroke_length()
        target = max(self.back_m, self.front_m - length) if stroke == "contraction" else self.front_m
        return SlideTo(target, stroke, self.heading_target, self.plan.turn_sign)

    def _s_contract(self, result: Result, resumed: bool = False) -> None:
        if self._heading_done():
            self._queue.append((Event.HEADING_REACHED, {}))
            return
        self.strokes += 1
        cmd = self._stroke_cmd("contraction")
        step = self.step
        if self.row is not None and not resumed:
            self.row.begin_contraction(self.slide_m)
            goal = self.row.final_goal()
            self._correction = None
            if goal is not None and self.pose is not None:
                # the row's last contraction: stopped where the row ends, closed loop on the pose,
                # and never more slide travel than what is left (plus a margin): blind, it falls short
                h = math.radians(self.row.line.heading_deg)
                travel = self.row.final_travel(goal, self._stroke_length())
                cmd = SlideTo(max(self.back_m, self.front_m - travel), "contraction",
                              distance=(self.pose.x_m, self.pose.y_m, math.cos(h), math.sin(h), goal))
            else:
                self._correction = self.row.plan()
                if self._correction is not None:
                    cmd = SlideTo(self._correction.at_m, "contraction")
        elif isinstance(step, AdvanceLeg) and self._advance is not None and not self._advance[5]:
            cmd = SlideTo(cmd.target_m, "contraction", distance=self._advance[:5])
        self._send_slide(cmd, result)

    def _s_set_correct(self, result: Result, resumed: bool = False) -> None:
        """One spike out for the correction, and the tool out of the soil with it: one spike alone
        cannot hold the tool's draft without being dragged deeper (docs/model.md §5), which would eat
        the few centimetres the correction turns over. The tool rises while the spike does (no time
        lost) and goes back in while the spikes come out for the expansion."""
        assert self._correction is not None
        keep = "right" if self._correction.lift == "left" else "left"
        modes = {self._correction.lift: SpikeMode.RETRACTED, keep: SpikeMode.ACTIVE}
        tool = None
        if self.tool_target is ToolMode.LOWERED or self._tool_lifted:
            tool, self._tool_lifted = ToolMode.RAISED, True
        self._set_actuators(StrokeModes(modes["left"], modes["right"]), tool, result, resumed)

    def _s_correct(self, result: Result, resumed: bool = False) -> None:
        if self.row is not None:
            self.row.end_straight_part(self.slide_m)  # stationary while the spike lifted
        self._correction = None
        self._send_slide(SlideTo(self.back_m, "correction"), result)

    def _s_expand(self, result: Result, resumed: bool = False) -> None:
        if self.row is not None:
            self.row.end_straight_part(self.slide_m)
        if self._heading_done():
            self._queue.append((Event.HEADING_REACHED, {}))
            return
        self.strokes += 1
        cmd = self._stroke_cmd("expansion")
        if isinstance(self.step, AdvanceLeg) and self._advance is not None and self._advance[5]:
            cmd = SlideTo(cmd.target_m, "expansion", distance=self._advance[:5])
        self._send_slide(cmd, result)

    # ---- spike tear-out: the failsafe's retry ---------------------------------------------------------
    def _s_regrip(self, result: Result, resumed: bool = False) -> None:
        """The spikes tore out: stop the slide and pull them out, to set them again on fresh soil and go
        on with a shorter stroke. Past the retries, pause: the operator decides (raise the tool, wait)."""
        if not resumed:
            self.retries += 1
            at = self._event_payload.get("slide_m")
            self._regrip_at = float(at) if isinstance(at, int | float) else None
            self._retry_target = self._slide_target
            if self.retries > self.limits.tearout_retries:
                self._queue.append((Event.PAUSE, {"reason": (
                    f"spike tear-out: the spikes did not hold after {self.limits.tearout_retries} retries with "
                    f"shorter strokes (last {self._stroke_length():.2f} m); raise the tool or wait for firmer "
                    f"soil, then resume")}))
                return
            self.stroke_scale *= self.limits.tearout_scale
        result.commands.append(SlideHalt())
        self.slide = self._step_table("slide", SLIDE, self.slide, SlideEvent.STOP, result, SlideState)
        self._slide_target = None
        self._set_actuators(StrokeModes(SpikeMode.RETRACTED, SpikeMode.RETRACTED), None, result, resumed)

    def _s_set_regrip(self, result: Result, resumed: bool = False) -> None:
        self._set_actuators(self.plan.contraction, None, result, resumed)

    def _s_recontract(self, result: Result, resumed: bool = False) -> None:
        """The torn contraction goes on from where it stopped: shortened for a plain straight step; a row
        or a headland advance keeps its own target (its controller planned the stroke)."""
        orig, at = self._retry_target, self._regrip_at
        if orig is None:
            cmd = self._stroke_cmd("contraction")
        elif self.row is not None or isinstance(self.step, AdvanceLeg) or at is None:
            cmd = orig
        else:
            target = max(self.back_m, orig.target_m, at - self._stroke_length())
            cmd = SlideTo(target, "contraction", orig.heading_target_deg, orig.turn_sign, orig.distance)
        self._send_slide(cmd, result)

    def _heading_done(self) -> bool:
        if self.heading_target is None or self.heading_deg is None:
            return False
        sign = self.plan.turn_sign
        return sign * (self.heading_target - self.heading_deg) <= 0.0

    def _s_end_cycle(self, result: Result, resumed: bool = False) -> None:
        self.cycle += 1
        if self.row is not None and self.row.final_goal() is not None and not self._fix_fresh():
            self._await_since = self._t  # standing near the row's end, in a dropout: decide on a fix
            self._queue.append((Event.WAIT_FIX, {}))
            return
        self._decide_cycle()

    @property
    def awaiting_fix(self) -> bool:
        return self.phase is Phase.AWAIT_FIX

    def _decide_cycle(self) -> None:
        step = self.step
        if self.heading_target is not None:
            if self._heading_done():
                self._queue.append((Event.STEP_DONE, {}))
            elif self.cycle >= self.limits.max_heading_cycles:
                self._queue.append((Event.FAULT, {
                    "reason": f"heading not reached after {self.cycle} cycles "
                              f"(at {self.heading_deg:.1f}°, target {self.heading_target:.1f}°)"}))
            else:
                self._queue.append((Event.NEXT_CYCLE, {}))
            return
        if self.row is not None:
            if self.row.done():
                self._queue.append((Event.STEP_DONE, {}))
            elif self.cycle > self.row.max_cycles():
                self._queue.append((Event.FAULT, {"reason": f"row not finished after {self.cycle} cycles "
                                                            f"({self.row.remaining():.2f} m of {self.row.length_m} m "
                                                            f"left)"}))
            else:
                self._queue.append((Event.NEXT_CYCLE, {}))
            return
        if isinstance(step, AdvanceLeg):
            if self.cycle >= 4:
                self._queue.append((Event.FAULT, {"reason": "headland advance not reached after 4 cycles"}))
            else:
                self._queue.append((Event.NEXT_CYCLE, {}))  # not there yet: the distance is re-planned
            return
        n = step.cycles or 0
        self._queue.append((Event.NEXT_CYCLE if self.cycle < n else Event.STEP_DONE, {}))

    def _s_end_step(self, result: Result, resumed: bool = False) -> None:
        if self.slide in (SlideState.CONTRACTING, SlideState.EXPANDING, SlideState.MOVING):
            result.commands.append(SlideHalt())
            self.slide = self._step_table("slide", SLIDE, self.slide, SlideEvent.STOP, result, SlideState)
            self._slide_target = None
        assert self.mission is not None and self.leg is not None
        if isinstance(self.leg, AdvanceLeg) and not self._fix_fresh():
            # The closed loop stopped the advance on dead reckoning (a dropout), which lags or leads
            # the frame by centimetres: the second turn would land the robot off the next row's line.
            # As at a row's end, the robot stands and decides on a fresh fix: the advance is then planned
            # again from there (done within a centimetre, or on, or back). Counted as one of its cycles.
            self.cycle += 1
            self._await_since = self._t
            self._queue.append((Event.WAIT_FIX, {}))
            return
        self._records.append(self._row_record("end") if self.row is not None else
                             LegRecord(self._t, self.step_index, self.leg_index, self.leg.maneuver, "end"))
        if self.legs:
            self._queue.append((Event.NEXT_STEP, {}))
            return
        self.step_index += 1
        if self.step_index < len(self.mission.steps):
            self._queue.append((Event.NEXT_STEP, {}))
        else:
            self._queue.append((Event.MISSION_DONE, {}))

    # ---- why we stopped: bounded, however many e-stops arrive -----------------------------------------
    def set_reason(self, reason: str) -> None:
        self.reasons, self.reason_counts = [], {}
        self.add_reason(reason)

    def add_reason(self, reason: str) -> None:
        """Count a repeated reason instead of storing it again; cut long ones; keep the first and the latest."""
        if len(reason) > REASON_CHARS:
            reason = reason[: REASON_CHARS - 1] + "…"
        if reason in self.reason_counts:
            self.reason_counts[reason] += 1
            return
        self.reason_counts[reason] = 1
        self.reasons.append(reason)
        if len(self.reasons) > MAX_REASONS:
            gone = self.reasons.pop(1)
            self.reason_counts.pop(gone, None)
