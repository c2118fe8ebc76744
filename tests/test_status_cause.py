"""``status`` says why the robot stands: the cause of the pause in force and of the last stop, until the
next start. A lease that ran out and the recorder going down leave no reason on the machine and, once
the condition has cleared, no failsafe level: without these the operator saw PAUSED, ``reasons: []``,
``failsafe: none``."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from idrive.control.records import RecorderState
from idrive.control.sequence import Transition
from idrive.control.stops import StopLog, cause_of
from idrive.daemon.ctl import Client
from idrive.daemon.service import Daemon
from tests.daemon_helpers import run_in_process, sim_cfg


async def _until(d: Daemon, state: str, limit_s: float = 120.0) -> None:
    assert d.sup is not None
    t0 = d.sup.now()
    while d.sup.state.value != state:
        assert d.sup.now() - t0 < limit_s, f"not {state} after {limit_s} s: {d.sup.state.value}"
        await asyncio.sleep(0.05)


def test_a_lease_expiry_is_the_pause_cause_until_the_next_start(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(sock)
        await c.call("maneuver.straight", {"cycles": 3})
        await c.close()  # gone without a word: the lease runs out
        await _until(d, "PAUSED")
        await asyncio.sleep(1.0)
        o = await Client.connect(sock)
        out: dict[str, Any] = {"paused": await o.call("status")}
        await o.call("mission.abort")
        out["aborted"] = await o.call("status")
        await o.call("maneuver.straight", {"cycles": 1})
        out["started"] = await o.call("status")
        await o.call("mission.abort")
        await o.close()
        return out

    out = run_in_process(sim_cfg(), sock, scenario)
    st = out["paused"]
    assert st["state"] == "PAUSED" and st["reasons"] == [] and st["failsafe"] == "none"  # what it showed before
    cause = st["pause_cause"]
    assert cause is not None and cause["cause"] == "lease_expired" and cause["reason"] == "lease expired"
    assert cause["state"] == "PAUSED" and cause["source"].startswith("rpc:") and 0 < cause["at"] <= st["t"]
    assert st["last_stop"] == cause
    ab = out["aborted"]
    assert ab["state"] == "IDLE" and ab["pause_cause"] is None
    assert ab["last_stop"]["state"] == "IDLE" and ab["last_stop"]["cause"] == "aborted"
    assert out["started"]["state"] == "RUNNING" and out["started"]["last_stop"] is None
    assert out["started"]["pause_cause"] is None


def test_a_recorder_down_pause_keeps_its_cause_after_the_condition_clears(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.sup is not None
        c = await Client.connect(sock)
        await c.call("maneuver.straight", {"cycles": 3})
        hb = asyncio.get_running_loop().create_task(_heartbeat(c))
        try:
            await asyncio.sleep(2.0)
            d.sup.recorder_state = RecorderState(d.sup.now(), "down", "disk full: idrive-1.mcap", "idrive-1.mcap", 1)
            await _until(d, "PAUSED")
            out: dict[str, Any] = {"down": await c.call("status")}
            d.sup.recorder_state = RecorderState(d.sup.now(), "recording", "", "idrive-2.mcap", 1)
            await asyncio.sleep(3.0)  # the condition clears (clear_s 1 s); this pause does not resume by itself
            out["cleared"] = await c.call("status")
            await c.call("mission.resume")
            out["resumed"] = await c.call("status")
            await c.call("estop", {"reason": "person in the row"})
            out["estop"] = await c.call("status")
            await c.call("estop.reset")
            out["reset"] = await c.call("status")
        finally:
            hb.cancel()
            await c.close()
        return out

    out = run_in_process(sim_cfg(), sock, scenario)
    down = out["down"]["pause_cause"]
    assert down["cause"] == "recorder_down" and "disk full" in down["reason"] and down["source"] == "recorder"
    cleared = out["cleared"]
    assert cleared["state"] == "PAUSED" and cleared["failsafe"] == "none" and cleared["reasons"] == []
    assert cleared["pause_cause"] == down and cleared["last_stop"] == down
    resumed = out["resumed"]
    assert resumed["state"] == "RUNNING" and resumed["pause_cause"] is None and resumed["last_stop"] == down
    es = out["estop"]["last_stop"]
    assert es["state"] == "ESTOP" and es["cause"] == "estop" and es["reason"] == "person in the row"
    assert out["reset"]["state"] == "IDLE" and out["reset"]["last_stop"] == es  # kept through the reset


async def _heartbeat(c: Client) -> None:
    while True:
        await asyncio.sleep(0.5)
        await c.call("heartbeat")


def _tr(frm: str, to: str, event: str, t: float = 1.0, reason: str = "") -> Transition:
    return Transition(t, "supervisor", frm, to, event, reason=reason)


def test_the_stop_log_names_each_kind_of_stop() -> None:
    log = StopLog()
    log.observe([_tr("IDLE", "RUNNING", "start")], "rpc:1")
    log.observe([_tr("RUNNING", "PAUSED", "pause", 2.0, "paused by operator")], "rpc:1")
    assert log.snapshot()["pause_cause"] == {"state": "PAUSED", "cause": "operator", "reason": "paused by operator",
                                             "source": "rpc:1", "at": 2.0, "step": -1, "cycle": 0}
    log.observe([_tr("PAUSED", "RUNNING", "resume", 3.0)], "rpc:1")
    assert log.pause is None and log.last_stop is not None and log.last_stop["cause"] == "operator"
    log.observe([_tr("RUNNING", "FAULT", "stroke_timeout", 4.0, "stroke timeout")], "slide")
    assert log.last_stop is not None and (log.last_stop["state"], log.last_stop["cause"]) == ("FAULT", "stroke_timeout")
    log.observe([_tr("FAULT", "IDLE", "reset", 5.0)], "rpc:1")  # a reset is not a stop
    assert log.last_stop["at"] == 4.0
    log.observe([_tr("IDLE", "RUNNING", "start", 6.0), _tr("RUNNING", "IDLE", "mission_done", 7.0)], "fsm")
    assert log.last_stop["cause"] == "done" and log.last_stop["at"] == 7.0
    assert cause_of("pause", "fleet") == "fleet" and cause_of("pause", "recorder", "recorder_down") == "recorder_down"
