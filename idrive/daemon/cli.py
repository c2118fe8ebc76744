"""``idrive run`` and ``idrive ctl``: added to the CLI through ``idrive.cli.PLUGINS``."""

from __future__ import annotations

import argparse
from typing import Any

from idrive.console.args import number


def cmd_run(args: argparse.Namespace) -> int:
    from idrive.config import load_config
    from idrive.daemon.service import run_daemon, socket_path_for
    from idrive.logsetup import configure_logging

    cfg = load_config(args.config)
    configure_logging()
    return run_daemon(cfg, socket_path_for(cfg, args.socket), sim_speed=args.sim_speed)


def cmd_ctl(args: argparse.Namespace) -> int:
    from idrive.daemon.ctl import cmd_ctl as run

    return run(args)


def add_commands(sub: Any) -> None:
    r = sub.add_parser("run", help="run the daemon: supervisor, JSON-RPC socket, systemd notify (until SIGTERM)")
    r.add_argument("--config", default=None, help="TOML config (default: configs/sim.toml)")
    r.add_argument("--socket", default=None, help="socket path (default: daemon.socket, else "
                                                   "$RUNTIME_DIRECTORY/idrive.sock)")
    # Hidden: the simulated robot on virtual time, X simulated seconds per wall second (tests, demos).
    r.add_argument("--sim-speed", type=number(gt=0, le=1e6), default=None, help=argparse.SUPPRESS)
    r.set_defaults(fn=cmd_run)

    # options anywhere on the line (``mission.start --wait steps=...``): every verb's parser is
    # idrive.console.args.Parser, which parses intermixed
    c = sub.add_parser("ctl", help="call the daemon: idrive ctl METHOD [key=value ...] | idrive ctl watch")
    c.add_argument("--socket", default=None, help="default: $IDRIVE_SOCKET, /run/idrive/idrive.sock, "
                                                   "or idrive run's default")
    c.add_argument("--timeout", type=number(gt=0, le=3600), default=10.0,
                   help="seconds to wait for the reply, > 0 (exit 5 when none comes)")
    c.add_argument("--wait", action="store_true",
                   help="after a motion call, stay: hold its lease (heartbeats), print each state change, and "
                        "return when the motion is over (exit 3 if it ends in FAULT or ESTOP); without it ctl "
                        "returns once the daemon accepted the call, and the daemon pauses the motion when the "
                        "lease (rpc.lease_s) runs out")
    c.add_argument("--no-hold", action="store_true",
                   help="return once the call is accepted: the default now (kept for old scripts)")
    c.add_argument("--compact", action="store_true", help="one-line JSON")
    c.add_argument("--trust-uid", type=int, action="append", default=None, metavar="UID",
                   help="also trust a daemon served by this uid (root, you and the idrive user are trusted)")
    c.add_argument("method", help="e.g. status, mission.start, estop, rpc.discover; or watch")
    c.add_argument("params", nargs="*", help="key=value; values are JSON where they parse")
    c.set_defaults(fn=cmd_ctl)
