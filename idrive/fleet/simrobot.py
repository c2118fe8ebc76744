"""One simulated robot of ``idrive fleet simulate``: ``idrive run``'s daemon on a paced virtual clock.

``idrive run --sim-speed`` sleeps ``timeout / speed`` before every timer, and the kernel's poll
sleeps at least a millisecond: with some 70 timers per simulated second a daemon then runs at about
14x whatever speed it is asked for. A fleet needs its robots on one pace, so here the loop keeps a
schedule instead: virtual time may run ahead of ``speed`` x real time only by what it sleeps off, and
a robot that fell behind (a loaded CPU) catches up without sleeping. Everything else is the daemon
as ``idrive run`` starts it (``idrive.daemon.service.Daemon``), on the simulated devices only.
"""

from __future__ import annotations

import argparse
import asyncio
import selectors
import sys
import time
from typing import Any

from idrive.vtime import VirtualTimeLoop


class _PacedSelector(selectors.DefaultSelector):
    def __init__(self) -> None:
        super().__init__()
        self.loop: PacedLoop | None = None

    def select(self, timeout: float | None = None) -> list[Any]:
        loop = self.loop
        assert loop is not None
        ready = super().select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None or loop.inflight:
            ready = super().select(None if timeout is None else min(timeout / loop.pace, 0.05))
            return ready
        due = loop.v0 + (time.monotonic() - loop.r0) * loop.pace  # where the schedule has virtual time now
        ahead = loop.time() + timeout - due
        if ahead > 0:
            t0 = time.monotonic()
            ready = super().select(ahead / loop.pace)
            if ready:
                loop.advance(min(timeout, max(0.0, loop.v0 + (time.monotonic() - loop.r0) * loop.pace
                                              - loop.time())))
                del t0
                return ready
        loop.advance(timeout)
        return []


class PacedLoop(VirtualTimeLoop):
    """A VirtualTimeLoop held to ``pace`` simulated seconds per real second, on average."""

    def __init__(self, pace: float) -> None:
        super().__init__(speed=None)
        selector = _PacedSelector()
        selector.loop = self
        old = self._selector  # type: ignore[has-type]
        for key in list(old.get_map().values()):  # the loop's own wake-up pipe
            selector.register(key.fileobj, key.events, key.data)
            old.unregister(key.fileobj)
        old.close()
        self._selector = selector
        self.pace = pace
        self.speed = pace  # what the daemon's front reads to scale its network timeouts
        self.r0 = time.monotonic()
        self.v0 = self.time()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m idrive.fleet.simrobot")
    p.add_argument("--config", required=True)
    p.add_argument("--speed", type=float, required=True)
    args = p.parse_args(argv)
    from idrive.config import load_config
    from idrive.daemon.service import Daemon, all_simulated, configure_logging, socket_path_for
    from idrive.errors import InputError

    try:
        cfg = load_config(args.config)
        if not all_simulated(cfg) or not 0 < args.speed <= 1000:
            raise InputError("simrobot", ["every device on the sim backend, and 0 < --speed <= 1000"])
    except InputError as exc:
        print(exc.report(), file=sys.stderr)
        return 2
    configure_logging()
    daemon = Daemon(cfg, socket_path_for(cfg))
    with asyncio.Runner(loop_factory=lambda: PacedLoop(args.speed)) as runner:
        return int(runner.run(daemon.main()))


if __name__ == "__main__":
    sys.exit(main())
