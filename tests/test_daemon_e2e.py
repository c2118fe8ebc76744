"""End to end: ``idrive run`` as a subprocess on the simulated robot, driven over its socket."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from idrive.config import AppConfig, DeviceConfig, DevicesConfig
from idrive.daemon.ctl import Client, CtlError
from idrive.daemon.service import run_daemon
from idrive.errors import InputError
from tests.daemon_helpers import ROOT, DaemonProcess, fast_config

SHORT = [{"maneuver": "straight", "cycles": 1, "stroke_m": 0.3}]


def ctl(sock: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "idrive.cli", "ctl", "--socket", str(sock), *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=30)


async def wait_status(c: Client, pred: Any, timeout: float = 30.0) -> dict[str, Any]:
    """Poll status (each call also renews this client's lease) until ``pred(status)``."""
    t0 = time.monotonic()
    while True:
        st = await c.call("status")
        if pred(st):
            return st
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out; last status {st}")
        await asyncio.sleep(0.05)


def drain(c: Client) -> list[dict[str, Any]]:
    out = []
    while not c.notifications.empty():
        out.append(c.notifications.get_nowait()["params"])
    return out


def test_mission_estop_mid_stroke_refuse_reset_new_mission(tmp_path: Path) -> None:
    sock = tmp_path / "idrive.sock"
    d = DaemonProcess(fast_config(tmp_path), sock)
    try:
        d.wait_socket()

        async def scenario() -> dict[str, Any]:
            out: dict[str, Any] = {}
            c = await Client.connect(sock)
            await wait_status(c, lambda s: s["ready"])
            await c.call("subscribe", {"topics": ["/slide/telemetry", "/fsm/transition"], "max_rate_hz": None})
            out["start"] = await c.call("mission.start", {"name": "first", "steps": SHORT})
            await wait_status(c, lambda s: s["phase"] == "contracting")
            await asyncio.sleep(0.5)
            moving = await c.call("status")
            out["moving_speed"] = moving["slide_speed_mps"]
            out["estop"] = await c.call("estop", {"reason": "person in the row"})
            await asyncio.sleep(0.5)
            drain(c)
            await asyncio.sleep(1.0)
            after = [n["msg"] for n in drain(c) if n["topic"] == "/slide/telemetry"]
            out["after_speeds"] = {m["speed_mps"] for m in after}
            out["after_positions"] = (after[0]["position_m"], after[-1]["position_m"])
            out["status_estop"] = await c.call("status")
            for method, params in [("mission.start", {"steps": SHORT}), ("maneuver.straight", {"cycles": 1}),
                                   ("slide.move", {"position_m": 0.5}), ("mission.resume", {})]:
                with pytest.raises(CtlError) as info:
                    await c.call(method, params)
                out.setdefault("refused", []).append((info.value.code, info.value.message))
            out["ctl_refused"] = await asyncio.to_thread(ctl, sock, "mission.start", "steps=" + json.dumps(SHORT))
            out["reset"] = await c.call("estop.reset")
            out["start2"] = await c.call("mission.start", {"name": "second", "steps": SHORT})
            t0 = time.monotonic()
            out["final"] = await wait_status(c, lambda s: s["state"] != "RUNNING", timeout=60)
            out["second_s"] = time.monotonic() - t0
            trans = [n["msg"] for n in drain(c) if n["topic"] == "/fsm/transition"]
            out["done"] = [t for t in trans if t["table"] == "supervisor" and t["event"] == "mission_done"]
            await c.close()
            return out

        out = asyncio.run(scenario())
    finally:
        code = d.stop()
    assert out["start"] == {"state": "RUNNING", "phase": "prepare", "mission": "first"}
    assert out["moving_speed"] < -0.05  # contracting: the slide moves to the back
    assert out["estop"] == {"state": "ESTOP", "reasons": ["person in the row"]}
    assert out["after_speeds"] == {0.0}
    assert out["after_positions"][0] == out["after_positions"][1]  # stopped mid-stroke, and stays put
    assert 0.85 < out["after_positions"][0] < 1.1
    st = out["status_estop"]
    assert (st["state"], st["reasons"], st["slide_speed_mps"], st["mission"]) == \
        ("ESTOP", ["person in the row"], 0.0, None)
    assert out["refused"] == [(-32000, "not allowed in ESTOP: reset first")] * 4
    assert out["ctl_refused"].returncode == 1
    assert out["ctl_refused"].stderr.strip() == "error -32000: not allowed in ESTOP: reset first"
    assert out["reset"]["state"] == "IDLE"
    assert out["start2"]["mission"] == "second"
    assert out["final"]["state"] == "IDLE" and out["final"]["reasons"] == []
    assert len(out["done"]) == 1 and out["done"][0]["to_state"] == "IDLE"
    assert out["second_s"] < 30
    assert code == 0, d.output()
    assert not sock.exists()
    logs = d.log_lines()
    events = [x["event"] for x in logs]
    # the recording (on by default) begins just before "starting", so that it holds the start too
    assert events[:2] == ["recording", "starting"], events[:3]
    assert "ready" in events and events[-1] == "stopped"
    assert logs[-1]["code"] == 0
    assert all(line.startswith("{") for line in d.output().splitlines() if line.strip())  # JSON lines only


def test_ctl_exit_codes_and_sigint(tmp_path: Path) -> None:
    sock = tmp_path / "idrive.sock"
    unreachable = ctl(tmp_path / "none.sock", "status")
    assert unreachable.returncode == 5 and "is `idrive run` running?" in unreachable.stderr
    d = DaemonProcess(fast_config(tmp_path), sock)
    try:
        d.wait_socket()
        ok = ctl(sock, "version", "--compact")
        bad = ctl(sock, "maneuver.straight", "cycles=abc")
        unknown = ctl(sock, "fly")
        usage = ctl(sock, "estop", "oops")
        watch = subprocess.run([sys.executable, "-c", (
            "import asyncio, io, sys; from idrive.daemon.ctl import Client, watch\n"
            "async def m():\n"
            f"    c = await Client.connect({str(sock)!r}); out = io.StringIO()\n"
            "    await watch(c, out, once=True); print(out.getvalue()); await c.close()\n"
            "asyncio.run(m())")], cwd=ROOT, capture_output=True, text=True, timeout=30)
        d.proc.send_signal(2)  # SIGINT: the same safe stop as SIGTERM
        code = d.proc.wait(15)
    finally:
        d.stop()
    assert ok.returncode == 0 and json.loads(ok.stdout)["api"] == 1
    assert bad.returncode == 1 and bad.stderr.startswith("error -32602: Invalid params: cycles: Input should be")
    assert unknown.returncode == 1 and "-32601" in unknown.stderr
    assert usage.returncode == 2
    assert watch.returncode == 0 and "IDLE" in watch.stdout
    assert code == 0


def test_hidden_sim_speed_runs_the_daemon_on_virtual_time(tmp_path: Path) -> None:
    sock = tmp_path / "idrive.sock"
    cfg = tmp_path / "plain.toml"
    cfg.write_text("[sim]\nseed = 1\n", encoding="utf-8")  # the default, paper-speed simulated robot
    d = DaemonProcess(cfg, sock, extra_args=["--sim-speed", "20"])
    try:
        d.wait_socket()
        time.sleep(0.3)

        async def two_statuses() -> tuple[float, float]:
            # one connection, in this process: the wall time between the two replies is the daemon's,
            # not a ctl process's start-up (which took seconds with two suites side by side)
            c = await Client.connect(sock)
            try:
                a = await c.call("status")
                w0 = time.monotonic()
                await asyncio.sleep(1.0)
                b = await c.call("status")
                return b["t"] - a["t"], time.monotonic() - w0
            finally:
                await c.close()

        simulated, wall = asyncio.run(two_statuses())
    finally:
        code = d.stop()
    assert code == 0
    # ~20 simulated seconds per wall second on a quiet machine; on a loaded one the simulation may
    # fall behind its cap, but on real time it would be 1.0
    assert simulated / wall > 2.0, (simulated, wall)


def test_sim_speed_is_refused_for_real_hardware(tmp_path: Path) -> None:
    cfg = AppConfig(devices=DevicesConfig(slide=DeviceConfig(backend="roboteq")))
    with pytest.raises(InputError) as info:
        run_daemon(cfg, tmp_path / "s.sock", sim_speed=5.0)
    assert info.value.errors == ["only valid when every device uses the sim backend (real hardware runs on real time)"]
    assert not (tmp_path / "s.sock").exists()
