"""What the recorder needs beyond the bus's own topics: the FSM's inputs and the log events.

- ``tap_machine``: every top-level call into the pure ``Machine`` (``handle``, ``actuator_reached``,
  ``slide_arrived``) goes on ``/fsm/input`` as an ``FsmInput`` before it runs. With the sensor
  messages recorded before what they cause, that is everything ``idrive log replay`` needs to feed
  a fresh Machine and compare its decisions with the recorded ``/fsm/transition`` ones.
- ``install_log_tap``: a structlog processor (and a stdlib handler for third-party loggers) that
  publishes each event as a ``LogRecord`` on ``/log``; the recorder writes it as ``foxglove.Log``.
  Only events logged on the bus's own thread are published (the bus is not thread-safe), unless
  the publisher given may be called from any thread (``any_thread``).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass
from typing import Any

import structlog

from idrive.control.records import TOPIC_LOG, LogRecord

TOPIC_FSM_INPUT = "/fsm/input"
TAPPED_CALLS = ("handle", "actuator_reached", "slide_arrived")


@dataclass(frozen=True, slots=True)
class FsmInput:
    """One call into the state machine: ``call`` is the method, ``arg`` its first argument (the
    event, the actuator or where the slide arrived), ``payload`` the keyword arguments as JSON."""

    t: float
    call: str
    arg: str
    payload: str = "{}"


def _jsonable(v: Any) -> Any:
    if hasattr(v, "model_dump"):
        return v.model_dump(mode="json")
    if isinstance(v, str | int | float | bool) or v is None:
        return v
    return str(v)


def tap_machine(machine: Any, publish: Callable[[str, Any], None]) -> None:
    """Wrap the machine's entry points (on this instance only) to publish their inputs."""
    depth = [0]
    for name in TAPPED_CALLS:
        original = getattr(machine, name)

        def wrapper(arg: Any, t: float = 0.0, *, _orig: Any = original, _name: str = name, **payload: Any) -> Any:
            if depth[0] == 0:
                value = getattr(arg, "value", arg)
                publish(TOPIC_FSM_INPUT, FsmInput(t, _name, str(value),
                                                  json.dumps({k: _jsonable(v) for k, v in payload.items()})))
            depth[0] += 1
            try:
                return _orig(arg, t, **payload)
            finally:
                depth[0] -= 1

        setattr(machine, name, wrapper)


class _LogTap:
    """structlog processor: publish, then pass the event on unchanged."""

    def __init__(self, publish: Callable[[str, Any], None], now: Callable[[], float], any_thread: bool = False) -> None:
        self.publish = publish
        self.now = now
        self.thread = threading.get_ident()
        self.any_thread = any_thread
        self.enabled = True

    def here(self) -> bool:
        return self.any_thread or threading.get_ident() == self.thread

    def __call__(self, logger: Any, method: str, event_dict: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
        if self.enabled and self.here():
            fields = {k: str(v) for k, v in event_dict.items() if k not in ("event", "level", "timestamp")}
            name = getattr(logger, "name", None)
            if name and "logger" not in fields:
                fields["logger"] = str(name)
            level = str(event_dict.get("level", method))
            self.publish(TOPIC_LOG, LogRecord(self.now(), level, str(event_dict.get("event", "")), fields))
        return event_dict


class _Handler(logging.Handler):
    def __init__(self, tap: _LogTap) -> None:
        super().__init__(logging.WARNING)
        self.tap = tap

    def emit(self, record: logging.LogRecord) -> None:
        if not self.tap.enabled or not self.tap.here():
            return
        self.tap.publish(TOPIC_LOG, LogRecord(self.tap.now(), record.levelname.lower(), record.getMessage(), {
            "logger": record.name, "file": record.pathname, "line": str(record.lineno)}))


def install_log_tap(publish: Callable[[str, Any], None], now: Callable[[], float],
                    any_thread: bool = False) -> Callable[[], None]:
    """Insert the tap before structlog's renderer and on the root stdlib logger; returns the undo."""
    tap = _LogTap(publish, now, any_thread)
    old = list(structlog.get_config()["processors"])
    new = [*old[:-1], tap, old[-1]] if old else [tap]
    structlog.configure(processors=new)
    handler = _Handler(tap)
    logging.getLogger().addHandler(handler)

    def undo() -> None:
        tap.enabled = False
        current = structlog.get_config()["processors"]
        structlog.configure(processors=[p for p in current if p is not tap])
        logging.getLogger().removeHandler(handler)

    return undo
