"""The command line explains itself: ``--version``, ``python -m idrive``, and help text on every
argument of every verb (a field engineer reads ``--help``, not the source)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Iterator
from importlib.metadata import version

import pytest

from idrive.cli import build_parser, main


def verbs(p: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...],
                                                                                 argparse.ArgumentParser]]:
    yield path, p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from verbs(sub, (*path, name))


def undocumented() -> list[str]:
    missing = []
    for path, p in verbs(build_parser()):
        for action in p._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if action.help == argparse.SUPPRESS:
                continue  # hidden on purpose (a test hook), not forgotten
            if not (action.help and action.help.strip()):
                name = "/".join(action.option_strings) or action.dest
                missing.append(f"idrive {' '.join(path)} {name}".replace("  ", " "))
    return missing


def test_every_argument_of_every_verb_has_help_text() -> None:
    assert len(list(verbs(build_parser()))) > 20  # the walk reaches the nested verbs (log, config, bench ...)
    assert undocumented() == []


def test_every_verb_has_a_one_line_help() -> None:
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {c.dest: c.help for c in action._choices_actions}
            assert set(helps) == set(action.choices) and all(helps.values())


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"idrive {version('idrive')}"


def test_python_dash_m_idrive_is_the_same_command() -> None:
    out = subprocess.run([sys.executable, "-m", "idrive", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("usage: idrive")
    assert "simulate" in out.stdout and "exit codes" in out.stdout


def test_every_verb_has_an_example_that_parses() -> None:
    """Each verb's --help shows at least one example, and every example is a command line the parser takes."""
    import shlex

    from idrive.console.examples import EXAMPLES

    missing = []
    for path, p in verbs(build_parser()):
        prog = " ".join(("idrive", *path))
        if "examples:\n  idrive" not in (p.epilog or "") and "examples:\n  candump" not in (p.epilog or ""):
            missing.append(prog)
    assert missing == []
    for prog, lines in EXAMPLES.items():
        for line in lines:
            cmd = line.split("#")[0].split("|")[-1].split(">")[0].split("||")[0]
            words = shlex.split(cmd)
            assert words[0] == "idrive", line
            try:
                build_parser().parse_args(words[1:])
            except SystemExit as exc:
                pytest.fail(f"{prog}: example {line!r} does not parse (exit {exc.code})")
