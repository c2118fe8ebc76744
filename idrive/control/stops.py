"""Why the robot stands: the cause of the pause in force and of the last stop, for ``status``.

A pause by a lease that ran out or by the recorder going down leaves no reason on the machine
(``reasons`` are FAULT's and ESTOP's) and no failsafe level once the condition is gone, so ``status``
said PAUSED with ``reasons: []`` and ``failsafe: none``, and the cause was only in the journal. Here
every stop the machine makes is kept with its cause as the supervisor applies it:

- ``pause``: the pause in force (None once resumed or ended);
- ``last_stop``: the last time motion stopped (a pause, the mission done or aborted, a fault, an
  e-stop; an e-stop from IDLE too), kept through a reset until the next mission starts.

The cause is the failsafe rule's name when the failsafe acted (``recorder_down``, ``pose_uncertain``),
the one the caller names (``lease_expired``), or else what the event says (``operator``, ``estop``,
``aborted``, ``done``...).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from idrive.control._state import Event, State

_BY_EVENT = {Event.ESTOP.value: "estop", Event.ABORT.value: "aborted", Event.MISSION_DONE.value: "done",
             Event.STROKE_TIMEOUT.value: "stroke_timeout", Event.ACTUATOR_TIMEOUT.value: "actuator_not_reached",
             Event.FAULT.value: "fault"}
_MOVING = (State.RUNNING.value, State.PAUSED.value)
_LATCHED = (State.FAULT.value, State.ESTOP.value)


def cause_of(event: str, source: str, named: str = "") -> str:
    """The cause of a stop: the one named, else what its event and source tell."""
    if named:
        return named
    if event == Event.PAUSE.value:
        return "operator" if source.startswith("rpc:") or source in ("", "operator") else source
    return _BY_EVENT.get(event, event)


class StopLog:
    """The pause in force and the last stop, each ``{state, cause, reason, source, at, step, cycle}``."""

    def __init__(self) -> None:
        self.pause: dict[str, Any] | None = None
        self.last_stop: dict[str, Any] | None = None

    def observe(self, transitions: Iterable[Any], source: str, cause: str = "") -> None:
        """The supervisor's transitions as it applies them; ``cause`` the one its caller named."""
        for tr in transitions:
            if tr.table != "supervisor" or tr.from_state == tr.to_state:
                continue
            if tr.to_state == State.RUNNING.value:
                self.pause = None
                if tr.event == Event.START.value:
                    self.last_stop = None  # a new mission: the old stop is history (the journal keeps it)
                continue
            if tr.from_state not in _MOVING and tr.to_state not in _LATCHED:
                continue  # a reset or a manual move: not a stop
            entry = {"state": str(tr.to_state), "cause": cause_of(tr.event, source, cause), "reason": tr.reason or "",
                     "source": source, "at": round(tr.t, 3), "step": tr.step, "cycle": tr.cycle}
            self.last_stop = entry
            self.pause = entry if tr.to_state == State.PAUSED.value else None

    def snapshot(self) -> dict[str, Any]:
        """For ``status``: copies, so a reply never changes under its reader."""
        return {"pause_cause": dict(self.pause) if self.pause else None,
                "last_stop": dict(self.last_stop) if self.last_stop else None}
