"""``idrive``: the command line. Every failure a user can cause ends in one clear message and a
non-zero exit, never a traceback (set IDRIVE_DEBUG=1 to see one). The exit codes are one table for
every verb (``idrive.errors.Exit``), printed at the end of every ``--help``; every numeric argument
is range-checked before any work starts (``idrive.console.args``)."""

from __future__ import annotations

import argparse
import errno
import importlib
import io
import json
import os
import sys
from collections.abc import Sequence
from typing import Any, ClassVar, TextIO, cast

from hal.errors import HalError
from idrive import ROOT
from idrive.console.args import Parser, number, seed, with_exit_table, writable_file
from idrive.errors import Exit, InputError

# An OSError with one of these is a path the user gave that is not usable: bad input, not a failure.
_PATH_ERRNOS = {errno.ENOENT, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR, errno.EROFS,
                errno.ENAMETOOLONG, errno.ELOOP, errno.EEXIST}

# Modules that add their own subcommands: each has ``add_commands(subparsers)``. One line per
# capability, so the CLI grows without every feature editing this file.
PLUGINS = [
    "idrive.review.cli",  # idrive log ..., idrive calibrate
    "idrive.daemon.cli",  # idrive run, idrive ctl
    "idrive.bench.soak_cli",  # idrive soak
    "idrive.fleet.cli",  # idrive fleet run / simulate / bench
    "idrive.review.field_cli",  # idrive field import / export
]


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    ov: dict[str, Any] = {}
    if getattr(args, "seed", None) is not None:
        ov["sim.seed"] = args.seed
    return ov


def cmd_config_check(args: argparse.Namespace) -> int:
    from idrive.config import DEVICES, load_config

    cfg = load_config(args.file)
    if cfg.devices.simulate_missing and cfg.devices.hardware():
        simulated = [n for n in DEVICES if n not in cfg.devices.model_fields_set]
        if simulated:
            print(f"note: simulated on purpose (devices.simulate_missing): {', '.join(simulated)}", file=sys.stderr)
    if not args.strict:
        print("ok")
        return Exit.OK
    from idrive.config.preflight import run_probes

    probes = run_probes(cfg)
    for pr in probes:
        print(pr.line())
    bad = [pr for pr in probes if not pr.ok]
    if bad:
        print(f"{len(bad)} of {len(probes)} missing or unusable: "
              + ", ".join(f"{pr.target} ({pr.fields[0]})" for pr in bad), file=sys.stderr)
        return Exit.CHECK
    print("ok" if probes else "ok (nothing to open: every device simulated, no log_dir or socket)")
    return Exit.OK


def cmd_config_schema(args: argparse.Namespace) -> int:
    from idrive.config.doc import json_schema, markdown

    if args.markdown:
        sys.stdout.write(markdown())
    else:
        print(json.dumps(json_schema(), indent=2))
    return Exit.OK


def cmd_fsm(args: argparse.Namespace) -> int:
    from idrive.control import fsm_doc

    if args.format in ("markdown", "both"):
        print(fsm_doc.markdown())
    if args.format == "mermaid":
        print(fsm_doc.mermaid())
    elif args.format == "both":
        for diagram in fsm_doc.mermaid_diagrams():
            print(f"```mermaid\n{diagram}\n```\n")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from idrive.bench.simulate import simulate
    from idrive.config import load_config
    from idrive.control.mission import load_mission

    cfg = load_config(args.config, _overrides(args))
    mission = load_mission(args.mission, cfg.robot.stroke_m)
    faults = None
    if getattr(args, "faults", None):
        from sim_backends.faults import FaultScheduleError, load_faults

        try:
            faults = load_faults(args.faults)
        except FaultScheduleError as exc:
            raise InputError(exc.source, exc.errors) from None
    # the truth on the bus (it changes nothing in the run): its figures beside the estimate's
    try:
        result = simulate(cfg, mission, speed=args.speed, log_path=args.log, faults=faults, truth=True)
    except InputError as exc:  # the mission refused where the robot stands: name the file
        raise InputError(args.mission, exc.errors) from None
    if args.log:
        result = _as_recorded(result, args.log)
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        from idrive.bench.demo import print_summary

        print_summary(result)
    return Exit.OK if result["final_state"] == "IDLE" and not result["faults"] else Exit.MISSION


