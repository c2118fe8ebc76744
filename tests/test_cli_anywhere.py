"""Options go anywhere on the line, in every verb (as ``--help`` and the README say).

The argument lines are generated from the parsers themselves: every verb, every option it has (one
of each mutually exclusive group), a valid value for each, placed before the positionals, after
them, and between them. Each line must parse to the same arguments, and the positionals must get
the values given (plain argparse gives ``decode la25 --stats FILE``'s FILE to nobody).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from idrive.cli import build_parser, main


def leaves(p: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...],
                                                                                   argparse.ArgumentParser]]:
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, p
        return
    seen: set[int] = set()
    for name, sub in subs[0].choices.items():
        if id(sub) not in seen:  # an alias names the same parser
            seen.add(id(sub))
            yield from leaves(sub, (*path, name))


def _value(action: argparse.Action, tmp: Path, i: int = 0) -> str:
    """A value ``action`` accepts: one of its choices, or the first candidate its type takes."""
    if action.choices:
        return str(list(action.choices)[-1])
    kind: Callable[[str], Any] | None = action.type  # type: ignore[assignment]
    if kind is None:
        return f"{action.dest}-{i}"
    for candidate in ("1", "y1", "0x20", str(tmp / f"{action.dest}.out")):
        try:
            kind(candidate)
        except (argparse.ArgumentTypeError, ValueError, TypeError):
            continue
        return candidate
    raise AssertionError(f"no sample value for {action.dest} ({kind})")


def lines_for(parser: argparse.ArgumentParser, tmp: Path) -> tuple[list[list[str]], list[str], list[str]]:
    """(the option groups, each an option with its value; the positionals' values; the dests given)."""
    grouped = {id(a): g for g in parser._mutually_exclusive_groups for a in g._group_actions}
    taken: set[int] = set()
    options: list[list[str]] = []
    positionals: list[str] = []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction | argparse._VersionAction):
            continue
        if a.option_strings:
            group = grouped.get(id(a))
            if group is not None:
                if id(group) in taken:
                    continue  # one option of a group: the others exclude it
                taken.add(id(group))
            opt = a.option_strings[-1]
            options.append([opt] if a.nargs == 0 else [opt, _value(a, tmp)])
        else:
            n = 2 if a.nargs in ("+", "*") else 1
            positionals += [_value(a, tmp, i) for i in range(n)]
    return options, positionals, [a.dest for a in parser._actions if not a.option_strings]


VERBS = list(leaves(build_parser()))


def test_every_verb_is_covered() -> None:
    names = {" ".join(path) for path, _ in VERBS}
    assert len(names) >= 20, names
    assert {"decode", "log check", "log export", "log recover", "calibrate", "ctl", "simulate"} <= names


@pytest.mark.parametrize("path", [path for path, _ in VERBS], ids=[" ".join(p) for p, _ in VERBS])
def test_options_parse_the_same_before_between_and_after_the_positionals(path: tuple[str, ...],
                                                                         tmp_path: Path) -> None:
    parser = dict(VERBS)[path]
    options, positionals, dests = lines_for(parser, tmp_path)
    flat = [x for o in options for x in o]
    lines = {"front": [*path, *flat, *positionals], "end": [*path, *positionals, *flat],
             "between": [*path, *positionals[:1], *flat, *positionals[1:]]}
    parsed = {}
    for where, argv in lines.items():
        try:
            ns = vars(build_parser().parse_args(argv))
            parsed[where] = {**ns, "fn": getattr(ns.get("fn"), "__qualname__", None)}  # a closure per parser
        except SystemExit as exc:
            raise AssertionError(f"{where}: {' '.join(argv)} exits {exc.code}") from None
    assert parsed["front"] == parsed["end"] == parsed["between"], lines
    ns = parsed["end"]
    for dest in dests:  # every positional got what was given, not its default
        got = ns[dest]
        assert got is not None and got != parser.get_default(dest), (dest, got, lines)
    assert len(options) == sum(1 for a in parser._actions if a.option_strings and not isinstance(
        a, argparse._HelpAction)) - sum(len(g._group_actions) - 1 for g in parser._mutually_exclusive_groups)


README_LINES = [
    # the two lines that stopped with "unrecognized arguments" before
    ["decode", "la25", "--stats", "examples/la25.log"],
    ["decode", "la25", "--address", "0x20=spike_left", "examples/la25.log"],
]


@pytest.mark.parametrize("argv", README_LINES, ids=[" ".join(a) for a in README_LINES])
def test_decode_with_an_option_between_device_and_file_runs(argv: list[str], capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(Path(__file__).resolve().parent.parent)
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert err == "" and len(out.splitlines()) >= 1
    if "--stats" in argv:
        assert '"feedback": 70' in out  # the capture's 70 feedback frames: FILE was read, not stdin
    else:  # half the frames are spike_left's: the rest are unattributed, as --address asks
        lines = out.splitlines()
        assert sum('"type": "feedback"' in line and '"spike_left"' in line for line in lines) == 35
        assert sum('"type": "unattributed"' in line for line in lines) == 70
