"""``idrive ctl`` returns once the call is accepted; ``--wait`` holds the lease until the motion is over;
options anywhere on the line. In-process: the daemon and ctl's own coroutine on one virtual-time loop."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from idrive.cli import build_parser
from idrive.daemon.ctl import Client, CtlError, run_ctl
from idrive.daemon.service import Daemon
from idrive.errors import Exit
from tests.daemon_helpers import run_in_process, sim_cfg

STEPS = "steps=" + json.dumps([{"maneuver": "straight", "cycles": 1}])


def ctl_args(sock: Path, *argv: str) -> Any:
    return build_parser().parse_args(["ctl", *argv, "--socket", str(sock)])  # --socket last: options anywhere


def test_ctl_returns_once_accepted_and_says_the_lease_will_pause_it(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        code = await run_ctl(ctl_args(sock, "mission.start", STEPS, "--compact", "name=quick"))
        took = loop.time() - t0
        c = await Client.connect(sock)
        try:
            running = (await c.call("status"))["state"]
            await asyncio.sleep(5.0)  # nobody holds the lease: the daemon pauses the motion
            later = (await c.call("status"))["state"]
        finally:
            await c.close()
        return {"code": code, "took": took, "running": running, "later": later}

    out = run_in_process(sim_cfg(), sock, scenario)
    assert out["code"] == Exit.OK and out["took"] < 2.0  # virtual seconds: not the mission's ~80
    assert out["running"] == "RUNNING" and out["later"] == "PAUSED"
    printed = capsys.readouterr()
    reply = [json.loads(line) for line in printed.out.splitlines() if line.startswith("{")]  # the daemon logs too
    assert reply[-1]["mission"] == "quick"
    assert "pauses the motion in 2 s" in printed.err and "--wait" in printed.err


def test_ctl_wait_holds_the_lease_until_the_mission_is_over(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        code = await run_ctl(ctl_args(sock, "mission.start", "--wait", STEPS))
        assert d.sup is not None
        return {"code": code, "took": loop.time() - t0, "state": d.sup.state.value}

    out = run_in_process(sim_cfg(), sock, scenario)
    assert out["code"] == Exit.OK and out["state"] == "IDLE"
    assert out["took"] > 40.0  # the whole cycle, held: never paused by the lease
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("t=")]  # status lines
    assert "RUNNING" in lines[0] and "IDLE" in lines[-1]


def test_wait_and_no_hold_together_are_refused() -> None:
    args = build_parser().parse_args(["ctl", "mission.start", "--no-hold", STEPS, "--wait"])
    with pytest.raises(CtlError) as info:
        asyncio.run(run_ctl(args))
    assert info.value.exit_code == Exit.USAGE and "--wait and --no-hold" in info.value.message
