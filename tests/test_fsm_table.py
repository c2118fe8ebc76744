"""The state tables: total, and each safety rule holds (no motion in ESTOP, which every state accepts and
only a reset clears; no way from FAULT or ESTOP straight to RUNNING; no stroke towards the end the slide is at)."""

from __future__ import annotations

from itertools import product

import pytest

from hal.config import RobotGeometry
from hal.messages import SpikeMode, ToolMode
from idrive.control._state import (
    SEQUENCE_EVENTS,
    SLIDE,
    SUPERVISOR,
    TABLES,
    Event,
    Go,
    Ignore,
    Phase,
    Refuse,
    SlideEvent,
    SlideState,
    State,
)
from idrive.control.commands import HoldActuators, SetSpike, SetTool, SlideEstop, SlideHalt, SlideRelease, SlideTo
from idrive.control.fsm import Machine
from idrive.control.mission import Mission, StraightStep, TurnStep

MOTION_EVENTS = (Event.START, Event.RESUME, Event.MANUAL)


@pytest.mark.parametrize("name", list(TABLES))
def test_every_pair_is_decided(name: str) -> None:
    table, states, events = TABLES[name]
    for st, ev in product(states, events):
        assert (st, ev) in table, f"{name}: ({st}, {ev}) is neither a transition nor marked"
        assert isinstance(table[(st, ev)], Go | Ignore | Refuse)


def test_supervisor_table_covers_every_event() -> None:
    assert {ev for (_, ev) in SUPERVISOR} == set(Event)


@pytest.mark.parametrize("ev", MOTION_EVENTS)
def test_no_motion_in_estop(ev: Event) -> None:
    outcome = SUPERVISOR[(State.ESTOP, ev)]
    assert isinstance(outcome, Refuse)
    assert "ESTOP" in outcome.reason


@pytest.mark.parametrize("st", list(State))
def test_estop_accepted_everywhere(st: State) -> None:
    outcome = SUPERVISOR[(st, Event.ESTOP)]
    assert isinstance(outcome, Go) and outcome.to == State.ESTOP


def test_estop_clears_only_on_reset() -> None:
    leaving = [ev for ev in Event if isinstance(o := SUPERVISOR[(State.ESTOP, ev)], Go) and o.to != State.ESTOP]
    assert leaving == [Event.RESET]


def test_fault_cannot_reach_running_directly() -> None:
    assert all(not (isinstance(o, Go) and o.to == State.RUNNING) for (s, _), o in SUPERVISOR.items()
               if s in (State.FAULT, State.ESTOP))


def test_stroke_towards_current_end_refused() -> None:
    assert isinstance(SLIDE[(SlideState.AT_BACK, SlideEvent.CONTRACT)], Refuse)
    assert isinstance(SLIDE[(SlideState.AT_FRONT, SlideEvent.EXPAND)], Refuse)
    assert isinstance(SLIDE[(SlideState.AT_FRONT, SlideEvent.CONTRACT)], Go)
    assert isinstance(SLIDE[(SlideState.AT_BACK, SlideEvent.EXPAND)], Go)


def test_sequence_events_ignored_outside_running() -> None:
    for st in (State.IDLE, State.PAUSED, State.FAULT, State.ESTOP):
        for ev in SEQUENCE_EVENTS:
            assert isinstance(SUPERVISOR[(st, ev)], Ignore)


# ---- the machine, driven by hand ------------------------------------------------------------------

def machine(at: float = 1.12) -> Machine:
    m = Machine(RobotGeometry())
    m.observe_slide(at)
    for side in ("left", "right"):
        m.observe_actuator(side, "retracted")
    m.observe_actuator("tool", "raised")
    m.observe_heading(0.0)
    return m


def straight(cycles: int = 1) -> Mission:
    return Mission(name="t", steps=[StraightStep(maneuver="straight", cycles=cycles)])


def test_straight_cycle_follows_the_paper() -> None:
    """Tool down, slide at the front, both spikes in, slide back, spikes out, slide to the front."""
    m = machine()
    r = m.handle(Event.START, mission=straight())
    assert r.ok and r.commands == [SetTool(ToolMode.LOWERED)]
    r = m.actuator_reached("tool")
    # already at the front: straight on to both spikes in
    assert r.commands == [SetSpike("left", SpikeMode.ACTIVE), SetSpike("right", SpikeMode.ACTIVE)]
    assert m.phase is Phase.SET_CONTRACT
    m.actuator_reached("left")
    r = m.actuator_reached("right")
    assert len(r.commands) == 1 and isinstance(r.commands[0], SlideTo)
    assert r.commands[0].stroke == "contraction" and r.commands[0].target_m == pytest.approx(0.005)
    r = m.slide_arrived("back")
    assert r.commands == [SetSpike("left", SpikeMode.RETRACTED), SetSpike("right", SpikeMode.RETRACTED)]
    m.actuator_reached("left")
    r = m.actuator_reached("right")
    assert r.commands[0].stroke == "expansion" and r.commands[0].target_m == pytest.approx(1.115)
    r = m.slide_arrived("front")
    assert m.state is State.IDLE and m.mission is None and m.phase is Phase.NONE
    assert [t.to_state for t in r.transitions if t.table == "supervisor"][-1] == "IDLE"


