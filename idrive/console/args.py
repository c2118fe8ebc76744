"""Command-line arguments with their ranges, and the exit-code table every ``--help`` ends with.

An argument out of range is a usage error like any other (exit 2, the argument named by argparse:
``argument --jobs: must be >= 1 (got 0)``), caught before any work starts, never a silent
``--speed -5`` that runs at some other speed.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from idrive.errors import EXIT_MEANINGS, Exit

SEED_MAX = 2**63 - 1


def _fmt(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def number(*, integer: bool = False, gt: float | None = None, ge: float | None = None,
           le: float | None = None) -> Callable[[str], float]:
    """An argparse ``type``: a finite number (an integer if asked) inside the bounds given."""
    kind = "a whole number" if integer else "a number"

    def parse(text: str) -> float:
        try:
            value: float = int(text, 10) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {kind} (got {text!r})") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number (got {text!r})")
        if gt is not None and not value > gt:
            raise argparse.ArgumentTypeError(f"must be > {_fmt(gt)} (got {text})")
        if ge is not None and not value >= ge:
            raise argparse.ArgumentTypeError(f"must be >= {_fmt(ge)} (got {text})")
        if le is not None and not value <= le:
            raise argparse.ArgumentTypeError(f"must be <= {_fmt(le)} (got {text})")
        return value

    parse.__name__ = "integer" if integer else "number"  # argparse names the type in its messages
    return parse


def seed() -> Callable[[str], float]:
    return number(integer=True, ge=0, le=SEED_MAX)


def writable_file(text: str) -> str:
    """An argparse ``type`` for an output file: its directory exists and can be written, it is not a directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a file path")
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise argparse.ArgumentTypeError(f"{text}: permission denied")
    return text


class Parser(argparse.ArgumentParser):
    """A parser whose verbs take their options anywhere on the line (``idrive decode la25 --stats FILE``,
    ``idrive log check --json FILE``), as every ``--help`` and the README say.

    Plain argparse matches positionals in runs: in ``la25 --stats FILE`` it gives ``la25`` and the
    optional ``file`` their values at once (``file`` none), and ``FILE`` is left over ("unrecognized
    arguments"). Intermixed parsing takes the options first and the positionals after. It cannot
    parse a parser that has subcommands, so a parser with subcommands parses as usual and each verb
    under it (subparsers are made of their parent's class) parses intermixed."""

    _inner = False

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        if self._inner or any(isinstance(a, argparse._SubParsersAction) for a in self._actions):
            return super().parse_known_args(args, namespace)
        self._inner = True  # parse_known_intermixed_args calls back in here, twice
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._inner = False


def exit_table() -> str:
    """The exit codes, one line each (the same table is in the README)."""
    lines = ["exit codes:"]
    lines += [f"  {int(code):<4}{EXIT_MEANINGS[code]}" for code in Exit]
    lines += ["  130 interrupted (Ctrl-C)", "  141 the reader of the output went away (`| head`)"]
    return "\n".join(lines)


def _parsers(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def with_exit_table(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Examples (``idrive.console.examples``) and the exit-code table as the epilog of ``p`` and of every
    subcommand under it."""
    from idrive.console.examples import examples_for

    table = exit_table()
    for parser in _parsers(p):
        parts = [x for x in (parser.epilog, examples_for(parser.prog), table) if x]
        parser.epilog = "\n\n".join(parts)
        parser.formatter_class = argparse.RawDescriptionHelpFormatter
    return p
