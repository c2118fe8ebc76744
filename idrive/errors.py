"""Errors meant for a person: what was wrong, and where."""

from __future__ import annotations

import tomllib
from enum import IntEnum
from pathlib import Path
from typing import Any

from pydantic import ValidationError


class InputError(Exception):
    """Bad input (config, mission, request). ``errors`` are lines of ``path: message``."""

    def __init__(self, source: str, errors: list[str]) -> None:
        self.source = source
        self.errors = errors
        super().__init__(f"{source}: " + "; ".join(errors))

    def report(self) -> str:
        return "\n".join(f"{self.source}: {e}" for e in self.errors)


def format_validation_error(exc: ValidationError, prefix: str = "") -> list[str]:
    """pydantic's errors as ``dotted.path: message (got value)`` lines."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in (*([prefix] if prefix else []), *err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = "" if err["type"] in ("missing", "model_type") or isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"{loc or '<top>'}: {msg}{shown}")
    return lines


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict, or an ``InputError`` that says why not (missing, unreadable, syntax)."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(str(path), ["file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), [f"cannot read: {exc}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), [f"not valid TOML: {exc}"]) from None


class Exit(IntEnum):
    """Every command's exit codes: one meaning each, the same in every verb (listed in ``--help`` and the README)."""

    OK = 0
    FAILED = 1  # a device or the daemon reported an error (an RPC error reply, a device that would not open)
    USAGE = 2  # bad input or usage: an argument, a config, a mission or a file that is not what it should be
    MISSION = 3  # the mission ended in FAULT or ESTOP
    CHECK = 4  # a check found a problem (log check, replay differences, config check --strict)
    UNREACHABLE = 5  # the daemon cannot be reached (no socket, refused, no reply)
    PARTIAL = 6  # the input was read only in part (a damaged recording): the result covers what was readable
    INTERNAL = 70  # a bug: an unexpected exception (EX_SOFTWARE)
