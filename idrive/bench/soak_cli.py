"""``idrive soak``: missions back to back on the simulated robot with random faults (idrive.bench.soak)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from idrive.console.args import number, seed
from idrive.errors import Exit


def cmd_soak(args: argparse.Namespace) -> int:
    from idrive.bench.soak import run_soak, run_soak_jobs
    from idrive.config import load_config
    cfg = load_config(args.config, {"sim.seed": args.seed})
    faults = args.faults if args.faults != "none" else None
    if args.jobs > 1:
        report = run_soak_jobs(args.hours, args.seed, faults, jobs=args.jobs, record=not args.no_record,
                               log_dir=args.tmp_dir)
    else:
        report = run_soak(args.hours, args.seed, faults, record=not args.no_record, cfg=cfg, log_dir=args.tmp_dir)
    print(json.dumps(report, sort_keys=True))
    return Exit.OK if report["clean"] else Exit.CHECK


def add_commands(sub: Any) -> None:
    s = sub.add_parser("soak", help="run missions back to back on the simulated robot, checking invariants")
    s.add_argument("--hours", type=number(gt=0, le=10_000), default=1.0, help="simulated hours, > 0")
    s.add_argument("--seed", type=seed(), default=1, help="0 .. 2^63-1")
    s.add_argument("--faults", choices=["random", "none"], default="none", help="inject random faults")
    s.add_argument("--config", default=None, help="the config file (default: the built-in simulated robot)")
    s.add_argument("--jobs", type=number(integer=True, ge=1, le=256), default=1,
                   help="split the hours over this many processes (robots), 1 .. 256")
    s.add_argument("--no-record", action="store_true", help="do not record to MCAP (skips that invariant)")
    s.add_argument("--tmp-dir", default=None, help="where the temporary recording goes")
    s.set_defaults(fn=cmd_soak)
    # exit 4 when an invariant broke (the report's violations say which)