def test_turn_left_swaps_spikes() -> None:
    """Turn left: right spike active and left out for the contraction, swapped for the expansion."""
    m = machine()
    r = m.handle(Event.START, mission=Mission(steps=[TurnStep(maneuver="turn", direction="left", cycles=1)]))
    # tool already raised and spikes out: straight to the contraction's modes
    assert m.phase is Phase.SET_CONTRACT and r.commands == [SetSpike("right", SpikeMode.ACTIVE)]
    r = m.actuator_reached("right")
    assert r.commands[0].stroke == "contraction" and r.commands[0].turn_sign == 1
    r = m.slide_arrived("back")
    assert r.commands == [SetSpike("left", SpikeMode.ACTIVE), SetSpike("right", SpikeMode.RETRACTED)]


def test_estop_latches_and_nothing_resumes_after_reset() -> None:
    m = machine()
    m.handle(Event.START, mission=straight(3))
    m.actuator_reached("tool")
    r = m.handle(Event.ESTOP, reason="operator pressed stop")
    assert m.state is State.ESTOP and m.reasons == ["operator pressed stop"]
    assert r.commands[0] == SlideEstop("operator pressed stop") and HoldActuators() in r.commands
    for ev in (Event.START, Event.RESUME, Event.MANUAL, Event.PAUSE, Event.ABORT):
        res = m.handle(ev, mission=straight(1), what="stroke", kind="contraction")
        assert res.refused is not None and "ESTOP" in res.refused and not res.commands
    # device events do nothing in ESTOP
    assert m.slide_arrived("back").commands == []
    r = m.handle(Event.RESET)
    assert m.state is State.IDLE and m.mission is None and r.commands == [SlideRelease(), SlideHalt()]
    assert not any(isinstance(c, SlideTo | SetSpike | SetTool) for c in r.commands)


def _contracting(cycles: int = 2) -> tuple[Machine, SlideTo]:
    m = machine()
    m.handle(Event.START, mission=straight(cycles))
    m.actuator_reached("tool")
    m.actuator_reached("left")
    stroke = m.actuator_reached("right").commands[0]
    assert isinstance(stroke, SlideTo) and m.phase is Phase.CONTRACTING
    return m, stroke


def test_pause_holds_and_resume_reissues_the_stroke() -> None:
    m, stroke = _contracting()
    r = m.handle(Event.PAUSE)
    assert m.state is State.PAUSED and SlideHalt() in r.commands and HoldActuators() in r.commands
    assert m.handle(Event.ACTUATORS_DONE).commands == []  # device events wait while paused
    r = m.handle(Event.RESUME)
    assert m.state is State.RUNNING and r.commands == [stroke]


def test_resume_after_the_stroke_ended_while_stopping_goes_on() -> None:
    m, _ = _contracting()
    m.handle(Event.PAUSE)
    m.slide_arrived("back")  # the slide coasted onto its target while stopping
    r = m.handle(Event.RESUME)
    assert m.phase is Phase.SET_EXPAND
    assert r.commands == [SetSpike("left", SpikeMode.RETRACTED), SetSpike("right", SpikeMode.RETRACTED)]


def test_manual_stroke_towards_the_end_it_is_at_is_refused() -> None:
    m = machine(at=0.0)  # slide at the back
    r = m.handle(Event.MANUAL, what="stroke", kind="contraction")
    assert r.refused == "the slide is already at the back: cannot contract" and not r.commands
    r = m.handle(Event.MANUAL, what="stroke", kind="expansion")
    assert r.ok and isinstance(r.commands[0], SlideTo)


def test_manual_moves_refused_while_running() -> None:
    m = machine()
    m.handle(Event.START, mission=straight())
    r = m.handle(Event.MANUAL, what="slide", target_m=0.5)
    assert r.refused == "manual moves are allowed only in IDLE"


def test_start_refused_without_telemetry() -> None:
    m = Machine(RobotGeometry())
    r = m.handle(Event.START, mission=straight())
    assert r.refused is not None and "telemetry" in r.refused and m.state is State.IDLE


def test_heading_turn_ends_when_reached() -> None:
    m = machine()
    m.handle(Event.START, mission=Mission(steps=[TurnStep(maneuver="turn", direction="right", heading_deg=90)]))
    assert m.heading_target == pytest.approx(-90.0)
    [m.actuator_reached(s) for s in list(m.pending)]  # tool already raised: spikes
    [m.actuator_reached(s) for s in list(m.pending)]
    assert m.phase is Phase.CONTRACTING
    m.observe_heading(-91.0)
    r = m.handle(Event.HEADING_REACHED)
    assert m.state is State.IDLE and SlideHalt() in r.commands


def test_heading_not_reached_faults_after_max_cycles() -> None:
    m = machine()
    m.limits = type(m.limits)(max_heading_cycles=1)
    m.handle(Event.START, mission=Mission(steps=[TurnStep(maneuver="turn", direction="left", heading_deg=90)]))
    for _ in range(2):
        [m.actuator_reached(s) for s in list(m.pending)]
    m.slide_arrived("back")
    [m.actuator_reached(s) for s in list(m.pending)]
    m.slide_arrived("front")
    assert m.state is State.FAULT and "heading not reached" in m.reasons[0]
