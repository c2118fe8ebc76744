"""``idrive log info|plot|export|check|recover|replay`` and ``idrive calibrate``."""

from __future__ import annotations

import argparse
import difflib
import json
import sys
from typing import TYPE_CHECKING, Any

from idrive.console.args import number, writable_file
from idrive.errors import Exit

if TYPE_CHECKING:
    from idrive.review.reader import Recording


def _shown(v: Any) -> Any:
    """``v`` without its unknowns (None): text output says nothing of what it does not know, rather
    than print "None" (JSON keeps them, as null)."""
    if isinstance(v, dict):
        return {k: _shown(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_shown(x) for x in v]
    return v


def _print(obj: Any, as_json: bool) -> None:
    if as_json:
        print(json.dumps(obj, sort_keys=True, default=str))
        return
    for k, v in _shown(obj).items():
        if isinstance(v, dict | list) and v:
            print(f"{k}:")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            for kk, vv in items:
                print(f"  {kk}: {json.dumps(vv, default=str) if isinstance(vv, dict | list) else vv}")
        else:
            print(f"{k}: {v}")


def _read_in_part(seen: list[Recording]) -> int:
    """Exit 6, with a line on stderr per damaged input, if any recording was read only in part: the
    result printed covers what was readable (the exit-code table's meaning of 6)."""
    bad = [r for r in seen if r.damaged]
    for r in bad:
        print(f"{r.path}: read in part ({r.error}): the result covers what was readable; "
              f"`idrive log recover {r.path} OUT.mcap` writes every readable record into a whole copy", file=sys.stderr)
    return Exit.PARTIAL if bad else Exit.OK


def _recovered_note(res: dict[str, Any], path: str) -> None:
    rf = res.get("recovered_from")
    if rf is None:
        return
    lost = rf.get("lost_messages")
    print(f"{path} is a whole copy recovered from {rf['source'] or 'a damaged file'}, which lost "
          + (f"{lost} messages" if lost is not None else "an unknown number of messages")
          + f" in {rf['damaged_spans']} damaged span(s)" + ("" if rf["source_complete"] else " and its end"),
          file=sys.stderr)


def cmd_info(args: argparse.Namespace) -> int:
    from idrive.review.logs import info
    from idrive.review.reader import reads

    with reads() as seen:
        res = info(args.file)
    _print(res, args.json)
    if not args.json:
        _recovered_note(res, args.file)
        _slim_note(res, args.file)
    return _read_in_part(seen)


def _slim_note(res: dict[str, Any], path: str) -> None:
    so = res.get("slim_of")
    if so is None:
        return
    print(f"{path} is a slim copy of {so['source'] or 'a recording'} (sha256 {so['source_sha256'][:16]}...): "
          f"{len(so['decimated'])} high-rate topic(s) at {so['rate_hz']} Hz, {len(so['dropped'])} raw-frame topic(s) "
          "left out, every other message kept; the full recording has everything", file=sys.stderr)


def cmd_check(args: argparse.Namespace) -> int:
    from idrive.review.logs import check

    res = check(args.file)
    _print(res, args.json)
    if res["partial"] and not args.json:
        lost = res["lost_messages"]
        print(f"{args.file} is {'damaged' if res['skipped'] else 'truncated'}"
              + (f" ({lost} messages lost)" if lost is not None else " (how many messages were lost is unknown: "
                 "the file has no summary to count them)")
              + f": `idrive log recover {args.file} OUT.mcap` writes every readable record into an indexed copy",
              file=sys.stderr)
    elif not args.json:
        _recovered_note(res, args.file)
    if res["partial"]:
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


def cmd_slim(args: argparse.Namespace) -> int:
    from idrive.review.reader import reads
    from idrive.review.slim import slim

    with reads() as seen:
        res = slim(args.input, args.output, rate_hz=args.rate, force=args.force)
    if args.json:
        print(json.dumps(res, sort_keys=True, default=str))
    else:
        kept = {k: v for k, v in res["topics"].items() if v["how"] == "decimated"}
        dropped = [k for k, v in res["topics"].items() if v["how"] == "dropped"]
        print(f"{res['output']}: {res['bytes'] / 1e6:.2f} MB, {res['ratio'] * 100 if res['ratio'] else 0:.1f} % of "
              f"{args.input} ({res['source_bytes'] / 1e6:.2f} MB); {res['messages']} of {res['source_messages']} "
              f"messages")
        print(f"decimated to {res['rate_hz']:g} Hz: "
              + (", ".join(f"{k} {v['kept']}/{v['of']}" for k, v in kept.items()) or "none"))
        print(f"dropped (raw frames): {', '.join(dropped) or 'none'}")
        print("kept whole: every other topic")
    if res["partial"]:
        print(f"{args.input}: read in part ({res['stopped_at']}): the slim copy holds what was readable, "
              f"and says so (idrive.recover in it)", file=sys.stderr)
        return Exit.PARTIAL
    return _read_in_part(seen)


def cmd_export(args: argparse.Namespace) -> int:
    from idrive.review.logs import export_csv, export_jsonl
    from idrive.review.reader import reads

    export, what = (export_jsonl, "messages (JSON lines)") if args.json else (export_csv, "rows")
    with reads() as seen:
        if args.out in (None, "-"):
            n = export(args.file, args.topic, sys.stdout)
        else:
            with open(args.out, "w", encoding="utf-8", newline="") as f:
                n = export(args.file, args.topic, f)
            print(f"{n} {what} to {args.out}", file=sys.stderr)
    if not n:
        # not an error: a run with no fault has no /fault (and a script exporting it must not fail)
        topics = sorted({c.topic for r in seen for c in r.channels.values()})
        near = difflib.get_close_matches(args.topic, topics, n=1)
        print(f"note: no messages on {args.topic} in {args.file}"
              + (f" (did you mean {near[0]}?)" if near and near[0] != args.topic else "")
              + f"; its topics: {', '.join(topics) or 'none'}", file=sys.stderr)
    return _read_in_part(seen)


def cmd_plot(args: argparse.Namespace) -> int:
    from idrive.review.plot import plot
    from idrive.review.reader import reads

    with reads() as seen:
        paths = plot(args.file, args.out)
    for p in paths:
        print(p)
    return _read_in_part(seen)


def _one_line(r: Any) -> str:
    """A replayed or recorded decision, for people: JSON (null, not None; values, not reprs)."""
    return json.dumps(r, default=str, sort_keys=True) if isinstance(r, dict | list) else str(r)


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
                print(f"    recorded: {_one_line(r)}")
            for r in b["replayed"][:2]:
                print(f"    replayed: {_one_line(r)}")
        for dev, c in res["codecs"].items():
            print(f"codec {dev}: {_one_line(_shown(c))}")
    if f["partial"]:
        return Exit.PARTIAL
    return Exit.OK if f["differences"] == 0 else Exit.CHECK


def fit_params(text: str) -> tuple[str, ...]:
    """``--fit y1,y2``: some of the turning model's shifts, checked before any recording is read."""
    from idrive.review.calibrate import PARAMS

    params = tuple(p.strip() if p.strip().endswith("_m") else f"{p.strip()}_m" for p in text.split(","))
    if not params or len(set(params)) != len(params) or any(p not in PARAMS for p in params):
        raise argparse.ArgumentTypeError(f"different ones of {', '.join(p[:2] for p in PARAMS)} (got {text!r})")
    return params


def cmd_calibrate(args: argparse.Namespace) -> int:
    from idrive.review.calibrate import PARAMS, calibrate_all
    from idrive.review.calibrate_straight import HeldSoil
    from idrive.review.reader import reads

    geo = None
    if args.config:
        from idrive.config import load_config

        geo = load_config(args.config).robot
    params = args.fit or PARAMS
    with reads() as seen:  # a damaged recording: the fit covers what was readable (exit 6)
        cal = calibrate_all(args.files, params, geo, HeldSoil(depth_exponent=args.depth_exponent))
    snippets = "".join(x.toml() + "\n" for x in (cal.turn, cal.straight) if x is not None)
    if args.json:
        out: dict[str, Any] = {"notes": cal.notes}
        if cal.turn is not None:
            t = cal.turn
            out["turn"] = {"params": t.params, "fitted": t.fitted, "gain": t.gain, "rms_deg": t.rms_deg,
                           "points": t.points, "strokes": t.per_stroke, "warnings": t.warnings,
                           "intervals": {k: [e.low, e.high] for k, e in t.estimates.items() if e.fitted},
                           "not_fitted": {k: e.note for k, e in t.estimates.items() if not e.fitted},
                           "sync_s": t.sync_s}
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
    return _read_in_part(seen)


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
def _print_calibration(cal: Any) -> None:
    t = cal.turn
    if t is not None:
        print(f"turning: {t.strokes} strokes ({t.used} with the castors swivelled), {t.points} points, "
              f"{'both sides' if len(t.sides) > 1 else 'one side'}; contraction gain {t.gain:.3f}, "
              f"IMU to slide {t.sync_s * 1000:+.1f} ms")
        for k, e in t.estimates.items():
            print(f"  {k} = {e.value:.4f}  (95 % {e.low:.4f} .. {e.high:.4f})" if e.fitted else f"  {k}: {e.note}")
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
    _extend_decode(sub)
    lg = sub.add_parser("log", help="review MCAP recordings")
    ls = lg.add_subparsers(dest="log_command", required=True)

    def file_cmd(name: str, fn: Any, help: str, json_flag: bool = True) -> argparse.ArgumentParser:
        p = ls.add_parser(name, help=help)
        p.add_argument("file", help="an MCAP recording")
        if json_flag:
            p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(fn=fn)
        return p

    file_cmd("info", cmd_info, "duration, topics, counts, rates, drops, faults and the run's figures")
    file_cmd("check", cmd_check, "readable, indexed, CRCs good? (exit 4 if not, 6 if damaged or truncated)")
    file_cmd("replay", cmd_replay, "re-run the FSM and codecs on the recorded inputs; report differences "
                                   "(exit 4 if any, 6 if the file is partial)")
    p = file_cmd("plot", cmd_plot, "PNG figures like the paper's figs. 6-9 (needs matplotlib)")
    p.add_argument("--out", required=True, metavar="DIR", help="where the PNG files go (created if missing)")
    p = file_cmd("export", cmd_export, "one topic as CSV, or as JSON lines (--json)", json_flag=False)
    p.add_argument("--topic", required=True, help="the topic to export, e.g. /slide/telemetry (log info lists them)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--csv", action="store_true", help="CSV, one row per message, nested fields dotted (the default)")
    fmt.add_argument("--json", action="store_true", help="JSON lines instead: one object per message, "
                                                         '{"topic", "log_time_ns", "log_time_s", "message"}, '
                                                         "the message as recorded (for jq)")
    p.add_argument("--out", default=None, metavar="FILE", help="default: stdout")
    r = ls.add_parser("recover", help="copy every readable record of a damaged or truncated file into a new, "
                                      "indexed one (exit 6 if anything could not be copied)")
    r.add_argument("input", help="the damaged or truncated MCAP recording (only read)")
    r.add_argument("output", help="a new file: never the input (refused); an existing one only with --force")
    r.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(fn=cmd_recover)

    from idrive.recording.slimjob import DEFAULT_RATE_HZ, MAX_RATE_HZ

    r = ls.add_parser("slim", help="a small copy for the uplink: every event whole, high-rate topics thinned to "
                                   "--rate, raw frames dropped (exit 6 if the input is damaged)")
    r.add_argument("input", help="the full MCAP recording (only read)")
    r.add_argument("output", help="a new file: never the input (refused); an existing one only with --force")
    r.add_argument("--rate", type=number(gt=0, le=MAX_RATE_HZ), default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"the high-rate topics' rate in the copy (default {DEFAULT_RATE_HZ:g} Hz)")
    r.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(fn=cmd_slim)

    c = sub.add_parser("calibrate", help="fit the turning model to recorded turns, slip and draft to straight runs")
    c.add_argument("files", nargs="+", metavar="FILE", help="MCAP recordings of turns and/or straight runs")
    c.add_argument("--fit", type=fit_params, default=None,
                   help="the shifts to fit, of y1, y2, z1, z2 (default all; the rest are held)")
    c.add_argument("--depth-exponent", type=number(ge=0, le=3), default=2.0,
                   help="the soil's holding ~ depth ** m, held in the slip fit (2 loam/sand, ~1 clay)")
    c.add_argument("--config", default=None, help="start from this config's robot, which holds what is not fitted "
                                                    "(default: the shipped default config's, never the recording's)")
    c.add_argument("--out", type=writable_file, default=None, metavar="FILE.toml",
                   help="also write the [robot] snippet here")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(fn=cmd_calibrate)
