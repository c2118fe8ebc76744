"""An asyncio loop on virtual time, so the simulator runs as fast as the CPU allows.

Whenever every task is waiting on a timer, the selector advances the loop's clock to the next
timer instead of sleeping (trio's ``MockClock(autojump_threshold=0)``, looptime for asyncio). I/O
still works: the selector polls real file descriptors first, and a wait with no timer blocks on
them as usual (threads wake the loop through its self-pipe). With ``speed`` set, it sleeps
``timeout / speed`` of real time instead, so a person can watch a demo.
"""

from __future__ import annotations

import asyncio
import selectors
import time
from typing import Any


class _VirtualSelector(selectors.DefaultSelector):
    def __init__(self) -> None:
        super().__init__()
        self.loop: VirtualTimeLoop | None = None

    def select(self, timeout: float | None = None) -> list[Any]:
        loop = self.loop
        assert loop is not None
        ready = super().select(0)
        if ready or timeout == 0:
            return ready
        if loop.io_grace_s and len(self.get_map()) > 1:
            # Real devices (ptys, sockets) beside the self-pipe: give the kernel a moment to deliver
            # what was just written before jumping ahead in time.
            ready = super().select(loop.io_grace_s)
            if ready:
                return ready
        if timeout is None:
            return super().select(None)
        if loop.speed:
            t0 = time.monotonic()
            ready = super().select(timeout / loop.speed)
            if ready:
                loop.advance(min(timeout, (time.monotonic() - t0) * loop.speed))
                return ready
        loop.advance(timeout)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    def __init__(self, speed: float | None = None, start: float = 0.0, io_grace_s: float = 0.0) -> None:
        selector = _VirtualSelector()
        self._vtime = start
        self.speed = speed
        self.io_grace_s = io_grace_s
        super().__init__(selector)
        selector.loop = self

    def time(self) -> float:
        return self._vtime

    def advance(self, seconds: float) -> None:
        if seconds > 0:
            self._vtime += seconds


def run_virtual(main: Any, speed: float | None = None, io_grace_s: float = 0.0) -> Any:
    """``asyncio.run`` on virtual time."""
    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(speed, io_grace_s=io_grace_s)) as runner:
        return runner.run(main)
