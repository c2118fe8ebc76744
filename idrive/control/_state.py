"""Every state machine of the robot, as tables (h11's ``_state.py`` rule: everything that affects
states and transitions lives in this file; why tables and not a library: ``docs/decisions.md``).

Five tables, each total over its (state, event) product — every pair is either a transition
(``Go``), a no-op that is recorded (``Ignore``), or a refusal with a reason (``Refuse``). A missing
pair is a bug, and ``tests/test_fsm_table.py`` checks that none is missing.

- ``SUPERVISOR``: IDLE / RUNNING / PAUSED / FAULT / ESTOP.
- ``SEQUENCE``: the phases of a maneuver (paper section III-C), consulted only while RUNNING.
- ``SLIDE``: where the slide is and which stroke it is making.
- ``SPIKE``: each spike's mode (retracted, passive, active) and the moves between them.
- ``TOOL``: raised / lowered.

Actions are names; ``idrive.control.fsm`` maps each to the commands it issues. No I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from itertools import product
from typing import Any


class State(StrEnum):
    IDLE = "IDLE"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"
    FAULT = "FAULT"
    ESTOP = "ESTOP"


class Event(StrEnum):
    # from an operator (RPC, CLI, mission runner)
    START = "start"
    PAUSE = "pause"
    RESUME = "resume"
    ABORT = "abort"
    ESTOP = "estop"
    RESET = "reset"
    MANUAL = "manual"
    # from the devices, through the supervisor's trackers
    ACTUATORS_DONE = "actuators_done"
    SLIDE_AT_FRONT = "slide_at_front"
    SLIDE_AT_BACK = "slide_at_back"
    SLIDE_AT_TARGET = "slide_at_target"
    HEADING_REACHED = "heading_reached"
    DISTANCE_REACHED = "distance_reached"
    TRACTION_LOST = "traction_lost"  # the failsafe's spike_tearout (retry): the spikes tore out
    FIX = "fix"  # a prism epoch, fed only while an end waits for one (Phase.AWAIT_FIX)
    STROKE_TIMEOUT = "stroke_timeout"
    ACTUATOR_TIMEOUT = "actuator_timeout"
    FAULT = "fault"
    # raised by the machine itself after a decision
    BEGIN_STEP = "begin_step"
    CORRECT = "correct"  # a row's contraction reached the point where one spike is lifted
    NEXT_CYCLE = "next_cycle"
    WAIT_FIX = "wait_fix"  # near a row's end, or a headland advance stopped, with no fresh fix: decided on one
    STEP_DONE = "step_done"
    NEXT_STEP = "next_step"
    MISSION_DONE = "mission_done"


class Phase(StrEnum):
    NONE = "none"  # no maneuver under way
    PREPARE = "prepare"  # tool to the step's position, spikes out of the soil
    TO_FRONT = "to_front"  # slide to the front with the spikes out: the frame stays put
    SET_CONTRACT = "set_contract"  # spikes to their contraction modes
    CONTRACTING = "contracting"  # slide to the back: gripping spikes pull the frame forward
    SET_CORRECT = "set_correct"  # a row correction: one spike lifted, the slide stopped
    CORRECTING = "correcting"  # the rest of the contraction on one spike: the frame turns
    REGRIP = "regrip"  # the spikes tore out: slide stopped, spikes out of the soil
    SET_REGRIP = "set_regrip"  # spikes into fresh soil, for the rest of the stroke (shortened)
    SET_EXPAND = "set_expand"  # spikes to their expansion modes
    EXPANDING = "expanding"  # slide to the front
    CYCLE_END = "cycle_end"
    AWAIT_FIX = "await_fix"  # standing near a row's end or where an advance stopped: decided on a fresh prism fix
    STEP_END = "step_end"


class SlideState(StrEnum):
    UNKNOWN = "unknown"
    AT_FRONT = "at_front"
    AT_BACK = "at_back"
    MID = "mid"
    CONTRACTING = "contracting"
    EXPANDING = "expanding"
    MOVING = "moving"  # a manual move to a position


class SlideEvent(StrEnum):
    CONTRACT = "contract"
    EXPAND = "expand"
    MOVE = "move"
    REACHED_FRONT = "reached_front"
    REACHED_BACK = "reached_back"
    REACHED_TARGET = "reached_target"
    STOP = "stop"


class SpikeState(StrEnum):
    UNKNOWN = "unknown"
    RETRACTED = "retracted"
    PASSIVE = "passive"
    ACTIVE = "active"
    MOVING = "moving"


class SpikeEvent(StrEnum):
    SET_RETRACTED = "set_retracted"
    SET_PASSIVE = "set_passive"
    SET_ACTIVE = "set_active"
    REACHED = "reached"
    HOLD = "hold"


class ToolState(StrEnum):
    UNKNOWN = "unknown"
    RAISED = "raised"
    LOWERED = "lowered"
    MOVING = "moving"


class ToolEvent(StrEnum):
    RAISE = "raise"
    LOWER = "lower"
    REACHED = "reached"
    HOLD = "hold"


@dataclass(frozen=True, slots=True)
class Go:
    to: str
    action: str = ""


@dataclass(frozen=True, slots=True)
class Ignore:
    reason: str


@dataclass(frozen=True, slots=True)
class Refuse:
    reason: str


Outcome = Go | Ignore | Refuse

OPERATOR_EVENTS = (Event.START, Event.PAUSE, Event.RESUME, Event.ABORT, Event.RESET, Event.MANUAL)
DEVICE_EVENTS = (
    Event.ACTUATORS_DONE,
    Event.SLIDE_AT_FRONT,
    Event.SLIDE_AT_BACK,
    Event.SLIDE_AT_TARGET,
    Event.HEADING_REACHED,
    Event.DISTANCE_REACHED,
    Event.TRACTION_LOST,
    Event.FIX,
)
SEQUENCE_EVENTS = (*DEVICE_EVENTS, Event.BEGIN_STEP, Event.CORRECT, Event.NEXT_CYCLE, Event.WAIT_FIX, Event.STEP_DONE,
                   Event.NEXT_STEP)

# ---------------------------------------------------------------------------------------------
# SUPERVISOR
# ---------------------------------------------------------------------------------------------
S = State
E = Event
_IN_ESTOP = Refuse("not allowed in ESTOP: reset first")
_IN_FAULT = Refuse("not allowed in FAULT: reset first")

SUPERVISOR: dict[tuple[State, Event], Outcome] = {
    # IDLE: nothing moves unless asked; manual moves are allowed here only.
    (S.IDLE, E.START): Go(S.RUNNING, "begin_mission"),
    (S.IDLE, E.PAUSE): Refuse("nothing to pause: no mission running"),
    (S.IDLE, E.RESUME): Refuse("nothing to resume: no mission paused"),
    (S.IDLE, E.ABORT): Refuse("nothing to abort: no mission running"),
    (S.IDLE, E.ESTOP): Go(S.ESTOP, "estop"),
    (S.IDLE, E.RESET): Refuse("nothing to reset: not in FAULT or ESTOP"),
    (S.IDLE, E.MANUAL): Go(S.IDLE, "manual"),
    (S.IDLE, E.STROKE_TIMEOUT): Go(S.FAULT, "safe_stop"),
    (S.IDLE, E.ACTUATOR_TIMEOUT): Go(S.FAULT, "safe_stop"),
    (S.IDLE, E.FAULT): Go(S.FAULT, "safe_stop"),
    (S.IDLE, E.MISSION_DONE): Ignore("no mission"),
    # RUNNING: device events drive the maneuver sequence.
    (S.RUNNING, E.START): Refuse("a mission is already running"),
    (S.RUNNING, E.PAUSE): Go(S.PAUSED, "halt"),
    (S.RUNNING, E.RESUME): Refuse("not paused"),
    (S.RUNNING, E.ABORT): Go(S.IDLE, "abort"),
    (S.RUNNING, E.ESTOP): Go(S.ESTOP, "estop"),
    (S.RUNNING, E.RESET): Refuse("nothing to reset: not in FAULT or ESTOP"),
    (S.RUNNING, E.MANUAL): Refuse("manual moves are allowed only in IDLE"),
    (S.RUNNING, E.STROKE_TIMEOUT): Go(S.FAULT, "safe_stop"),
    (S.RUNNING, E.ACTUATOR_TIMEOUT): Go(S.FAULT, "safe_stop"),
    (S.RUNNING, E.FAULT): Go(S.FAULT, "safe_stop"),
    (S.RUNNING, E.MISSION_DONE): Go(S.IDLE, "finish"),
    # PAUSED: everything held; resuming re-issues the current phase from the measured state.
    (S.PAUSED, E.START): Refuse("a mission is paused: resume or abort it first"),
    (S.PAUSED, E.PAUSE): Ignore("already paused"),
    (S.PAUSED, E.RESUME): Go(S.RUNNING, "resume"),
    (S.PAUSED, E.ABORT): Go(S.IDLE, "abort"),
    (S.PAUSED, E.ESTOP): Go(S.ESTOP, "estop"),
    (S.PAUSED, E.RESET): Refuse("nothing to reset: not in FAULT or ESTOP"),
    (S.PAUSED, E.MANUAL): Refuse("manual moves are allowed only in IDLE"),
    (S.PAUSED, E.STROKE_TIMEOUT): Ignore("timers are suspended while paused"),
    (S.PAUSED, E.ACTUATOR_TIMEOUT): Ignore("timers are suspended while paused"),
    (S.PAUSED, E.FAULT): Go(S.FAULT, "safe_stop"),
    (S.PAUSED, E.MISSION_DONE): Ignore("paused"),
    # FAULT: stopped and held until an explicit reset; further faults are recorded.
    (S.FAULT, E.START): _IN_FAULT,
    (S.FAULT, E.PAUSE): _IN_FAULT,
    (S.FAULT, E.RESUME): _IN_FAULT,
    (S.FAULT, E.ABORT): _IN_FAULT,
    (S.FAULT, E.ESTOP): Go(S.ESTOP, "estop"),
    (S.FAULT, E.RESET): Go(S.IDLE, "reset"),
    (S.FAULT, E.MANUAL): _IN_FAULT,
    (S.FAULT, E.STROKE_TIMEOUT): Ignore("already in FAULT"),
    (S.FAULT, E.ACTUATOR_TIMEOUT): Ignore("already in FAULT"),
    (S.FAULT, E.FAULT): Go(S.FAULT, "record_fault"),
    (S.FAULT, E.MISSION_DONE): Ignore("in FAULT"),
    # ESTOP: latched with its reason; only an explicit reset leaves it, and nothing resumes.
    (S.ESTOP, E.START): _IN_ESTOP,
    (S.ESTOP, E.PAUSE): _IN_ESTOP,
    (S.ESTOP, E.RESUME): _IN_ESTOP,
    (S.ESTOP, E.ABORT): _IN_ESTOP,
    (S.ESTOP, E.ESTOP): Go(S.ESTOP, "record_estop"),
    (S.ESTOP, E.RESET): Go(S.IDLE, "reset"),
    (S.ESTOP, E.MANUAL): _IN_ESTOP,
    (S.ESTOP, E.STROKE_TIMEOUT): Ignore("in ESTOP"),
    (S.ESTOP, E.ACTUATOR_TIMEOUT): Ignore("in ESTOP"),
    (S.ESTOP, E.FAULT): Go(S.ESTOP, "record_fault"),
    (S.ESTOP, E.MISSION_DONE): Ignore("in ESTOP"),
}
for _ev in SEQUENCE_EVENTS:
    SUPERVISOR[(S.IDLE, _ev)] = Ignore("no maneuver under way")
    SUPERVISOR[(S.RUNNING, _ev)] = Go(S.RUNNING, "sequence")
    SUPERVISOR[(S.PAUSED, _ev)] = Ignore("paused: the phase is re-issued on resume")
    SUPERVISOR[(S.FAULT, _ev)] = Ignore("in FAULT")
    SUPERVISOR[(S.ESTOP, _ev)] = Ignore("in ESTOP")

# ---------------------------------------------------------------------------------------------
# SEQUENCE (paper III-C). Straight: tool down, slide to the front, both spikes in, slide to the
# back, spikes out, slide to the front. Turn left: left spike out and right spike active for the
# contraction, swap at the back, expansion (mirror for right). See ``idrive.control.cycle`` for the modes.
# ---------------------------------------------------------------------------------------------
P = Phase
SEQUENCE: dict[tuple[Phase, Event], Outcome] = {
    (P.NONE, E.BEGIN_STEP): Go(P.PREPARE, "prepare"),
    (P.PREPARE, E.ACTUATORS_DONE): Go(P.TO_FRONT, "to_front"),
    (P.TO_FRONT, E.SLIDE_AT_FRONT): Go(P.SET_CONTRACT, "set_contract"),
    (P.SET_CONTRACT, E.ACTUATORS_DONE): Go(P.CONTRACTING, "contract"),
    (P.CONTRACTING, E.SLIDE_AT_BACK): Go(P.SET_EXPAND, "set_expand"),
    (P.CONTRACTING, E.SLIDE_AT_TARGET): Go(P.SET_EXPAND, "set_expand"),
    (P.CONTRACTING, E.HEADING_REACHED): Go(P.STEP_END, "end_step"),
    (P.CONTRACTING, E.DISTANCE_REACHED): Go(P.STEP_END, "end_step"),
    (P.EXPANDING, E.DISTANCE_REACHED): Go(P.STEP_END, "end_step"),  # reversing: gripping spikes push back
    (P.SET_CONTRACT, E.DISTANCE_REACHED): Go(P.STEP_END, "end_step"),  # already there
    # row following: straight contraction, one spike lifted, the rest of the stroke on the other
    (P.CONTRACTING, E.CORRECT): Go(P.SET_CORRECT, "set_correct"),
    (P.SET_CORRECT, E.ACTUATORS_DONE): Go(P.CORRECTING, "correct"),
    (P.CORRECTING, E.SLIDE_AT_BACK): Go(P.SET_EXPAND, "set_expand"),
    (P.CORRECTING, E.SLIDE_AT_TARGET): Go(P.SET_EXPAND, "set_expand"),
    # spike tear-out (failsafe spike_tearout): spikes out, into fresh soil, the stroke on, shortened
    (P.CONTRACTING, E.TRACTION_LOST): Go(P.REGRIP, "regrip"),
    (P.REGRIP, E.ACTUATORS_DONE): Go(P.SET_REGRIP, "set_regrip"),
    (P.SET_REGRIP, E.ACTUATORS_DONE): Go(P.CONTRACTING, "recontract"),
    (P.SET_EXPAND, E.ACTUATORS_DONE): Go(P.EXPANDING, "expand"),
    (P.EXPANDING, E.SLIDE_AT_FRONT): Go(P.CYCLE_END, "end_cycle"),
    (P.EXPANDING, E.HEADING_REACHED): Go(P.STEP_END, "end_step"),
    (P.CYCLE_END, E.NEXT_CYCLE): Go(P.SET_CONTRACT, "set_contract"),
    (P.CYCLE_END, E.STEP_DONE): Go(P.STEP_END, "end_step"),
    # a row's end is decided on a fresh fix: standing, the robot waits for one (a dropout)
    (P.CYCLE_END, E.WAIT_FIX): Go(P.AWAIT_FIX, "await_fix"),
    (P.AWAIT_FIX, E.FIX): Go(P.AWAIT_FIX, "await_fix"),
    (P.AWAIT_FIX, E.NEXT_CYCLE): Go(P.SET_CONTRACT, "set_contract"),
    (P.AWAIT_FIX, E.STEP_DONE): Go(P.STEP_END, "end_step"),
    # a headland advance stopped on a dead-reckoned estimate (a dropout): where the next row's line is,
    # is decided on a fresh fix too; then the advance is planned again (done, or on, or back)
    (P.STEP_END, E.WAIT_FIX): Go(P.AWAIT_FIX, "await_fix"),
    (P.STEP_END, E.NEXT_STEP): Go(P.PREPARE, "prepare"),
}
for _ph, _ev in product(Phase, SEQUENCE_EVENTS):
    SEQUENCE.setdefault((_ph, _ev), Ignore(f"{_ev.value} has no effect in phase {_ph.value}"))

# ---------------------------------------------------------------------------------------------
# SLIDE: a stroke towards the end the slide is already at is refused.
# ---------------------------------------------------------------------------------------------
L = SlideState
LE = SlideEvent
SLIDE: dict[tuple[SlideState, SlideEvent], Outcome] = {}
for _st in SlideState:
    SLIDE[(_st, LE.REACHED_FRONT)] = Go(L.AT_FRONT)
    SLIDE[(_st, LE.REACHED_BACK)] = Go(L.AT_BACK)
    SLIDE[(_st, LE.REACHED_TARGET)] = Go(L.MID)
    SLIDE[(_st, LE.STOP)] = Go(_st) if _st in (L.AT_FRONT, L.AT_BACK, L.MID, L.UNKNOWN) else Go(L.MID)
    SLIDE[(_st, LE.CONTRACT)] = Go(L.CONTRACTING, "contract")
    SLIDE[(_st, LE.EXPAND)] = Go(L.EXPANDING, "expand")
    SLIDE[(_st, LE.MOVE)] = Go(L.MOVING, "move")
SLIDE[(L.AT_BACK, LE.CONTRACT)] = Refuse("the slide is already at the back: cannot contract")
SLIDE[(L.AT_FRONT, LE.EXPAND)] = Refuse("the slide is already at the front: cannot expand")
SLIDE[(L.CONTRACTING, LE.EXPAND)] = Refuse("the slide is contracting: stop it first")
SLIDE[(L.EXPANDING, LE.CONTRACT)] = Refuse("the slide is expanding: stop it first")
SLIDE[(L.CONTRACTING, LE.CONTRACT)] = Refuse("the slide is already contracting")
SLIDE[(L.EXPANDING, LE.EXPAND)] = Refuse("the slide is already expanding")
SLIDE[(L.UNKNOWN, LE.CONTRACT)] = Refuse("slide position unknown: no telemetry yet")
SLIDE[(L.UNKNOWN, LE.EXPAND)] = Refuse("slide position unknown: no telemetry yet")
SLIDE[(L.UNKNOWN, LE.MOVE)] = Refuse("slide position unknown: no telemetry yet")

# ---------------------------------------------------------------------------------------------
# SPIKE: retracted <-> passive <-> active, and retracted <-> active through passive.
# ---------------------------------------------------------------------------------------------
K = SpikeState
KE = SpikeEvent
_SPIKE_SET = {KE.SET_RETRACTED: K.RETRACTED, KE.SET_PASSIVE: K.PASSIVE, KE.SET_ACTIVE: K.ACTIVE}
SPIKE: dict[tuple[SpikeState, SpikeEvent], Outcome] = {}
# a commanded mode (its value, as in hal.messages.SpikeMode) -> the spike table's event
SPIKE_EVENT_FOR: dict[str, SpikeEvent] = {K.RETRACTED.value: KE.SET_RETRACTED, K.PASSIVE.value: KE.SET_PASSIVE,
                                          K.ACTIVE.value: KE.SET_ACTIVE}
for _sp in SpikeState:
    for _sev, _mode in _SPIKE_SET.items():
        SPIKE[(_sp, _sev)] = Ignore(f"already {_mode.value}") if _sp == _mode else Go(K.MOVING, "move")
    SPIKE[(_sp, KE.REACHED)] = Go("target") if _sp == K.MOVING else Ignore("not moving")
    SPIKE[(_sp, KE.HOLD)] = Go(K.UNKNOWN, "hold") if _sp == K.MOVING else Ignore("not moving")

# ---------------------------------------------------------------------------------------------
# TOOL
# ---------------------------------------------------------------------------------------------
T = ToolState
TE = ToolEvent
TOOL: dict[tuple[ToolState, ToolEvent], Outcome] = {}
# a commanded tool mode (hal.messages.ToolMode's value) -> the tool table's event
TOOL_EVENT_FOR: dict[str, ToolEvent] = {T.RAISED.value: TE.RAISE, T.LOWERED.value: TE.LOWER}
for _tl in ToolState:
    TOOL[(_tl, TE.RAISE)] = Ignore("already raised") if _tl == T.RAISED else Go(T.MOVING, "move")
    TOOL[(_tl, TE.LOWER)] = Ignore("already lowered") if _tl == T.LOWERED else Go(T.MOVING, "move")
    TOOL[(_tl, TE.REACHED)] = Go("target") if _tl == T.MOVING else Ignore("not moving")
    TOOL[(_tl, TE.HOLD)] = Go(T.UNKNOWN, "hold") if _tl == T.MOVING else Ignore("not moving")

TABLES: dict[str, tuple[dict[Any, Outcome], type[StrEnum], tuple[Any, ...]]] = {
    "supervisor": (SUPERVISOR, State, tuple(Event)),
    "sequence": (SEQUENCE, Phase, SEQUENCE_EVENTS),
    "slide": (SLIDE, SlideState, tuple(SlideEvent)),
    "spike": (SPIKE, SpikeState, tuple(SpikeEvent)),
    "tool": (TOOL, ToolState, tuple(ToolEvent)),
}

# Supervisor events that are not part of the product above and never reach SUPERVISOR directly.
SUPERVISOR_ONLY_INTERNAL = (E.MISSION_DONE,)
