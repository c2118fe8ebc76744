"""Exit codes: one table (idrive.errors.Exit) for every verb, printed by every --help and in the README;
every numeric argument range-checked, a bad one refused with exit 2 naming it."""

from __future__ import annotations

import argparse
import errno
from pathlib import Path

import pytest

import idrive.control.fsm_doc as fsm_doc
from idrive.cli import build_parser, main
from idrive.console.args import exit_table
from idrive.errors import EXIT_MEANINGS, Exit
from tests.conftest import ROOT

MISSION = str(ROOT / "configs" / "missions" / "paper-straight.toml")


def test_codes_are_distinct_and_each_has_a_meaning() -> None:
    assert [int(c) for c in Exit] == [0, 1, 2, 3, 4, 5, 6, 70]
    assert set(EXIT_MEANINGS) == set(Exit)


def test_readme_carries_the_same_table() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for code in Exit:
        assert f"| {int(code)} | {EXIT_MEANINGS[code]} |" in readme, code


def _commands(p: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = [prefix]
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _commands(sub, (*prefix, name))
    return out


COMMANDS = _commands(build_parser())


def test_every_verb_is_covered() -> None:
    names = {c[0] for c in COMMANDS if c}
    assert {"config", "simulate", "demo", "run", "ctl", "log", "soak", "bench", "decode", "calibrate"} <= names
    assert ("config", "check") in COMMANDS and ("config", "schema") in COMMANDS and ("log", "replay") in COMMANDS


@pytest.mark.parametrize("command", COMMANDS, ids=[" ".join(c) or "idrive" for c in COMMANDS])
def test_every_help_ends_with_the_exit_table(command: tuple[str, ...], capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*command, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.rstrip().endswith(exit_table().rstrip())
    assert "  5   the daemon cannot be reached" in out and "  3   the mission ended in FAULT or ESTOP" in out


# (argv, the argument argparse names, what it says)
BAD_ARGS: list[tuple[list[str], str, str]] = [
    (["soak", "--jobs", "0"], "--jobs", "must be >= 1 (got 0)"),
    (["soak", "--jobs", "1.5"], "--jobs", "must be a whole number (got '1.5')"),
    (["soak", "--jobs", "100000"], "--jobs", "must be <= 256"),
    (["soak", "--hours", "0"], "--hours", "must be > 0 (got 0)"),
    (["soak", "--hours", "-1"], "--hours", "must be > 0"),
    (["soak", "--hours", "inf"], "--hours", "must be a finite number"),
    (["soak", "--seed", "-1"], "--seed", "must be >= 0"),
    (["simulate", MISSION, "--speed", "-5"], "--speed", "must be > 0 (got -5)"),
    (["simulate", MISSION, "--speed", "0"], "--speed", "must be > 0"),
    (["simulate", MISSION, "--speed", "nan"], "--speed", "must be a finite number (got 'nan')"),
    (["simulate", MISSION, "--speed", "fast"], "--speed", "must be a number (got 'fast')"),
    (["simulate", MISSION, "--seed", "x"], "--seed", "must be a whole number"),
    (["simulate", MISSION, "--seed", str(2**64)], "--seed", "must be <="),
    (["simulate", MISSION, "--log", "/nonexistent-dir/x.mcap"], "--log", "/nonexistent-dir is not a directory"),
    (["demo", "--speed", "0"], "--speed", "must be > 0"),
    (["demo", "--speed", "-60"], "--speed", "must be > 0"),
    (["ctl", "--timeout", "0", "status"], "--timeout", "must be > 0"),
    (["ctl", "--timeout", "-1", "status"], "--timeout", "must be > 0"),
    (["ctl", "--timeout", "1e9", "status"], "--timeout", "must be <= 3600"),
    (["run", "--sim-speed", "0"], "--sim-speed", "must be > 0"),
    (["run", "--sim-speed", "inf"], "--sim-speed", "must be a finite number"),
    (["fsm", "--format", "svg"], "--format", "invalid choice"),
    (["soak", "--faults", "some"], "--faults", "invalid choice"),
]


@pytest.mark.parametrize(("argv", "name", "says"), BAD_ARGS, ids=[" ".join(a[0][:1] + a[0][-2:]) for a in BAD_ARGS])
def test_out_of_range_argument_is_a_usage_error(argv: list[str], name: str, says: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == Exit.USAGE
    out, err = capsys.readouterr()
    assert out == "" and f"error: argument {name}: {says}" in err and "Traceback" not in err


def test_log_to_a_directory_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", MISSION, "--log", str(tmp_path)]) == Exit.USAGE
    assert f"argument --log: {tmp_path} is a directory, not a file" in capsys.readouterr().err


def test_ctl_unreachable_is_5(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["ctl", "--socket", str(tmp_path / "none.sock"), "status"]) == Exit.UNREACHABLE
    assert "is `idrive run` running?" in capsys.readouterr().err


def test_a_mission_that_ends_in_fault_is_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[limits]\nstroke_timeout_s = 1.0\n", encoding="utf-8")  # a stroke takes ~27 s: times out
    assert main(["simulate", MISSION, "--config", str(cfg), "--json"]) == Exit.MISSION
    assert '"final_state": "FAULT"' in capsys.readouterr().out


def test_bad_config_is_2_and_internal_errors_are_70(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", MISSION, "--config", "/nonexistent.toml"]) == Exit.USAGE
    assert "/nonexistent.toml: file not found" in capsys.readouterr().err

    def boom() -> str:
        raise RuntimeError("a bug")

    monkeypatch.setattr(fsm_doc, "markdown", boom)
    assert main(["fsm", "--format", "markdown"]) == Exit.INTERNAL
    err = capsys.readouterr().err
    assert err.startswith("internal error: RuntimeError: a bug") and "Traceback" not in err


@pytest.mark.parametrize(("code", "expected"), [(errno.ENOENT, Exit.USAGE), (errno.EACCES, Exit.USAGE),
                                                (errno.EIO, Exit.FAILED), (errno.ENOSPC, Exit.FAILED)])
def test_os_errors_are_a_bad_path_or_a_failure(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
                                               code: int, expected: Exit) -> None:
    def fail() -> str:
        raise OSError(code, "reason", "/some/file")

    monkeypatch.setattr(fsm_doc, "markdown", fail)
    assert main(["fsm", "--format", "markdown"]) == expected
    assert capsys.readouterr().err.strip() == "error: /some/file: reason"