def _as_recorded(result: dict[str, Any], path: str) -> dict[str, Any]:
    """With ``--log``, the run's figures as ``idrive log info`` computes them from the file, so the two
    agree to the last digit: the recording keeps each quantity at its stated precision (0.1 mm,
    0.001°...; ``idrive.recording.codec``), and the same code over the same numbers gives the same
    figures. A file that did not keep every message (recorder down, dropped) keeps the run's own."""
    from idrive.review.logs import info

    rec = info(path)
    if not rec["complete"] or rec.get("partial") or rec["dropped"]:
        return result
    figures: dict[str, Any] = rec["summary"]
    return {**result, **figures}


def cmd_paper(args: argparse.Namespace) -> int:
    from idrive.bench.paper import cmd_paper as paper

    return paper(args)


def cmd_demo(args: argparse.Namespace) -> int:
    from idrive.bench.demo import run_demo
    from idrive.config import load_config
    from idrive.control.mission import load_mission

    cfg = load_config(args.config, _overrides(args))
    mission = load_mission(args.mission, cfg.robot.stroke_m)
    return run_demo(cfg, mission, args.speed)


def cmd_decode(args: argparse.Namespace) -> int:
    from idrive.review.decode import run_decode

    return run_decode(args.device, args.file, args.stats)


