"""The run's story for the journal: the machine's decisions as structlog events with their fields.

The supervisor hands every ``Result`` it applies to ``Journal.apply``; the journal reads the
supervisor table's transitions (and the step counter they carry) and logs, once each:

- ``mission_started`` / ``mission_ended`` (INFO): name, steps, source; the outcome (done, aborted,
  fault, estop), the final state, the duration;
- ``step_started`` / ``step_ended`` (INFO): the step's index and its mission-file fields; the outcome
  and duration;
- ``state_changed`` (INFO): from, to, the event that did it (``trigger``), its source and reason;
- ``estop`` (WARNING: it must stand out in ``journalctl -p warning``): reason, source, the state it
  stopped; repeats while latched are counted by the machine, not logged again;
- ``reset`` (INFO): from which state, by whom;
- ``fault`` (WARNING for a warning or a pause, ERROR for a safe stop or an e-stop): cause, device,
  reason, action, and its detection bound; ``fault_cleared`` (INFO) when a condition has gone.

Only structlog: the daemon renders it as JSON lines for journald, and the recorder's tap
(``idrive.recording.tap``) puts each event on ``/log``; nothing here knows either of them.
"""

from __future__ import annotations

from typing import Any

import structlog

from idrive.control._state import Event, State
from idrive.control.sequence import Result

log = structlog.get_logger("idrive.journal")

ENDED = (State.IDLE, State.FAULT, State.ESTOP)
ERROR_ACTIONS = ("safe_stop", "estop")


def _outcome(event: str, to_state: str) -> str:
    if event == Event.MISSION_DONE.value:
        return "done"
    if event == Event.ABORT.value:
        return "aborted"
    if to_state == State.ESTOP.value:
        return "estop"
    if to_state == State.FAULT.value:
        return "fault"
    return to_state.lower()


def _step_fields(step: Any) -> dict[str, Any]:
    if not hasattr(step, "model_dump"):
        return {}
    return {k: (v.value if hasattr(v, "value") else v) for k, v in step.model_dump(exclude_none=True).items()}


class _Guarded:
    """The logger, but a log line that cannot be written (a closed or full stream, a broken renderer)
    is dropped and counted: the journal runs inside the supervisor's dispatch, and telling the story
    must never stop the robot from being stopped."""

    def __init__(self, logger: Any) -> None:
        self.logger = logger
        self.failed = 0

    def __getattr__(self, level: str) -> Any:
        method = getattr(self.logger, level)

        def emit(event: str, **fields: Any) -> None:
            try:
                method(event, **fields)
            except Exception:
                self.failed += 1

        return emit


class Journal:
    """What the journal has said so far of the running mission (pure bookkeeping over structlog)."""

    def __init__(self, logger: Any = None) -> None:
        self.log = _Guarded(logger or log)
        self.mission: Any = None
        self.mission_t0 = 0.0
        self.step = -1
        self.step_t0 = 0.0

    def apply(self, result: Result, fsm: Any, source: str) -> None:
        """Log what ``result`` changed. ``fsm`` is the machine after it decided; ``source`` who asked."""
        for tr in result.transitions:
            if tr.table != "supervisor":
                self._step_seen(tr.step, tr.t)
                continue
            moved = tr.from_state != tr.to_state
            if moved:
                self.log.info("state_changed", from_state=tr.from_state, to_state=tr.to_state, trigger=tr.event,
                              source=source, reason=tr.reason, step=tr.step, cycle=tr.cycle)
            if tr.event == Event.ESTOP.value and moved:
                self.log.warning("estop", reason=tr.reason or "e-stop", source=source, from_state=tr.from_state,
                                 step=tr.step, cycle=tr.cycle)
            elif tr.event == Event.RESET.value and moved:
                self.log.info("reset", from_state=tr.from_state, to_state=tr.to_state, source=source)
            if tr.event == Event.START.value and moved and tr.to_state == State.RUNNING.value:
                self.mission, self.mission_t0 = fsm.mission, tr.t
                m = self.mission
                self.log.info("mission_started", mission=getattr(m, "name", "?"),
                              steps=len(getattr(m, "steps", ())), field=getattr(m, "field", None) is not None,
                              source=source)
            elif moved and self.mission is not None and State(tr.to_state) in ENDED:
                self._mission_ended(tr.event, tr.to_state, tr.t, tr.reason)
            else:
                self._step_seen(tr.step, tr.t)

    def _step_seen(self, index: int, t: float) -> None:
        m = self.mission
        if m is None or index == self.step or not 0 <= index < len(m.steps):
            return
        if self.step >= 0:
            self._step_ended("done", t)
        self.step, self.step_t0 = index, t
        self.log.info("step_started", mission=m.name, **{"step": index, **_step_fields(m.steps[index])})

    def _step_ended(self, outcome: str, t: float) -> None:
        m = self.mission
        maneuver = getattr(m.steps[self.step], "maneuver", "?") if m is not None else "?"
        self.log.info("step_ended", mission=getattr(m, "name", "?"), step=self.step, maneuver=maneuver,
                      outcome=outcome, duration_s=round(t - self.step_t0, 3))
        self.step = -1

    def _mission_ended(self, event: str, to_state: str, t: float, reason: str) -> None:
        outcome = _outcome(event, to_state)
        if self.step >= 0:
            self._step_ended(outcome, t)
        m = self.mission
        self.log.info("mission_ended", mission=getattr(m, "name", "?"), outcome=outcome, state=to_state,
                      reason=reason, duration_s=round(t - self.mission_t0, 3))
        self.mission = None

    def fault(self, cause: str, device: str, reason: str, action: str, state: str, bound_s: float,
              **values: Any) -> None:
        """A fault's onset (a failsafe decision, or a fault the machine itself raised)."""
        level = "error" if action in ERROR_ACTIONS else "warning"
        getattr(self.log, level)("fault", cause=cause, device=device, reason=reason, action=action, state=state,
                                 bound_s=bound_s, **values)

    def fault_cleared(self, cause: str, device: str, reason: str, action: str) -> None:
        self.log.info("fault_cleared", cause=cause, device=device, reason=reason, action=action)
