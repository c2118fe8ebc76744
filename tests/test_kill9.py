"""kill -9 of ``idrive run`` mid-stroke: the simulated Roboteq's own watchdog stops the motor.

The Roboteq simulator runs in a process of its own (``python -m idrive.bench.serve``), so it lives
on after the daemon; the daemon runs the real Roboteq driver on the simulator's pty. Real time is
unavoidable here (two processes); every wait is bounded and the run takes a few seconds.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from idrive.daemon.ctl import Client
from tests.daemon_helpers import FAST_SIM, ROOT, DaemonProcess

# a stroke long enough (~4 s at the fast sim's 0.15 m/s) to be killed in the middle of
STEPS = [{"maneuver": "straight", "cycles": 1, "stroke_m": 0.6}]


class SimServer:
    """``python -m idrive.bench.serve`` as a subprocess; its endpoints from its first stdout line."""

    def __init__(self, config: Path, status: Path, devices: str = "slide") -> None:
        self.status = status
        self.err_path = status.with_suffix(".err")
        with open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "idrive.bench.serve", "--config", str(config), "--devices", devices,
                 "--status", str(status)],
                cwd=ROOT, stdout=subprocess.PIPE, stderr=err,
            )

    def endpoints(self, timeout: float = 20.0) -> dict[str, Any]:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline() if ready else b""
        if not line:
            self.stop()
            raise AssertionError(f"simulator printed no endpoints: rc={self.proc.returncode} "
                                 f"{self.err_path.read_text(errors='replace')}")
        out: dict[str, Any] = json.loads(line)
        return out

    def lines(self) -> list[dict[str, Any]]:
        text = self.status.read_text(encoding="utf-8") if self.status.exists() else ""
        return [json.loads(x) for x in text.splitlines() if x.endswith("}")]

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode


async def start_mission_and_wait_moving(sock: Path, timeout: float = 30.0) -> dict[str, Any]:
    c = await Client.connect(sock)
    try:
        t0 = time.monotonic()
        while not (await c.call("status"))["ready"]:
            assert time.monotonic() - t0 < timeout, "daemon never became ready"
            await asyncio.sleep(0.05)
        started = await c.call("mission.start", {"name": "kill9", "steps": STEPS})
        assert started["state"] == "RUNNING", started
        while True:
            st = await c.call("status")
            if st["phase"] == "contracting" and abs(st["slide_speed_mps"]) > 0.1:
                break
            assert time.monotonic() - t0 < timeout, f"slide never moved: {st}"
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.5)  # well into the stroke
        return await c.call("status")
    finally:
        await c.close()


def test_kill9_daemon_simulated_roboteq_stops_within_rwd(tmp_path: Path) -> None:
    sim_cfg = tmp_path / "sim.toml"
    sim_cfg.write_text(FAST_SIM, encoding="utf-8")
    server = SimServer(sim_cfg, tmp_path / "status.jsonl")
    daemon: DaemonProcess | None = None
    try:
        ep = server.endpoints()
        port, t0_mono, tick = ep["slide"]["port"], ep["serve"]["monotonic_t0"], ep["serve"]["tick_s"]
        cfg = tmp_path / "daemon.toml"
        cfg.write_text(FAST_SIM + '\n[devices]\nsimulate_missing = true\n'  # only the slide is "real"
                       f'[devices.slide]\nbackend = "roboteq"\nsettings.port = "{port}"\n', encoding="utf-8")
        daemon = DaemonProcess(cfg, tmp_path / "idrive.sock")
        daemon.wait_socket()
        moving = asyncio.run(start_mission_and_wait_moving(daemon.sock))
        os.kill(daemon.proc.pid, signal.SIGKILL)
        kill_t = time.monotonic() - t0_mono  # on the simulator's clock
        assert daemon.proc.wait(10) == -signal.SIGKILL
        # wait (bounded) until the simulator has run 1.5 s past the kill
        deadline = time.monotonic() + 10.0
        while not (lines := server.lines()) or lines[-1]["t"] < kill_t + 1.5:
            assert time.monotonic() < deadline, "simulator status stalled"
            time.sleep(0.05)
    finally:
        if daemon is not None:
            daemon.stop()
        assert server.stop() == 0
    assert moving["state"] == "RUNNING" and moving["slide_speed_mps"] < -0.1, moving
    before = [x for x in lines if x["t"] < kill_t]
    after = [x for x in lines if x["t"] >= kill_t]
    last = before[-1]
    rwd_s = last["rwd_ms"] / 1000.0
    assert last["rwd_ms"] == 500  # the driver's default ^RWD, set and read back at set-up
    # up to the kill the daemon drove the motor, its setpoints feeding the watchdog
    assert last["command"] < -0.1 and last["speed_mps"] < -0.1 and not last["watchdog_tripped"]
    assert not last["estopped"]
    # the last setpoint the controller ever got: bytes the daemon wrote just before it died may be
    # read a moment after the kill, then nothing more arrives
    last_cmd = lines[-1]["last_command_t"]
    assert kill_t - 0.2 < last_cmd < kill_t + 0.1  # setpoints were arriving at 20 Hz until the kill
    assert all(x["last_command_t"] == last_cmd for x in lines if x["t"] >= last_cmd)
    stop = next(x for x in lines if x["t"] >= last_cmd and x["command"] == 0.0)
    i = lines.index(stop)
    prev = lines[i - 1]
    assert prev["command"] != 0.0 and not prev["watchdog_tripped"]
    assert stop["watchdog_tripped"] and not stop["estopped"]
    print(f"kill -9 at {kill_t:.3f} s, last setpoint {last_cmd:.3f} s, motor stopped {stop['t']:.3f} s: "
          f"{(stop['t'] - last_cmd) * 1000:.0f} ms after the last setpoint (RWD {last['rwd_ms']} ms, "
          f"tick {tick * 1000:.0f} ms), {(stop['t'] - kill_t) * 1000:.0f} ms after the kill")
    # the first tick past the RWD stopped the motor: within RWD + one world tick of the last setpoint
    assert stop["due"] - last_cmd <= rwd_s + tick + 1e-6
    assert stop["t"] - kill_t <= rwd_s + tick + (stop["t"] - stop["due"]) + max(0.0, last_cmd - kill_t) + 1e-6
    assert stop["t"] - last_cmd > rwd_s  # and not before: the controller waited out its watchdog
    # the motor ramps down and stays stopped; the slide stays where it came to rest
    rest = [x for x in after if x["t"] > stop["t"] + 0.3]
    assert rest and all(x["command"] == 0.0 and x["speed_mps"] == 0.0 for x in rest)
    assert len({x["position_m"] for x in rest}) == 1
    assert 0.3 < rest[0]["position_m"] < 1.0  # mid-stroke
