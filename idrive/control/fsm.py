"""The pure state machine: ``handle(event) -> commands``, no asyncio, no I/O.

It interprets the tables of ``idrive.control._state`` and holds the context they need (the mission, the
step and cycle counters, what it knows of the slide, spikes and tool). The supervisor feeds it
events and executes the commands it returns through the HAL; a log replay feeds it recorded events
and compares (the ArduPilot replay idea). Decisions that depend on the context (another cycle or
the next step?) are made here and fed back as internal events, so they show in the record too.
"""

from __future__ import annotations

from typing import Any

from hal.messages import SpikeMode, ToolMode
from idrive.control._state import (
    SEQUENCE,
    SLIDE,
    SPIKE,
    SPIKE_EVENT_FOR,
    SUPERVISOR,
    TOOL,
    TOOL_EVENT_FOR,
    Event,
    Go,
    Ignore,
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
from idrive.control.commands import SetSpike, SetTool, SlideEstop, SlideHalt, SlideRelease, SlideTo
from idrive.control.mission import Mission
from idrive.control.records import PoseRecord
from idrive.control.sequence import Result, Sequencer


class Machine(Sequencer):
    """The whole machine: the supervisor table over the sequence (``Sequencer``)."""

    # ---- observations (no transition of the supervisor; they update what the machine knows) ---
    def observe_slide(self, position_m: float) -> None:
        """Seed the slide state from telemetry before the first command."""
        self.slide_m = position_m
        if self.slide is SlideState.UNKNOWN:
            if position_m >= self.front_m - 1e-3:
                self.slide = SlideState.AT_FRONT
            elif position_m <= self.back_m + 1e-3:
                self.slide = SlideState.AT_BACK
            else:
                self.slide = SlideState.MID

    def observe_actuator(self, name: str, mode: str | None) -> None:
        """Seed a spike's or the tool's state from its measured position (``mode`` None = between)."""
        if name == "tool":
            if self.tool is ToolState.UNKNOWN and mode is not None:
                self.tool = ToolState(mode)
        elif self.spikes[name] is SpikeState.UNKNOWN and mode is not None:
            self.spikes[name] = SpikeState(mode)

    def observe_heading(self, heading_deg: float) -> None:
        self.heading_deg = heading_deg

    def observe_drift(self, sigma_m: float) -> None:
        """The position doubt dead reckoning has added since the last fix (a row's end waits for a fix)."""
        self.drift_sigma_m = sigma_m

    def observe_pose(self, pose: PoseRecord) -> None:
        if pose.valid:
            self.pose = pose
            if self.row is not None:
                self.row.on_pose(pose)

    # ---- the one entry point ------------------------------------------------------------------
    def handle(self, event: Event, t: float = 0.0, **payload: Any) -> Result:
        """Feed one event; internal follow-ups run to completion before it returns."""
        self._t = t
        result = Result()
        self._queue.append((event, payload))
        first = True
        while self._queue:
            ev, pl = self._queue.popleft()
            refused = self._supervise(ev, pl, result)
            if first:
                result.refused = refused
                first = False
        result.records, self._records = self._records, []
        return result

    def actuator_reached(self, name: str, t: float = 0.0) -> Result:
        """An actuator reached its commanded position; ACTUATORS_DONE when all we wait for have."""
        self._t = t
        result = Result()
        if name == "tool":
            self.tool = self._step_table("tool", TOOL, self.tool, ToolEvent.REACHED, result, ToolState)
        else:
            self.spikes[name] = self._step_table("spike", SPIKE, self.spikes[name], SpikeEvent.REACHED,
                                                 result, SpikeState, who=name)
        if name in self.pending:
            self.pending.discard(name)
            if not self.pending:
                result.extend(self.handle(Event.ACTUATORS_DONE, t))
        return result

    def slide_arrived(self, where: str, t: float = 0.0) -> Result:
        """The slide controller reached its target: ``front``, ``back`` or ``target`` (between)."""
        self._t = t
        result = Result()
        ev = {"front": SlideEvent.REACHED_FRONT, "back": SlideEvent.REACHED_BACK}.get(where, SlideEvent.REACHED_TARGET)
        self.slide = self._step_table("slide", SLIDE, self.slide, ev, result, SlideState)
        self._slide_target = None
        sup = {"front": Event.SLIDE_AT_FRONT, "back": Event.SLIDE_AT_BACK}.get(where, Event.SLIDE_AT_TARGET)
        if sup is Event.SLIDE_AT_TARGET and self._correction is not None and self.phase is Phase.CONTRACTING:
            sup = Event.CORRECT
        result.extend(self.handle(sup, t))
        return result

    # ---- table interpretation ------------------------------------------------------------------
    def _supervise(self, ev: Event, payload: dict[str, Any], result: Result) -> str | None:
        outcome = SUPERVISOR[(self.state, ev)]
        reason = payload.get("reason", "")
        if isinstance(outcome, Refuse):
            self._record(result, "supervisor", self.state, self.state, ev, "", outcome.reason)
            return outcome.reason
        if isinstance(outcome, Ignore):
            self._record(result, "supervisor", self.state, self.state, ev, "", outcome.reason)
            return None
        if outcome.action == "manual":
            refused = self._manual(payload, result)
            self._record(result, "supervisor", self.state, self.state, ev, "manual", refused or "")
            return refused
        if outcome.action == "begin_mission":
            mission = payload.get("mission")
            if not isinstance(mission, Mission):
                self._record(result, "supervisor", self.state, self.state, ev, "", "no mission given")
                return "no mission given"
            if self.slide is SlideState.UNKNOWN:
                self._record(result, "supervisor", self.state, self.state, ev, "", "no slide telemetry yet")
                return "slide position unknown: no telemetry yet"
            refused = self.start_refusal(mission)  # a first row the robot cannot begin from where it stands
            if refused:
                self._record(result, "supervisor", self.state, self.state, ev, "", refused)
                return refused
        before = self.state
        self.state = State(outcome.to)
        self._record(result, "supervisor", before, self.state, ev, outcome.action, reason)
        getattr(self, f"_a_{outcome.action}")(ev, payload, result)
        return None

    # ---- supervisor actions -----------------------------------------------------------------------
    def _a_begin_mission(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self.mission = payload["mission"]
        self.step_index = 0
        self.leg_index = -1
        self.nav_row, self.nav_dir = 0, 1
        self.phase = Phase.NONE
        self._queue.append((Event.BEGIN_STEP, {}))

    def _a_sequence(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        outcome = SEQUENCE[(self.phase, ev)]
        self._event_payload = payload
        if isinstance(outcome, Go):
            before = self.phase
            self.phase = Phase(outcome.to)
            self._record(result, "sequence", before, self.phase, ev, outcome.action)
            getattr(self, f"_s_{outcome.action}")(result)
        else:
            self._record(result, "sequence", self.phase, self.phase, ev, "", outcome.reason)

    def _a_halt(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self._resume_target = self._slide_target
        self._halt(result)

    def _a_resume(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        """Re-issue the current phase from what is measured now; nothing else moves."""
        action = {
            Phase.PREPARE: "prepare", Phase.SET_CONTRACT: "set_contract", Phase.SET_EXPAND: "set_expand",
            Phase.TO_FRONT: "to_front", Phase.CONTRACTING: "contract", Phase.EXPANDING: "expand",
            Phase.SET_CORRECT: "set_correct", Phase.CORRECTING: "correct",
            Phase.REGRIP: "regrip", Phase.SET_REGRIP: "set_regrip", Phase.AWAIT_FIX: "await_fix",
        }.get(self.phase)
        if action in ("contract", "expand", "correct"):
            # reached while it was stopping? then the stroke is over: go on from there
            done = {"contract": (SlideState.AT_BACK, Event.SLIDE_AT_BACK),
                    "correct": (SlideState.AT_BACK, Event.SLIDE_AT_BACK),
                    "expand": (SlideState.AT_FRONT, Event.SLIDE_AT_FRONT)}[action]
            if self.slide is done[0]:
                self._queue.append((done[1], {}))
                return
            target = getattr(self, "_resume_target", None)
            if target is not None:
                self._send_slide(target, result)
                return
        if action is not None:
            getattr(self, f"_s_{action}")(result, resumed=True)

    def _a_abort(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self._halt(result)
        self._clear_mission()

    def _a_finish(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self._clear_mission()

    def _a_estop(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        reason = payload.get("reason") or "e-stop"
        self.set_reason(reason)
        self._halt(result, SlideEstop(reason))
        self._clear_mission()

    def _a_record_estop(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        reason = payload.get("reason") or "e-stop"
        self.add_reason(reason)
        result.commands.append(SlideEstop(reason))

    def _a_safe_stop(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self.set_reason(payload.get("reason") or ev.value)
        self._halt(result)
        self._clear_mission()

    def _a_record_fault(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self.add_reason(payload.get("reason") or ev.value)

    def _a_reset(self, ev: Event, payload: dict[str, Any], result: Result) -> None:
        self.reasons, self.reason_counts = [], {}
        result.commands += [SlideRelease(), SlideHalt()]
        self._clear_mission()

    # ---- manual moves (IDLE only) --------------------------------------------------------------------
    def _manual(self, payload: dict[str, Any], result: Result) -> str | None:
        what = payload.get("what")
        if what == "stroke":
            kind = payload.get("kind")
            ev = SlideEvent.CONTRACT if kind == "contraction" else SlideEvent.EXPAND
            outcome = SLIDE[(self.slide, ev)]
            if isinstance(outcome, Refuse):
                self._record(result, "slide", self.slide, self.slide, ev, "", outcome.reason)
                return outcome.reason
            target = self.back_m if ev is SlideEvent.CONTRACT else self.front_m
            self._send_slide(SlideTo(target, str(kind)), result)
            return None
        if what == "slide":
            target = float(payload["target_m"])
            if not self.back_m - 1e-9 <= target <= self.front_m + 1e-9:
                return f"position_m {target} is outside the slide's travel [{self.back_m}, {self.front_m}]"
            outcome = SLIDE[(self.slide, SlideEvent.MOVE)]
            if isinstance(outcome, Refuse):
                return outcome.reason
            self._send_slide(SlideTo(target, "move"), result)
            return None
        if what == "spike":
            side, mode = payload["side"], SpikeMode(payload["mode"])
            self.spike_target[side] = mode
            self.spikes[side] = self._step_table("spike", SPIKE, self.spikes[side], SPIKE_EVENT_FOR[mode.value], result,
                                                 SpikeState, who=side)
            if self.spikes[side] is SpikeState.MOVING:
                result.commands.append(SetSpike(side, mode))
            return None
        if what == "tool":
            mode_t = ToolMode(payload["mode"])
            self.tool_target = mode_t
            self.tool = self._step_table("tool", TOOL, self.tool, TOOL_EVENT_FOR[mode_t.value], result, ToolState)
            if self.tool is ToolState.MOVING:
                result.commands.append(SetTool(mode_t))
            return None
        return f"unknown manual move {what!r}"
