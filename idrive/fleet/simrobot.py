"""One simulated robot of ``idrive fleet simulate``: ``idrive run``'s daemon on a paced virtual clock.

A fleet needs its robots on one pace: the loop (``idrive.vtime.VirtualTimeLoop`` with ``speed``)
keeps a schedule, virtual time running ahead of ``speed`` x real time only by what it sleeps off, and
a robot that fell behind (a loaded CPU) catching up without sleeping. Everything else is the daemon
as ``idrive run`` starts it (``idrive.daemon.service.Daemon``), on the simulated devices only.
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from idrive.vtime import VirtualTimeLoop


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m idrive.fleet.simrobot")
    p.add_argument("--config", required=True)
    p.add_argument("--speed", type=float, required=True)
    args = p.parse_args(argv)
    from idrive.config import load_config
    from idrive.daemon.service import Daemon, all_simulated, socket_path_for
    from idrive.errors import InputError
    from idrive.logsetup import configure_logging

    try:
        cfg = load_config(args.config)
        if not all_simulated(cfg) or not 0 < args.speed <= 1000:
            raise InputError("simrobot", ["every device on the sim backend, and 0 < --speed <= 1000"])
    except InputError as exc:
        print(exc.report(), file=sys.stderr)
        return 2
    configure_logging()
    daemon = Daemon(cfg, socket_path_for(cfg))
    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(args.speed)) as runner:
        return int(runner.run(daemon.main()))


if __name__ == "__main__":
    sys.exit(main())
