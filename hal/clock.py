"""The one clock everything asks.

All waiting goes through asyncio (``asyncio.sleep``/``asyncio.timeout``) and all stamping through
``Clock.now()``, which reads the running loop's own time. So a loop whose time is virtual (see
``idrive.vtime``) makes the whole daemon, simulator and tests run on virtual time with no other
change: a day of field work runs in seconds.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable


def grid_after(t: float, period: float) -> float:
    """The first instant strictly after ``t`` on the grid of whole multiples of ``period``.

    Periodic work started at arbitrary moments wakes the loop at arbitrary phases: on the tablet each
    wake-up costs about as much as a small callback (this 2-core VM: ~60-120 µs of CPU, an empty
    50 Hz asyncio timer alone 0.6 % of a core). Work of one period, or of its multiples, started on
    this grid wakes the loop once per period for all of it (``idrive.bench.wakefloor`` measures what the wake-ups
    alone cost)."""
    n = math.floor(t / period) + 1.0
    g = n * period
    return g if g > t else (n + 1.0) * period  # t on the grid, t / period a hair under a whole number


WATCH_GRID_S = 0.02  # the serial ports' and the CAN drain's default read period (the loop's busiest grid)


async def sleep_to_grid(period: float) -> None:
    """Until the running loop's next instant on the grid of ``period``: periodic work on a loop with no
    ``Clock`` (the daemon's front) wakes with the rest of that loop's work on the same grid."""
    loop = asyncio.get_running_loop()
    await asyncio.sleep(grid_after(loop.time(), period) - loop.time())


class Clock:
    """Seconds since the clock was started, on the running loop's time base.

    ``wall_epoch`` maps clock time to Unix time for the recording (``to_unix_ns``). In a
    simulation it is fixed by the config so that recordings are reproducible.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None, wall_epoch: float | None = None) -> None:
        self._loop = loop or asyncio.get_running_loop()
        self._t0 = self._loop.time()
        self.wall_epoch = time.time() if wall_epoch is None else wall_epoch

    def now(self) -> float:
        return self._loop.time() - self._t0

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, t - self.now()))

    async def sleep_on_grid(self, t: float, grid: float = WATCH_GRID_S) -> None:
        """Until the first instant of the loop's grid at or after ``t``: a watchdog's deadline looked at
        in the wake-up the ports' reads share, at most one grid period late, not in a wake-up of its own."""
        loop = self._loop
        await asyncio.sleep(max(0.0, grid_after(t + self._t0 - 1e-9, grid) - loop.time()))

    def next_on_grid(self, period: float) -> float:
        """The next instant on the loop's grid of ``period`` (``grid_after`` of the loop's own time,
        which the serial ports read on too), in this clock's time."""
        return grid_after(self._loop.time(), period) - self._t0

    def to_unix_ns(self, t: float) -> int:
        return int((self.wall_epoch + t) * 1e9)

    def stamp_parts(self) -> tuple[Callable[[], float], float, float]:
        """(the loop's time, this clock's start on it, its wall epoch): for a hot path that stamps every
        message, ``int((epoch + (time() - start)) * 1e9)`` is ``to_unix_ns(now())``, the same float
        operations, without the two calls."""
        return self._loop.time, self._t0, self.wall_epoch
