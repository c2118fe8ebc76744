"""``idrive field import`` and ``idrive field export``: a field from the farm's files, and the worked
rows back to it. Here (in review) because export reads recordings; import only calls ``idrive.field``.

The grid's place on the earth is the daemon's ``[field] geo_origin`` (``--config``), or the same four
numbers on the line (``--geo-origin``), so the rows land where the robot's total station puts them."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from idrive.console.args import number, writable_file
from idrive.errors import Exit, InputError


def origin_from(args: argparse.Namespace) -> Any:
    """The ``Origin`` from ``--geo-origin``, else from ``--config``'s ``[field] geo_origin``."""
    from idrive.field.convert import parse_geo_origin
    from idrive.recording.geo import origin_of

    if getattr(args, "geo_origin", None):
        return parse_geo_origin(args.geo_origin)
    if getattr(args, "config", None):
        from idrive.config import load_config

        o = origin_of(load_config(args.config).field.geo_origin)
        if o is None:
            raise InputError(args.config, ["field.geo_origin: not set; the grid must be tied to the earth to read "
                                           "a farm's file (or give --geo-origin LAT,LON,ALT,HEADING_DEG)"])
        return o
    raise InputError("--geo-origin", ["needed (or --config with [field] geo_origin): where the total station's "
                                      "grid sits on the earth"])


def cmd_import(args: argparse.Namespace) -> int:
    from idrive.field.convert import import_field
    from idrive.field.fit import Limits

    limits = Limits(args.straight_tol_m, args.parallel_tol_deg, args.spacing_tol_m, args.max_distance_m)
    kind, fitted, text = import_field(args.file, origin_from(args), limits)
    report = {"file": args.file, "kind": kind, **fitted.figures()}
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        report["out"] = args.out
        print(json.dumps(report))
    else:
        sys.stdout.write(text)
        print(json.dumps(report), file=sys.stderr)
    return Exit.OK


def cmd_export(args: argparse.Namespace) -> int:
    from idrive.review.fieldlog import geojson_text, read_field_log, write_isoxml

    if not args.geojson and not args.isoxml:
        raise InputError("idrive field export", ["--geojson OUT and/or --isoxml DIR: nothing to write"])
    if args.isoxml and Path(args.isoxml).exists() and not Path(args.isoxml).is_dir():
        raise InputError(args.isoxml, ["exists and is not a folder: --isoxml takes a TaskData folder"])
    o = origin_from(args)
    log = read_field_log(args.recording)
    written = []
    if args.geojson:
        Path(args.geojson).write_text(geojson_text(log, o), encoding="utf-8")
        written.append(args.geojson)
    if args.isoxml:
        written += [str(p) for p in write_isoxml(log, o, args.isoxml)]
    print(json.dumps({"recording": args.recording, "mission": log.name, "rows": len(log.rows),
                      "spans": [{"row": s.row, "from_m": round(s.from_m, 3), "to_m": round(s.to_m, 3),
                                 "duration_s": round(s.t_end - s.t_start, 2), "energy_wh": round(s.energy_wh, 3),
                                 "faults": s.faults} for s in log.spans],
                      "duration_s": round(log.duration_s, 2), "energy_wh": round(log.energy_wh, 3),
                      "faults": len(log.faults), "written": written}))
    return Exit.OK


def _origin_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--geo-origin", default=None, metavar="LAT,LON[,ALT[,HEADING_DEG]]",
                   help="the grid's origin on WGS84 and its +y bearing (as [field] geo_origin)")
    p.add_argument("--config", default=None, help="take the origin from this daemon config's [field] geo_origin")


def add_commands(sub: Any) -> None:
    f = sub.add_parser("field", help="fields from the farm's GeoJSON or ISOXML files, and the worked rows back")
    fs = f.add_subparsers(dest="field_command", required=True)
    i = fs.add_parser("import", help="GeoJSON LineStrings or ISOXML guidance lines -> a mission with one field step")
    i.add_argument("file", help="a GeoJSON FeatureCollection (WGS84), an ISOXML TASKDATA.XML, its folder or a zip")
    _origin_args(i)
    i.add_argument("--out", type=writable_file, default=None, metavar="MISSION.toml",
                   help="write the mission here and print the fit as JSON (default: mission to stdout)")
    i.add_argument("--straight-tol-m", type=number(gt=0, le=1), default=0.05,
                   help="a line's largest bend off its straight fit (default 0.05 m)")
    i.add_argument("--parallel-tol-deg", type=number(gt=0, le=10), default=1.0,
                   help="a line's largest angle to the field's heading (default 1°)")
    i.add_argument("--spacing-tol-m", type=number(gt=0, le=1), default=0.05,
                   help="a line's largest offset from a uniform spacing (default 0.05 m)")
    i.add_argument("--max-distance-m", type=number(gt=0, le=100_000), default=5000.0,
                   help="refuse a point farther than this from the origin (default 5000 m)")
    i.set_defaults(fn=cmd_import)
    e = fs.add_parser("export", help="a recording's worked spans per row as GeoJSON and/or ISOXML TaskData")
    e.add_argument("recording", help="an MCAP recording of a field mission")
    _origin_args(e)
    e.add_argument("--geojson", type=writable_file, default=None, metavar="OUT",
                   help="rows and worked spans as a GeoJSON FeatureCollection")
    e.add_argument("--isoxml", default=None, metavar="DIR",
                   help="TASKDATA.XML with the task and its time log (TLG00001.XML/.BIN), in this folder")
    e.set_defaults(fn=cmd_export)