def cmd_bench(args: argparse.Namespace) -> int:
    if getattr(args, "what", "all") == "fleet":
        from idrive.fleet.cli import cmd_bench as fleet_bench

        return fleet_bench(args)
    if getattr(args, "what", "all") == "nav":
        from idrive.bench.nav import main as nav_main

        return nav_main(args)
    from idrive.bench.figures import main as bench_main

    return bench_main(args)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("idrive")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="idrive", description="Interlock-drive robot daemon and tools")
    p.add_argument("--version", action="version", version=f"idrive {_version()}",
                   help="print the installed version and exit")
    sub = p.add_subparsers(dest="command", required=True)

    cfg = sub.add_parser("config", help="configuration tools")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True)
    chk = cfg_sub.add_parser("check", help="validate a config file: prints ok, or every error (exit 2)")
    chk.add_argument("file", help="the TOML config to check")
    chk.add_argument("--strict", action="store_true",
                     help="also open the serial ports, CAN channels, TCP endpoints, socket directory and log_dir "
                          "it names, here and now; exit 4 naming each one missing")
    chk.set_defaults(fn=cmd_config_check)
    sch = cfg_sub.add_parser("schema", help="print the config's JSON Schema (every key, type, default, range)")
    sch.add_argument("--markdown", action="store_true", help="the markdown reference instead (docs/config.md)")
    sch.set_defaults(fn=cmd_config_schema)

    f = sub.add_parser("fsm", help="print the state tables")
    f.add_argument("--format", choices=["markdown", "mermaid", "both"], default="both",
                   help="markdown tables, a mermaid diagram, or both (default)")
    f.set_defaults(fn=cmd_fsm)

    s = sub.add_parser("simulate", help="run a mission on the simulated robot, as fast as possible")
    s.add_argument("mission", help="a mission file (configs/missions/*.toml)")
    s.add_argument("--config", default=None, help="the config file (default: the built-in simulated robot)")
    s.add_argument("--seed", type=seed(), default=None, help="the simulated world's seed (0 .. 2^63-1)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--log", type=writable_file, default=None, metavar="FILE.mcap", help="record every message to MCAP")
    s.add_argument("--speed", type=number(gt=0, le=1e6), default=None,
                   help="simulated seconds per wall second, > 0 (default: as fast as possible)")
    s.add_argument("--faults", default=None, metavar="FILE.toml", help="inject the [[fault]] schedule of this file")
    s.set_defaults(fn=cmd_simulate)

    d = sub.add_parser("demo", help="watch the simulated robot drive demo.toml")
    d.add_argument("--mission", default=str(ROOT / "configs" / "missions" / "demo.toml"),
                   help="the mission file to drive (default: configs/missions/demo.toml)")
    d.add_argument("--config", default=None, help="the config file (default: the built-in simulated robot)")
    d.add_argument("--seed", type=seed(), default=None, help="the simulated world's seed (0 .. 2^63-1)")
    d.add_argument("--speed", type=number(gt=0, le=1e5), default=60.0, help="simulated seconds per wall second, > 0")
    d.set_defaults(fn=cmd_demo)

    dc = sub.add_parser("decode", help="decode a device byte capture to JSON lines")
    dc.add_argument("device", help="roboteq | vn100 | nmea | gsof | la25")
    dc.add_argument("file", nargs="?", default="-", help="capture file, or - for stdin")
    dc.add_argument("--stats", action="store_true", help="print counts and throughput instead")
    dc.set_defaults(fn=cmd_decode)

    b = sub.add_parser("bench", help="print performance figures (nav: the pose and rows against the truth)")
    b.add_argument("what", nargs="?", default="all", choices=["all", "abuse", "nav", "fleet"],
                   help="all: every performance figure; abuse: hostile clients against idrive run on the real "
                        "drivers; nav: the estimator and row benchmark (minutes); fleet: the fleet e-stop over MQTT "
                        "(idrive fleet bench)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="shorter runs: rougher figures, for a smoke test")
    b.add_argument("--seconds", type=number(gt=0, le=3600), default=None,
                   help="abuse: seconds per attack (default 10, quick 3)")
    b.add_argument("--seeds", type=number(integer=True, ge=1, le=100), default=None,
                   help="nav: seeds per heading (default 5)")
    b.add_argument("--length-m", type=number(gt=0, le=10_000), default=None, help="nav: row length (default 100)")
    b.add_argument("--jobs", type=number(integer=True, ge=1, le=64), default=None,
                   help="nav: runs in parallel (default: the CPUs)")
    b.set_defaults(fn=cmd_bench)
    pp = sub.add_parser("paper", help="the paper's figures next to the simulator's, and energy per soil")
    pp.add_argument("--seed", type=seed(), default=1, help="the simulated world's seed (0 .. 2^63-1)")
    pp.add_argument("--json", action="store_true", help="print one JSON object")
    pp.set_defaults(fn=cmd_paper)
    for name in PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # that capability is not installed in this tree
            raise
        module.add_commands(sub)
    return with_exit_table(p)


class _ConsoleFrom:
    """structlog's last processor for the tools: render events of ``level`` and above to stderr and
    drop the rest. Last, so that the recorder's tap (inserted before it) still puts every INFO event
    of a simulated run on ``/log``, while stdout stays the command's own (``simulate --json``)."""

    ORDER: ClassVar[dict[str, int]] = {"debug": 10, "info": 20, "warning": 30, "warn": 30, "error": 40,
                                       "critical": 50, "exception": 40}

    def __init__(self, level: int) -> None:
        import structlog

        self.level = level
        self.render = structlog.dev.ConsoleRenderer(colors=False)

    def __call__(self, logger: Any, method: str, event: Any) -> Any:
        import structlog

        if self.ORDER.get(str(event.get("level", method)), 20) < self.level:
            raise structlog.DropEvent
        return self.render(logger, method, event)


def _tool_logging() -> None:
    """Logging for every verb but the daemon (``idrive run`` configures its JSON journal itself)."""
    import logging

    import structlog

    level = logging.DEBUG if os.environ.get("IDRIVE_DEBUG") else logging.ERROR
    structlog.configure(processors=[structlog.processors.add_log_level,
                                    structlog.processors.TimeStamper(fmt="%H:%M:%S", utc=True),
                                    _ConsoleFrom(level)],
                        wrapper_class=structlog.make_filtering_bound_logger(logging.INFO),
                        logger_factory=lambda *_a: structlog.PrintLogger(cast(TextIO, _Stderr())),
                        cache_logger_on_first_use=False)


class _Stderr(io.TextIOBase):
    """Whatever ``sys.stderr`` is when a line is written (not when logging was set up)."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error argparse has printed (2): a code, not an exit
        return exc.code if isinstance(exc.code, int) else Exit.USAGE
    _tool_logging()
    try:
        return int(args.fn(args))
    except InputError as exc:
        print(exc.report(), file=sys.stderr)
        return Exit.USAGE
    except HalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return Exit.FAILED
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`idrive ... | head`): not an error of ours; silence the final flush
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:
        if os.environ.get("IDRIVE_DEBUG"):
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return Exit.USAGE if exc.errno in _PATH_ERRNOS else Exit.FAILED
    except Exception as exc:
        if os.environ.get("IDRIVE_DEBUG"):
            raise
        print(f"internal error: {type(exc).__name__}: {exc} (IDRIVE_DEBUG=1 shows the traceback)", file=sys.stderr)
        return Exit.INTERNAL


if __name__ == "__main__":
    sys.exit(main())
