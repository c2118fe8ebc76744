"""Errors meant for a person: what was wrong, and where."""

from __future__ import annotations

import tomllib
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
