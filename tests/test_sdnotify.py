"""sd_notify on a test NOTIFY_SOCKET: READY after the HAL self-test, STATUS, STOPPING, and WATCHDOG
pings that come from the supervisor's tick and stop when it is blocked or a health check fails."""

from __future__ import annotations

import asyncio
import itertools
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from idrive.control._state import Event
from idrive.daemon.sdnotify import Notifier, sd_notify, watchdog_interval
from idrive.daemon.service import Daemon
from tests.daemon_helpers import run_in_process, sim_cfg


def receiver(addr: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + addr[1:] if addr.startswith("@") else addr)
    s.setblocking(False)
    return s


def recv_all(s: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(s.recv(4096).decode())
        except BlockingIOError:
            return out


@pytest.mark.parametrize("kind", ["path", "abstract"])
def test_sd_notify_path_and_abstract(tmp_path: Path, kind: str) -> None:
    addr = str(tmp_path / "notify.sock") if kind == "path" else f"@idrive-test-{os.getpid()}-{time.time_ns()}"
    r = receiver(addr)
    try:
        assert sd_notify("READY=1\nSTATUS=IDLE", {"NOTIFY_SOCKET": addr})
        assert recv_all(r) == ["READY=1\nSTATUS=IDLE"]
    finally:
        r.close()
    assert not sd_notify("READY=1", {})  # outside systemd: a no-op
    assert not sd_notify("READY=1", {"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})  # never raises


def test_watchdog_interval_is_half_of_watchdog_usec_and_for_our_pid_only() -> None:
    assert watchdog_interval({"WATCHDOG_USEC": "5000000"}) == 2.5
    assert watchdog_interval({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(os.getpid())}) == 2.5
    assert watchdog_interval({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval({}) is None and watchdog_interval({"WATCHDOG_USEC": "x"}) is None
    n = Notifier({})
    assert not n.enabled and n.send("READY=1") is False


def test_daemon_notifies_ready_status_watchdog_stopping(tmp_path: Path) -> None:
    addr = str(tmp_path / "notify.sock")
    r = receiver(addr)
    env = {"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "1000000"}
    got: list[tuple[float, str, bool]] = []  # (time, message, supervisor ready when received)

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.sup is not None
        sup = d.sup

        async def poll(seconds: float) -> None:
            end = sup.now() + seconds
            while sup.now() < end:
                got.extend((sup.now(), m, sup.ready) for m in recv_all(r))
                await asyncio.sleep(0.01)

        await poll(5.0)
        healthy = sum(1 for _, m, _ in got if m == "WATCHDOG=1")
        sup.dispatch(Event.ESTOP, reason="test stop")
        await poll(1.0)
        d.notifier.add_check("recorder alive", lambda: False)  # a critical part died: no more pings
        n0 = sum(1 for _, m, _ in got if m == "WATCHDOG=1")
        await poll(3.0)
        n1 = sum(1 for _, m, _ in got if m == "WATCHDOG=1")
        return {"healthy": healthy, "during_failure": n1 - n0, "withheld": dict(d.notifier.withheld)}

    try:
        out = run_in_process(sim_cfg(), tmp_path / "d.sock", scenario, env=env)
        got.extend((0.0, m, True) for m in recv_all(r))  # what came during the stop
    finally:
        r.close()
    msgs = [m for _, m, _ in got]
    ready = [i for i, m in enumerate(msgs) if m.startswith("READY=1")]
    assert len(ready) == 1
    assert all(rdy for _, m, rdy in got if m.startswith("READY=1"))  # only after the HAL self-test
    assert msgs[0] == "STATUS=waiting for devices (HAL self-test)"
    assert not any(m == "WATCHDOG=1" for m in msgs[:ready[0]])
    assert 9 <= out["healthy"] <= 11  # every 0.5 s for 5 s (WATCHDOG_USEC / 2)
    assert "STATUS=ESTOP: test stop" in msgs
    assert out["during_failure"] == 0 and out["withheld"]["recorder alive"] >= 5
    assert msgs[-1].startswith("STOPPING=1\nSTATUS=stopping")


def test_watchdog_pings_stop_while_the_tick_is_blocked(tmp_path: Path) -> None:
    """Real time: a hook that blocks the tick (and so the loop) for 0.8 s leaves a gap in the pings."""
    addr = str(tmp_path / "notify.sock")
    r = receiver(addr)
    r.setblocking(True)
    r.settimeout(0.05)
    stamps: list[float] = []
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            try:
                if r.recv(4096) == b"WATCHDOG=1":
                    stamps.append(time.monotonic())
            except TimeoutError:
                continue

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    env = {"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000"}  # a ping every 0.1 s
    cfg = sim_cfg(**{"daemon.tick_hz": 50.0})
    marks: dict[str, float] = {}

    async def main() -> None:
        d = Daemon(cfg, tmp_path / "d.sock", env=env)
        task = asyncio.get_running_loop().create_task(d.main())
        while d.sup is None or not d.notifier.ready_sent:
            await asyncio.sleep(0.01)
        await asyncio.sleep(1.0)
        blocked = {"done": False}

        def block(sup: Any) -> None:
            if not blocked["done"]:
                blocked["done"] = True
                marks["t0"] = time.monotonic()
                time.sleep(0.8)  # the tick is stuck in a blocking call
                marks["t1"] = time.monotonic()

        d.sup.on_tick.insert(0, block)
        await asyncio.sleep(1.5)
        d.request_stop("test over")
        assert await task == 0

    try:
        asyncio.run(main())
    finally:
        done.set()
        thread.join(2)
        r.close()
    before = [t for t in stamps if t < marks["t0"]]
    during = [t for t in stamps if marks["t0"] + 0.01 < t < marks["t1"]]
    after = [t for t in stamps if t > marks["t1"]]
    assert len(before) >= 7 and during == [] and len(after) >= 5
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert max(gaps) >= 0.75 and sorted(gaps)[len(gaps) // 2] < 0.15
