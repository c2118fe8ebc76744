"""``idrive log info|plot|export|check|recover|replay`` and ``idrive calibrate``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from idrive.cliargs import writable_file
from idrive.errors import Exit


def _print(obj: Any, as_json: bool) -> None:
    if as_json:
        print(json.dumps(obj, sort_keys=True, default=str))
        return
    for k, v in obj.items():
        if isinstance(v, dict | list) and v:
            print(f"{k}:")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            for kk, vv in items:
                print(f"  {kk}: {json.dumps(vv, default=str) if isinstance(vv, dict | list) else vv}")
        else:
            print(f"{k}: {v}")


def cmd_info(args: argparse.Namespace) -> int:
    from idrive.review.logs import info

    _print(info(args.file), args.json)
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from idrive.review.logs import check

    res = check(args.file)
    _print(res, args.json)
    if res["partial"]:
        if not args.json:
            what = "a copy recovered from a damaged file" if res.get("recovered_from") else (
                "damaged" if res["skipped"] else "truncated")
            hint = "" if res.get("recovered_from") else (
                f": `idrive log recover {args.file} OUT.mcap` writes every readable record into an indexed copy")
            print(f"{args.file} is {what}{hint}", file=sys.stderr)
        return Exit.PARTIAL
    return Exit.OK if res["ok"] else Exit.CHECK


def cmd_recover(args: argparse.Namespace) -> int:
    from idrive.review.logs import recover

    res = recover(args.input, args.output, force=args.force)
    _print(res, args.json)
    if not res["messages"]:
        print(f"{args.input}: no readable message: {res['stopped_at'] or 'the file holds none'}", file=sys.stderr)
        return Exit.PARTIAL if res["lossy"] else Exit.OK
    if res["lossy"] and not args.json:
        lost = res["lost_messages"]
        print(f"recovered {res['messages']} messages; skipped {len(res['skipped'])} damaged span(s)"
              + (f", {lost} messages lost" if lost is not None else ", how many messages were lost is unknown"),
              file=sys.stderr)
    return Exit.PARTIAL if res["lossy"] else Exit.OK


def cmd_export(args: argparse.Namespace) -> int:
    from idrive.review.logs import export_csv

    if args.out in (None, "-"):
        export_csv(args.file, args.topic, sys.stdout)
    else:
        with open(args.out, "w", encoding="utf-8", newline="") as f:
            n = export_csv(args.file, args.topic, f)
        print(f"{n} rows to {args.out}", file=sys.stderr)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from idrive.review.plot import plot

    for p in plot(args.file, args.out):
        print(p)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from idrive.review.replay import replay

    res = replay(args.file)
    f = res["fsm"]
    if args.json:
        print(json.dumps(res, sort_keys=True, default=str))
    else:
        print(f"fsm: {f['inputs']} inputs, {f['recorded_decisions']} recorded decisions, "
              f"{f['replayed_decisions']} replayed, {f['differences']} differ")
        if f["partial"]:
            n = f["not_replayed"]
            print(f"partial: {n if n is not None else 'an unknown number of'} inputs not replayed: {f['reason']}")
        for b in f["blocks"][:20]:
            print(f"  {b['op']} at recorded #{b['recorded_index']} / replayed #{b['replayed_index']} ({b['count']}):")
            for r in b["recorded"][:2]:
                print(f"    recorded: {r}")
            for r in b["replayed"][:2]:
                print(f"    replayed: {r}")
        for dev, c in res["codecs"].items():
            print(f"codec {dev}: {c}")
    if f["partial"]:
        return Exit.PARTIAL
    return Exit.OK if f["differences"] == 0 else Exit.CHECK


def fit_params(text: str) -> tuple[str, ...]:
    """``--fit y1,y2``: two of the turning model's shifts, checked before any recording is read."""
    from idrive.review.calibrate import PARAMS

    params = tuple(p.strip() if p.strip().endswith("_m") else f"{p.strip()}_m" for p in text.split(","))
    if len(params) != 2 or len(set(params)) != 2 or any(p not in PARAMS for p in params):
        raise argparse.ArgumentTypeError(f"two different ones of {', '.join(p[:2] for p in PARAMS)} (got {text!r})")
    return params


