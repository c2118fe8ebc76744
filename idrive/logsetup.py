"""Logging for every long-running process of the project: structlog JSON lines, one per event.

The daemon, the fleet coordinator and the simulated robots all log the same way, so this sits on the
shared ground rather than in any one wing. When stdout is the journal (``$JOURNAL_STREAM``), each line
gets the ``<N>`` syslog-level prefix, which journald turns into PRIORITY and ``journalctl -p warning``
filters on.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, MutableMapping
from typing import Any, TextIO

import structlog

SYSLOG_LEVEL = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "warn": 4, "info": 6, "debug": 7}


class SyslogPrefix:
    """Wraps a renderer: ``<N>`` in front of each line, which journald turns into PRIORITY."""

    def __init__(self, renderer: Callable[..., Any]) -> None:
        self.renderer = renderer

    def __call__(self, logger: Any, name: str, event: MutableMapping[str, Any]) -> str:
        level = SYSLOG_LEVEL.get(str(event.get("level", name)), 6)
        return f"<{level}>{self.renderer(logger, name, event)}"


def configure_logging(stream: TextIO | None = None, level: int = logging.INFO, journal: bool | None = None) -> None:
    """structlog JSON lines; the syslog prefix when stdout is connected to the journal."""
    if journal is None:
        journal = bool(os.environ.get("JOURNAL_STREAM"))
    renderer: Any = structlog.processors.JSONRenderer(sort_keys=False)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.dict_tracebacks,
            SyslogPrefix(renderer) if journal else renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(level),
        logger_factory=structlog.PrintLoggerFactory(stream or sys.stdout),
        cache_logger_on_first_use=False,
    )
