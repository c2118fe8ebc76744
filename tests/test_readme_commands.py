"""Every command line in the README's ``sh`` code blocks runs as written, with the exit code it should
have, or is listed in ``CANNOT_RUN`` with the reason a test cannot run it (keyed by the command).

Lines that share state run together, in the README's order: the daemon's (``idrive ctl ...`` against
a daemon started here, on the simulated robot and virtual time; ``$IDRIVE_SOCKET`` points ctl at
it, so the line is the README's), and the recordings' (``idrive log ...`` in a directory holding
the ``run.mcap``, ``killed.mcap`` and ``runs/`` the lines name). A line with shell syntax (``||``,
a glob) runs through ``bash``; the others through ``idrive.cli.main``, the same entry point.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from idrive.cli import build_parser, main
from idrive.daemon.ctl import CtlError, run_ctl
from idrive.daemon.service import Daemon
from idrive.errors import Exit
from tests.daemon_helpers import ROOT, run_in_process, sim_cfg

pytestmark = pytest.mark.xdist_group("test_readme_commands")

README = (ROOT / "README.md").read_text(encoding="utf-8")

CANNOT_RUN: dict[str, str] = {
    "make run": "the interactive demo: installs the venv, then drives for minutes of wall time (`idrive demo`)",
    "make test": "runs the whole suite, this test among it",
    "idrive bench": "every performance figure: minutes of benchmarks, on real time (CI runs `bench --quick`)",
    "idrive paper": "the paper's figures, simulated per soil: minutes",
    "idrive bench nav": "the pose and row benchmark: minutes, by the README's own note",
    "idrive run --config configs/tablet.toml": "the tablet's hardware: /dev/idrive-* serial ports and can0 (the "
                                               "daemon's lines below run against idrive run on the simulated robot)",
    "idrive fleet run FIELD.toml --broker mqtt://127.0.0.1:1883 --username coordinator --password-file coord.pw "
    "--socket /run/idrive/fleet.sock": "a template: FIELD.toml and coord.pw are the user's, and a broker with that "
                                       "user must run (tests/test_fleet_mqtt.py runs the coordinator on Mosquitto)",
    "idrive fleet simulate configs/fields/fleet-9.toml --robots 3": "a broker and four processes for the field's "
                                                                    "nine rows: minutes (tests/test_fleet_mqtt.py)",
    "idrive fleet bench": "three daemons on real time and 50 e-stops over MQTT: minutes",
    "idrive field export run.mcap --geo-origin 48.137,11.575,520,20 --geojson worked.geojson --isoxml TASKDATA/":
        "needs a field mission's recording (the recordings' run.mcap is a straight run); "
        "tests/test_field_files.py records one and runs this export on it",
}

# the exit code a line has here, when it is not 0
EXIT: dict[str, int] = {
    # no tablet here: its ports and can0 are missing, which is what --strict is for
    "idrive config check --strict configs/tablet.toml": Exit.CHECK,
    # killed.mcap is damaged: check says 6, and recover's copy lost what the kill cut (6)
    "idrive log check killed.mcap || idrive log recover killed.mcap ok.mcap": Exit.PARTIAL,
}


def _uncomment(line: str) -> str:
    """The line without its shell comment (a ``#`` outside quotes)."""
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def readme_commands() -> list[str]:
    out = []
    for block in re.finditer(r"^```sh\n(.*?)^```", README, re.M | re.S):
        for raw in block.group(1).replace("\\\n", " ").splitlines():
            line = " ".join(_uncomment(raw).split())
            if line:
                out.append(line.removeprefix(".venv/bin/"))
    return out


COMMANDS = readme_commands()
DAEMON = [c for c in COMMANDS if c.startswith("idrive ctl ") and c not in CANNOT_RUN]
RECORDINGS = [c for c in COMMANDS if c.startswith(("idrive log ", "idrive calibrate ")) and c not in CANNOT_RUN]
ALONE = [c for c in COMMANDS if c not in CANNOT_RUN and c not in DAEMON and c not in RECORDINGS]


def test_every_readme_command_is_run_or_says_why_not() -> None:
    assert len(COMMANDS) >= 30, COMMANDS
    assert all(c.startswith(("idrive ", "make ")) for c in COMMANDS), COMMANDS
    stale = sorted(set(CANNOT_RUN) - set(COMMANDS)) + sorted(set(EXIT) - set(COMMANDS))
    assert not stale, f"no longer in the README: {stale}"
    assert len(DAEMON) >= 4 and len(RECORDINGS) >= 7 and len(ALONE) >= 10


def _shell(line: str, cwd: Path) -> tuple[int, str, str]:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    p = subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    return p.returncode, p.stdout, p.stderr


def run_line(line: str, cwd: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    if any(x in line for x in ("||", "|", "*", "$", ">", "&&")):
        return _shell(line, cwd)
    argv = shlex.split(line)
    assert argv[0] == "idrive", line
    capsys.readouterr()
    with contextlib.chdir(cwd):
        code = main(argv[1:])
    out, err = capsys.readouterr()
    return code, out, err


def check_ran(line: str, code: int, out: str, err: str) -> None:
    assert code == EXIT.get(line, Exit.OK), f"{line}: exit {code}\n{err[-2000:]}"
    assert "Traceback" not in err and "internal error" not in err, (line, err[-2000:])


@pytest.mark.parametrize("line", ALONE)
def test_a_readme_line_runs(line: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_line(line, ROOT, capsys)
    check_ran(line, code, out, err)
    if "--strict" in line:
        assert "/dev/idrive-" in out + err  # it names what is missing
    elif "decode" in line or "simulate" in line or "fsm" in line or "schema" in line:
        assert out.strip(), line  # each prints what it is for


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The files the recordings' lines name: run.mcap (a run), killed.mcap (one killed mid-write: cut),
    runs/ (a turn and a straight run, for calibrate)."""
    d = tmp_path_factory.mktemp("readme")
    (d / "runs").mkdir()
    # short runs (two cycles each: calibrate's least), so that the lines read small files
    (d / "straight.toml").write_text('name = "straight"\n[[steps]]\nmaneuver = "straight"\ncycles = 2\n')
    (d / "turn.toml").write_text('name = "turn"\n[[steps]]\nmaneuver = "turn"\ndirection = "left"\ncycles = 2\n')
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", str(d / "straight.toml"), "--log", str(d / "run.mcap"), "--json"]) == 0
        assert main(["simulate", str(d / "turn.toml"), "--log", str(d / "runs" / "turn.mcap"), "--json"]) == 0
    shutil.copy(d / "run.mcap", d / "runs" / "straight.mcap")
    data = (d / "run.mcap").read_bytes()
    (d / "killed.mcap").write_bytes(data[: len(data) * 2 // 3])
    yield d


def test_the_recordings_lines_run_in_order(recordings: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for line in RECORDINGS:
        code, out, err = run_line(line, recordings, capsys)
        check_ran(line, code, out, err)
        if "--topic /fault" in line:  # a run with no fault: a note, not a failure
            assert out == "" and "note: no messages on /fault" in err
        if "log plot" in line:
            assert len(list((recordings / "fig").glob("*.png"))) >= 3
        if "log replay" in line:
            assert " 0 differ" in out
    assert (recordings / "ok.mcap").exists()


def test_the_daemons_lines_run_in_order(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    sock = tmp_path / "d.sock"
    monkeypatch.setenv("IDRIVE_SOCKET", str(sock))  # where `idrive ctl` finds the daemon, line unchanged

    async def ctl(line: str) -> tuple[int, str, str]:
        argv = shlex.split(line)
        assert argv[:2] == ["idrive", "ctl"], line
        await asyncio.sleep(3.0)  # a person types the next line seconds later: a returned ctl's lease has ended
        capsys.readouterr()
        args = build_parser().parse_args(argv[1:])
        try:
            if args.method == "watch":  # live until Ctrl-C: a few seconds of it, then stopped as a user would
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(3.0):
                        await run_ctl(args)
                code = 130
            else:
                code = await run_ctl(args)
        except CtlError as exc:
            code = exc.exit_code
        out, err = capsys.readouterr()
        return code, out, err

    async def scenario(d: Daemon) -> list[tuple[str, int, str, str]]:
        return [(line, *(await ctl(line))) for line in DAEMON]

    ran = run_in_process(sim_cfg(), sock, scenario)
    assert [r[0] for r in ran] == DAEMON
    for line, code, out, err in ran:
        if line == "idrive ctl watch":
            assert code == 130 and sum(ln.startswith("t=") for ln in out.splitlines()) >= 2, out
            assert "ESTOP" in out  # the e-stop before it latched
            continue
        check_ran(line, code, out, err)
        if "--wait" in line:
            states = [m.group(1) for m in re.finditer(r"^t=\s*[\d.]+s (\w+)", err, re.M)]
            assert states[0] == "RUNNING" and states[-1] == "IDLE", err  # held to the end
        if "file=configs/missions/row.toml" in line:
            assert '"mission": "row"' in out and "lease ends now" in err
        if "estop reason=" in line:
            assert '"ESTOP"' in out and "person in the row" in out

