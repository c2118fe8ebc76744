"""Helpers for the daemon tests: the daemon in-process on virtual time, or as a subprocess."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from idrive.config import AppConfig, load_config
from idrive.daemon.ctl import Client
from idrive.daemon.service import Daemon
from idrive.vtime import run_virtual

ROOT = Path(__file__).resolve().parent.parent

# The simulated robot, sped up in its physics (not in time): a 0.3 m stroke takes ~2 s, an actuator
# move ~0.5 s. These are existing [sim] fields; the daemon itself runs on the real-time loop.
FAST_SIM = """
[sim]
slide_speed_mps = 0.15
slide_accel_mps2 = 2.0
actuator_speed_mmps = 200.0
"""


def fast_config(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "daemon.toml"
    p.write_text(FAST_SIM + extra, encoding="utf-8")
    return p


def run_in_process(cfg: AppConfig, sock: Path, scenario: Callable[[Daemon], Awaitable[Any]],
                   env: dict[str, str] | None = None, speed: float | None = None) -> Any:
    """Run the daemon on a VirtualTimeLoop, wait until it is ready, run ``scenario``, stop it."""

    async def main() -> Any:
        d = Daemon(cfg, sock, env=env if env is not None else {})
        task = asyncio.get_running_loop().create_task(d.main())
        while d.server is None or d.sup is None or not d.server.listening.is_set():
            await asyncio.sleep(0.01)
            if task.done():
                return task.result()
        await d.sup.wait_ready()
        try:
            return await scenario(d)
        finally:
            d.request_stop("test over")
            code = await task
            assert code == 0

    return run_virtual(main(), speed)


async def connect(sock: Path) -> Client:
    return await Client.connect(sock)


async def raw_call(sock: Path, line: bytes) -> list[Any]:
    """One raw line in, every reply line out (until the server closes or 1 s of silence)."""
    # the daemon's own line limit (rpc.max_line_bytes) is larger than asyncio's 64 KiB default,
    # and a batch of status replies comes back as one line
    reader, writer = await asyncio.open_unix_connection(str(sock), limit=1 << 22)
    writer.write(line)
    await writer.drain()
    out = []
    try:
        while True:
            async with asyncio.timeout(1.0):
                got = await reader.readline()
            if not got:
                break
            out.append(json.loads(got))
    except TimeoutError:
        pass
    finally:
        writer.close()
        with contextlib.suppress(Exception):
            await writer.wait_closed()
    return out


class DaemonProcess:
    """``idrive run`` as a subprocess; stopped with SIGTERM (then killed) on close."""

    def __init__(self, config: Path, sock: Path, env: dict[str, str] | None = None,
                 extra_args: list[str] | None = None) -> None:
        self.sock = sock
        self.log_path = sock.parent / "daemon.out"
        self._out = open(self.log_path, "wb")  # noqa: SIM115 — closed in close()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "idrive.cli", "run", "--config", str(config), "--socket", str(sock),
             *(extra_args or [])],
            cwd=ROOT, stdout=self._out, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})},
        )

    def wait_socket(self, timeout: float = 20.0) -> None:
        t0 = time.monotonic()
        while not self.sock.exists():
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}: {self.output()}")
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"no socket after {timeout} s: {self.output()}")
            time.sleep(0.05)

    def output(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def stop(self, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        return self.proc.returncode

    def log_lines(self) -> list[dict[str, Any]]:
        lines = []
        for raw in self.output().splitlines():
            try:
                lines.append(json.loads(raw[raw.index("{"):]))
            except ValueError:
                continue
        return lines


def sim_cfg(**overrides: Any) -> AppConfig:
    return load_config(None, overrides)
