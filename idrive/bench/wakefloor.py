"""The floor under the daemon's CPU figure: what a process costs that only wakes on the daemon's
read grid and looks at its ports, doing nothing with what it reads.

The daemon's goal is 1 % of a core idle. On a VM a wake-up is dear (the sleep, the timer, the cold caches
after it), so part of that 1 % is spent before a single byte is decoded. This measures that part
on the machine the bench runs on, in the daemon's own shape: one asyncio loop woken on the
``hal.clock.WATCH_GRID_S`` grid, one non-blocking ``os.read`` per device port (the Roboteq, the
VN-100, the Trimble and the SLCAN adapter: four), nothing decoded, nothing recorded. The ports are
pipes nobody writes to, so every read is the same empty one. Run it on the tablet beside the
daemon's figure to see how much of the daemon's CPU is its work and how much the grid's.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from typing import Any

from hal.clock import WATCH_GRID_S

PORTS = 4


async def _grid_loop(seconds: float, grid: float, ports: int) -> int:
    pipes = [os.pipe() for _ in range(ports)]
    readers = [r for r, _ in pipes]
    for r in readers:
        os.set_blocking(r, False)
    loop = asyncio.get_running_loop()
    t = loop.time()
    end = t + seconds
    ticks = 0
    try:
        while t < end:
            t += grid
            await asyncio.sleep(max(0.0, t - loop.time()))
            for r in readers:
                try:  # noqa: SIM105 — suppress() would add its own cost to the floor
                    os.read(r, 65536)
                except BlockingIOError:
                    pass
            ticks += 1
    finally:
        for r, w in pipes:
            os.close(r)
            os.close(w)
    return ticks


def _child(seconds: float, grid: float, ports: int) -> dict[str, Any]:
    asyncio.run(_grid_loop(0.5, grid, ports))  # warm: imports, first allocations
    c0, w0 = time.process_time(), time.monotonic()
    ticks = asyncio.run(_grid_loop(seconds, grid, ports))
    cpu, wall = time.process_time() - c0, time.monotonic() - w0
    return {"pct": round(100.0 * cpu / wall, 2), "us_per_wake": round(1e6 * cpu / max(1, ticks), 1),
            "wakes_per_s": round(ticks / wall, 1), "grid_s": grid, "ports": ports}


def bench_grid_floor(seconds: float = 8.0, grid: float = WATCH_GRID_S, ports: int = PORTS) -> dict[str, Any]:
    """The floor, measured in a fresh process (as the daemon is one) so the bench's own threads do
    not count."""
    from idrive.config import ROOT

    proc = subprocess.run([sys.executable, "-m", "idrive.bench.wakefloor", "--child", str(seconds), str(grid),
                           str(ports)], capture_output=True, text=True, timeout=seconds + 60, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["no output"])[-1]}
    return dict(json.loads(proc.stdout))


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        print(json.dumps(_child(float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))))
    else:
        print(json.dumps(bench_grid_floor(), indent=1))
