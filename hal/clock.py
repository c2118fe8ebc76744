"""The one clock everything asks.

All waiting goes through asyncio (``asyncio.sleep``/``asyncio.timeout``) and all stamping through
``Clock.now()``, which reads the running loop's own time. So a loop whose time is virtual (see
``idrive.vtime``) makes the whole daemon, simulator and tests run on virtual time with no other
change: a day of field work runs in seconds.
"""

from __future__ import annotations

import asyncio
import time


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

    def to_unix_ns(self, t: float) -> int:
        return int((self.wall_epoch + t) * 1e9)
