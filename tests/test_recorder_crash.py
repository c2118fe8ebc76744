"""Crash and disk-full behaviour: a SIGKILL (of `idrive simulate` or of the daemon) loses about a second at most;
a full disk is a fault, not a crash."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import IO, Any

import pytest
from mcap.reader import make_reader

from hal.clock import Clock
from idrive.bus import Bus
from idrive.config import ROOT, load_config
from idrive.control.failsafe import Action, Failsafe
from idrive.control.mission import parse_mission
from idrive.control.records import TOPIC_FAULT, FaultRecord
from idrive.control.summary import Summary
from idrive.control.supervisor import Supervisor
from idrive.daemon.ctl import Client
from idrive.recording.recorder import Recorder
from idrive.review.logs import check, recover
from idrive.review.payload import Decoder
from idrive.vtime import run_virtual
from tests.daemon_helpers import DaemonProcess, fast_config

MISSION = ROOT / "configs" / "missions" / "paper-straight.toml"
SPEED = 20.0


def test_sigkill_mid_mission_loses_at_most_1_5_s(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "idrive.cli", "simulate", str(MISSION), "--log", str(out),
                             "--speed", str(SPEED)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while (not out.exists() or out.stat().st_size < 80_000) and time.monotonic() < deadline:
            time.sleep(0.05)  # a real process on wall time: nothing to advance here
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(1.3)  # mid-flush-period, so the open chunk is not empty
        kill_wall = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr:
            proc.stderr.close()
    assert check(out)["truncated"]
    with open(out, "rb") as f, pytest.raises(Exception):  # noqa: B017 (any error: what users meet unrecovered)
        list(make_reader(f).iter_messages())
    fixed = tmp_path / "fixed.mcap"
    res = recover(out, fixed)
    assert res["messages"] > 1000 and res["lossy"]
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        stats = [Decoder().as_json(c, m.data, s) for s, c, m in reader.iter_messages(topics=["/recorder/stats"])]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        last_log_ns = max(m.log_time for _s, _c, m in reader.iter_messages())
    assert check(fixed)["ok"]
    # The last flush that survived happened at most 1.5 s (wall) before the kill: that is the loss.
    lost_wall_s = kill_wall - stats[-1]["wall_unix"]
    assert 0 <= lost_wall_s <= 1.5, lost_wall_s
    # And in the run's own time: sim seconds recorded vs sim seconds run before the kill.
    epoch = float(meta["idrive"]["clock_wall_epoch"])
    t_last = last_log_ns / 1e9 - epoch
    t_flush = stats[-1]["t"]
    assert t_last >= t_flush - 1e-6
    # The run's pace (sim s per wall s, at most SPEED) from its last two flushes, extrapolated to the kill.
    pace = (stats[-1]["t"] - stats[-2]["t"]) / (stats[-1]["wall_unix"] - stats[-2]["wall_unix"])
    assert 0 < pace <= SPEED * 1.1
    sim_at_kill = t_flush + (kill_wall - stats[-1]["wall_unix"]) * pace
    assert sim_at_kill - t_last <= 1.5 * pace
    assert float(meta["idrive"]["wall_start_unix"]) < stats[0]["wall_unix"]


def test_sigkill_of_the_daemon_mid_mission_recovers_all_but_the_last_1_5_s(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    sock = tmp_path / "idrive.sock"
    d = DaemonProcess(fast_config(tmp_path, f"[daemon]\nlog_dir = {json.dumps(str(logs))}\n"), sock)

    async def mission_then_kill() -> tuple[float, str]:
        c = await Client.connect(sock)
        try:
            for _ in range(200):  # the daemon runs on real time: poll its readiness
                if (await c.call("status"))["ready"]:
                    break
                await asyncio.sleep(0.05)
            await c.call("mission.start", {"name": "killed", "steps": [{"maneuver": "straight", "cycles": 20}]})
            for _ in range(8):  # ~4 s under way, keeping the motion lease
                await asyncio.sleep(0.5)
                await c.call("heartbeat")
            state = (await c.call("status"))["state"]
            kill_wall = time.time()
            d.proc.send_signal(signal.SIGKILL)
            await asyncio.to_thread(d.proc.wait, 10)
        finally:
            with contextlib.suppress(Exception):
                await c.close()
        return kill_wall, state

    try:
        d.wait_socket()
        kill_wall, state = asyncio.run(mission_then_kill())
    finally:
        d.stop()
    assert state == "RUNNING" and d.proc.returncode == -signal.SIGKILL
    [killed] = sorted(logs.glob("*.mcap"))
    assert check(killed)["truncated"]
    with open(killed, "rb") as f, pytest.raises(Exception):  # noqa: B017 (what users meet unrecovered)
        list(make_reader(f).iter_messages())
    fixed = tmp_path / "fixed.mcap"
    assert recover(killed, fixed)["lossy"] and check(fixed)["ok"]
    with open(fixed, "rb") as f:
        times = [(ch.topic, m.log_time) for _s, ch, m in make_reader(f).iter_messages()]
    topics = {t for t, _ in times}
    assert {"/slide/telemetry", "/imu/imu", "/fsm/transition", "/rpc/request"} <= topics
    last_wall = max(ns for _, ns in times) / 1e9  # the daemon's log times are wall clock
    assert 0 <= kill_wall - last_wall <= 1.5, kill_wall - last_wall


class FullDisk:
    """A file that takes ``room`` bytes, then fails like a full disk (each new file gets ``room`` again)."""

    def __init__(self, path: Path, room: int) -> None:
        self.f: IO[bytes] = open(path, "wb")  # noqa: SIM115
        self.room = room

    def write(self, data: bytes) -> int:
        if self.f.tell() + len(data) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.f.write(data)

    def tell(self) -> int:
        return self.f.tell()

    def flush(self) -> None:
        self.f.flush()

    def fileno(self) -> int:
        return self.f.fileno()

    def close(self) -> None:
        self.f.close()


def _run_with(make_recorder: Any, action: Action) -> tuple[dict[str, Any], list[FaultRecord], Recorder]:
    cfg = load_config(None)
    mission = parse_mission({"name": "two", "steps": [{"maneuver": "straight", "cycles": 2}]}, cfg.robot.stroke_m)
    faults: list[FaultRecord] = []
    holder: list[Recorder] = []

    async def main() -> dict[str, Any]:
        clock = Clock(wall_epoch=1_750_000_000.0)
        bus = Bus()
        summary = Summary()
        bus.listen(summary.feed)
        bus.listen(lambda _t, m: faults.append(m), [TOPIC_FAULT])
        sup = Supervisor(cfg, bus, clock)
        sup.failsafe = Failsafe(replace(sup.failsafe.limits, actions={"recorder_down": action}))
        rec = make_recorder(clock, cfg)
        holder.append(rec)
        rec.attach(bus, machine=sup.fsm)
        rec.start()

        async def slow_down(s: Supervisor) -> None:  # let the writer thread meet the disk while we run
            while True:
                await asyncio.sleep(5.0)
                await asyncio.get_running_loop().run_in_executor(None, time.sleep, 0.02)

        try:
            await sup.run(mission, extra_tasks=[slow_down])
        finally:
            rec.close()
        await asyncio.sleep(0)
        return summary.result(mission)

    return run_virtual(main()), faults, holder[0]


def test_disk_full_with_fault_action_warn_drives_on_and_records_what_fits(tmp_path: Path) -> None:
    """``recorder.fault_action = "warn"``: the old behaviour, as a choice. Each file here gets 150 kB."""
    result, faults, rec = _run_with(lambda clock, cfg: Recorder.for_run(
        tmp_path / "full.mcap", clock=clock, cfg=cfg, flush_s=0.01, chunk_size=16_000, retry_s=0.01,
        open_stream=lambda p: FullDisk(p, 150_000)), Action.WARN)
    assert rec.failed is None and rec.faults >= 1 and "disk full" in rec.states[1].reason
    downs = [f for f in faults if f.cause == "recorder_down"]
    assert downs and {f.action for f in downs} == {"warn"}
    assert result["final_state"] == "IDLE" and result["cycles"] == 2  # the daemon lived on and finished
    assert len(rec.files) >= 2 and all(check(p)["ok"] for p in rec.files)  # each full file sealed in place


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_tiny_tmpfs(tmp_path: Path) -> None:
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        result, faults, rec = _run_with(lambda clock, cfg: Recorder.for_run(
            mnt / "tiny.mcap", clock=clock, cfg=cfg, flush_s=0.01, chunk_size=16_000, retry_s=0.01), Action.WARN)
        assert rec.down is not None and "disk full" in rec.down
        assert any(f.cause == "recorder_down" for f in faults)
        assert result["final_state"] == "IDLE" and result["cycles"] == 2
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
