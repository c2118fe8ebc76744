"""Errors meant for a person: what was wrong, and where."""

from __future__ import annotations

import tomllib
from enum import IntEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # only a type here: a command that validates nothing need not load pydantic
    from pydantic import ValidationError


class InputError(Exception):
    """Bad input (config, mission, request). ``errors`` are lines of ``path: message``."""

    def __init__(self, source: str, errors: list[str]) -> None:
        self.source = source
        self.errors = errors
        super().__init__(f"{source}: " + "; ".join(errors))

    def report(self) -> str:
        return "\n".join(f"{self.source}: {e}" for e in self.errors)


def _short(value: Any, limit: int = 80) -> str:
    """The repr of a bad value, cut short: a hostile file's 1 MB string is not worth printing."""
    text = repr(value) if not isinstance(value, list | tuple) or len(value) <= 16 else f"<{len(value)} items>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


SECRET_FIELDS = frozenset({"token"})  # fields whose bad value an error message must not repeat


def format_validation_error(exc: ValidationError, prefix: str = "") -> list[str]:
    """pydantic's errors as ``dotted.path: message (got value)`` lines."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in (*([prefix] if prefix else []), *err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = "" if err["type"] in ("missing", "model_type") or isinstance(got, dict) else f" (got {_short(got)})"
        if err["loc"] and err["loc"][-1] in SECRET_FIELDS:
            shown = " (value not shown)"  # a secret is not echoed to a terminal or the journal
        if not loc and err["type"] == "value_error":
            lines.append(msg)  # a check across sections: its message names the fields
        else:
            lines.append(f"{loc or '<top>'}: {msg}{shown}")
    return lines


#: Deepest nesting of tables and arrays a config or mission may have. The deepest real one is
#: ``devices.spike_left.settings.layout.command.position.offset`` (7); deeper is a hostile or broken
#: file, refused before anything walks it recursively (pydantic, repr, JSON for the recording).
MAX_DEPTH = 16
MAX_FILE_BYTES = 4 * 1024 * 1024  # a config or a mission is a few kB; refuse before reading a huge file


def too_deep(data: Any, limit: int = MAX_DEPTH) -> str | None:
    """The dotted path where ``data`` nests deeper than ``limit`` (tables and arrays), else None.

    Iterative, so it cannot itself run out of stack on the input it is there to refuse."""
    stack: list[tuple[Any, tuple[str, ...]]] = [(data, ())]
    while stack:
        node, path = stack.pop()
        if len(path) > limit:
            return ".".join(path[: limit + 1])
        if isinstance(node, dict):
            stack.extend((v, (*path, str(k))) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, (*path, str(i))) for i, v in enumerate(node))
    return None


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict, or an ``InputError`` that says why not (missing, unreadable, too big,
    syntax, nested too deeply)."""
    try:
        if path.is_dir():
            raise InputError(str(path), ["is a directory, not a TOML file"])
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise InputError(str(path), [f"larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB: not a config"])
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise InputError(str(path), ["file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), [f"cannot read: {exc}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), [f"not valid TOML: {exc}"]) from None
    except RecursionError:
        raise InputError(str(path), [f"nested too deeply (more than {MAX_DEPTH} levels of arrays or "
                                     "inline tables)"]) from None
    deep = too_deep(data)
    if deep is not None:
        raise InputError(str(path), [f"{deep}: nested too deeply (more than {MAX_DEPTH} levels)"])
    return data


class Exit(IntEnum):
    """Every command's exit codes: one meaning each, the same in every verb (listed in ``--help`` and the README)."""

    OK = 0
    FAILED = 1  # a device or the daemon reported an error (an RPC error reply, a device that would not open)
    USAGE = 2  # bad input or usage: an argument, a config, a mission or a file that is not what it should be
    MISSION = 3  # the mission ended in FAULT or ESTOP
    CHECK = 4  # a check found a problem (log check, replay differences, config check --strict, nothing decoded)
    UNREACHABLE = 5  # the daemon cannot be reached (no socket, refused, no reply)
    PARTIAL = 6  # the input was read only in part (a damaged recording): the result covers what was readable
    INTERNAL = 70  # a bug: an unexpected exception (EX_SOFTWARE)


#: What each exit code means, for ``--help`` and the README (a test keeps the README's table equal).
EXIT_MEANINGS: dict[Exit, str] = {
    Exit.OK: "ok",
    Exit.FAILED: "failed: a device or the daemon reported an error (an RPC error reply, a port that would not open)",
    Exit.USAGE: "bad input or usage: an argument out of range, a config, mission or file that is not what it should be",
    Exit.MISSION: "the mission ended in FAULT or ESTOP",
    Exit.CHECK: "a check found a problem (config check --strict, log check, log replay differences, soak, "
                "decode: nothing decoded)",
    Exit.UNREACHABLE: "the daemon cannot be reached (no socket, refused, no reply)",
    Exit.PARTIAL: "the input was read only in part (a damaged recording): the result covers what was readable",
    Exit.INTERNAL: "internal error, a bug (IDRIVE_DEBUG=1 shows the traceback)",
}
