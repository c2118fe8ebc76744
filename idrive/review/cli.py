"""``idrive log info|plot|export|check|recover|replay`` and ``idrive calibrate``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

EXIT_DIFF = 3  # replay found differences / check found a damaged file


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
    if not res["ok"] and not args.json:
        print(f"{args.file} is {'truncated' if res['truncated'] else 'damaged'}: "
              f"`idrive log recover {args.file} OUT.mcap` writes a readable, indexed copy", file=sys.stderr)
    return 0 if res["ok"] else EXIT_DIFF


def cmd_recover(args: argparse.Namespace) -> int:
    from idrive.review.logs import recover

    res = recover(args.input, args.output)
    _print(res, args.json)
    return 0 if not res["lossy"] else 0 if res["messages"] else 1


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
    if args.json:
        print(json.dumps(res, sort_keys=True, default=str))
    else:
        f = res["fsm"]
        print(f"fsm: {f['inputs']} inputs, {f['recorded_decisions']} recorded decisions, "
              f"{f['replayed_decisions']} replayed, {f['differences']} differ")
        for b in f["blocks"][:20]:
            print(f"  {b['op']} at recorded #{b['recorded_index']} / replayed #{b['replayed_index']} ({b['count']}):")
            for r in b["recorded"][:2]:
                print(f"    recorded: {r}")
            for r in b["replayed"][:2]:
                print(f"    replayed: {r}")
        for dev, c in res["codecs"].items():
            print(f"codec {dev}: {c}")
    return 0 if res["fsm"]["differences"] == 0 else EXIT_DIFF


def cmd_calibrate(args: argparse.Namespace) -> int:
    from idrive.review.calibrate import PARAMS, calibrate_all
    from idrive.review.calibrate_straight import HeldSoil

    geo = None
    if args.config:
        from idrive.config import load_config

        geo = load_config(args.config).robot
    params = tuple(p if p.endswith("_m") else f"{p}_m" for p in args.fit.split(",")) if args.fit else PARAMS
    cal = calibrate_all(args.files, params, geo, HeldSoil(depth_exponent=args.depth_exponent))
    snippets = "".join(x.toml() + "\n" for x in (cal.turn, cal.straight) if x is not None)
    if args.json:
        out: dict[str, Any] = {"notes": cal.notes}
        if cal.turn is not None:
            t = cal.turn
            out["turn"] = {"params": t.params, "fitted": t.fitted, "gain": t.gain, "rms_deg": t.rms_deg,
                           "points": t.points, "strokes": t.per_stroke, "warnings": t.warnings,
                           "intervals": {k: [e.low, e.high] for k, e in t.estimates.items()}}
        if cal.straight is not None:
            s = cal.straight
            out["straight"] = {"estimates": {k: {"value": e.value, "low": e.low, "high": e.high, "n": e.n,
                                                 "fitted": e.fitted, "note": e.note} for k, e in s.estimates.items()},
                               "return_a": s.return_a, "strokes": s.per_stroke, "warnings": s.warnings}
        print(json.dumps(out, sort_keys=True, default=str))
    else:
        _print_calibration(cal)
        print("\n" + snippets.rstrip("\n"))
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(snippets)
    return 0


def _print_calibration(cal: Any) -> None:
    t = cal.turn
    if t is not None:
        print(f"turning: {t.strokes} strokes ({t.used} with the castors swivelled), {t.points} points, "
              f"{'both sides' if len(t.sides) > 1 else 'one side'}; contraction gain {t.gain:.3f}")
        for k, e in t.estimates.items():
            state = f"95 % {e.low:.4f} .. {e.high:.4f}" if e.fitted else f"held: {e.note}"
            print(f"  {k} = {e.value:.4f}  ({state})")
        print(f"  residual: {t.rms_deg:.3f}° rms (heading against slide position)")
        for s in t.per_stroke:
            print(f"  {s['kind']:<12} {s['side']:<5} {'' if s['used'] else '(castors swivelling) '}"
                  f"measured {s['measured_deg']:8.3f}°  model {s['model_deg']:8.3f}°")
        for w in t.warnings:
            print(f"  warning: {w}")
    s = cal.straight
    if s is not None:
        print(f"slip and draft: {s.strokes} straight contractions; slide alone {s.return_a:.2f} A")
        for k, e in s.estimates.items():
            state = f"95 % {e.low:.4g} .. {e.high:.4g}, {e.n} strokes" if e.fitted else e.note
            print(f"  {k} = {e.value:.4g}  ({state})")
        for w in s.warnings:
            print(f"  warning: {w}")
    for n in cal.notes:
        print(f"note: {n}")


def add_commands(sub: Any) -> None:
    lg = sub.add_parser("log", help="review MCAP recordings")
    ls = lg.add_subparsers(dest="log_command", required=True)

    def file_cmd(name: str, fn: Any, help: str) -> argparse.ArgumentParser:
        p = ls.add_parser(name, help=help)
        p.add_argument("file")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(fn=fn)
        return p

    file_cmd("info", cmd_info, "duration, topics, counts, rates, drops, faults and the run's figures")
    file_cmd("check", cmd_check, "readable, indexed, CRCs good? (exit 3 if not)")
    file_cmd("replay", cmd_replay, "re-run the FSM and codecs on the recorded inputs; report differences")
    p = file_cmd("plot", cmd_plot, "PNG figures like the paper's figs. 6-9 (needs matplotlib)")
    p.add_argument("--out", required=True, metavar="DIR")
    p = file_cmd("export", cmd_export, "one topic as CSV")
    p.add_argument("--topic", required=True)
    p.add_argument("--csv", action="store_true", help="CSV (the only format, for now)")
    p.add_argument("--out", default=None, metavar="FILE", help="default: stdout")
    r = ls.add_parser("recover", help="copy everything intact of a truncated file into a readable, indexed one")
    r.add_argument("input")
    r.add_argument("output")
    r.add_argument("--json", action="store_true")
    r.set_defaults(fn=cmd_recover)

    c = sub.add_parser("calibrate", help="fit the turning model to recorded turns, slip and draft to straight runs")
    c.add_argument("files", nargs="+", metavar="FILE")
    c.add_argument("--fit", default=None, help="the shifts to fit (default all of y1,y2,z1,z2; the rest are held)")
    c.add_argument("--depth-exponent", type=float, default=2.0,
                   help="the soil's holding ~ depth ** m, held in the slip fit (2 loam/sand, ~1 clay)")
    c.add_argument("--config", default=None, help="start from this config's robot (default: the recording's)")
    c.add_argument("--out", default=None, metavar="FILE.toml", help="also write the [robot] snippet here")
    c.add_argument("--json", action="store_true")
    c.set_defaults(fn=cmd_calibrate)