def cmd_calibrate(args: argparse.Namespace) -> int:
    from idrive.review.calibrate import calibrate_files

    geo = None
    if args.config:
        from idrive.config import load_config

        geo = load_config(args.config).robot
    fit = calibrate_files(args.files, args.fit, geo)
    if args.json:
        print(json.dumps({"params": fit.params, "fitted": fit.fitted, "gain": fit.gain, "rms_deg": fit.rms_deg,
                          "points": fit.points, "strokes": fit.per_stroke}, sort_keys=True))
    else:
        print(f"{fit.strokes} turning strokes, {fit.points} points; contraction gain {fit.gain:.3f}")
        for k in fit.fitted:
            print(f"  {k} = {fit.params[k]:.4f}")
        print(f"residual: {fit.rms_deg:.3f}° rms (heading against slide position, expansion strokes)")
        for s in fit.per_stroke:
            print(f"  {s['kind']:<12} measured {s['measured_deg']:8.3f}°  model {s['model_deg']:8.3f}°")
        print("\n" + fit.toml())
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(fit.toml())
    return 0


def _extend_decode(sub: Any) -> None:
    """``idrive decode`` (idrive.cli) gets ``decode la25``'s attribution options here, with the
    decoders' other tools: the options go on its parser, and reach ``run_decode`` while it runs."""
    from idrive.review.decode import add_options, options_from

    dc = getattr(sub, "choices", {}).get("decode")
    base = dc.get_default("fn") if dc is not None else None
    if dc is None or base is None:
        return
    add_options(dc)

    def fn(args: argparse.Namespace) -> int:
        with options_from(args):
            return int(base(args))

    dc.set_defaults(fn=fn)


def add_commands(sub: Any) -> None:
    _extend_decode(sub)
    lg = sub.add_parser("log", help="review MCAP recordings")
    ls = lg.add_subparsers(dest="log_command", required=True)

    def file_cmd(name: str, fn: Any, help: str) -> argparse.ArgumentParser:
        p = ls.add_parser(name, help=help)
        p.add_argument("file")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(fn=fn)
        return p

    file_cmd("info", cmd_info, "duration, topics, counts, rates, drops, faults and the run's figures")
    file_cmd("check", cmd_check, "readable, indexed, CRCs good? (exit 4 if not, 6 if damaged or truncated)")
    file_cmd("replay", cmd_replay, "re-run the FSM and codecs on the recorded inputs; report differences "
                                   "(exit 4 if any, 6 if the file is partial)")
    p = file_cmd("plot", cmd_plot, "PNG figures like the paper's figs. 6-9 (needs matplotlib)")
    p.add_argument("--out", required=True, metavar="DIR")
    p = file_cmd("export", cmd_export, "one topic as CSV")
    p.add_argument("--topic", required=True)
    p.add_argument("--csv", action="store_true", help="CSV (the only format, for now)")
    p.add_argument("--out", default=None, metavar="FILE", help="default: stdout")
    r = ls.add_parser("recover", help="copy every readable record of a damaged or truncated file into a new, "
                                      "indexed one (exit 6 if anything could not be copied)")
    r.add_argument("input")
    r.add_argument("output", help="a new file: never the input (refused); an existing one only with --force")
    r.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    r.add_argument("--json", action="store_true")
    r.set_defaults(fn=cmd_recover)

    c = sub.add_parser("calibrate", help="fit the turning model's shifts to recorded turns")
    c.add_argument("files", nargs="+", metavar="FILE")
    c.add_argument("--fit", type=fit_params, default=("y1_m", "y2_m"),
                   help="the two shifts to fit, of y1, y2, z1, z2 (default y1,y2; the others are held)")
    c.add_argument("--config", default=None, help="start from this config's robot (default: the recording's)")
    c.add_argument("--out", type=writable_file, default=None, metavar="FILE.toml",
                   help="also write the [robot] snippet here")
    c.add_argument("--json", action="store_true")
    c.set_defaults(fn=cmd_calibrate)
