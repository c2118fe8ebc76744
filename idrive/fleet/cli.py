"""``idrive fleet run | simulate | bench``: added to the CLI through ``idrive.cli.PLUGINS``."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import sys
from typing import Any

from idrive.console.args import number
from idrive.errors import Exit, InputError, format_validation_error


async def serve_status(coord: Any, path: str) -> None:
    """The coordinator's progress as JSON-RPC ``status`` on a unix socket (newline-delimited, 0600)."""
    from idrive.wire.jsonrpc import Dispatcher, MethodSpec, Params

    class NoParams(Params):
        pass

    async def status(call: Any, p: NoParams) -> Any:
        """Rows done, m/h, energy per row, the robots' states, conflicts avoided, reassignments."""
        return coord.status()

    d = Dispatcher()
    d.add(MethodSpec("status", NoParams, status, "viewer", False, "the field's progress"))

    async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                reply = await d.handle_line(line)
                if reply is not None:
                    writer.write(reply.rstrip(b"\n") + b"\n")
                    await writer.drain()
        except (ValueError, ConnectionError):
            pass  # a line over the limit, or the client went away
        finally:
            writer.close()

    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    server = await asyncio.start_unix_server(client, path, limit=65536)
    os.chmod(path, 0o600)
    try:
        async with server:
            await server.serve_forever()
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)


def _logs(level: int) -> None:
    """structlog JSON lines on stderr: stdout holds the command's result."""
    from idrive.logsetup import configure_logging

    configure_logging(sys.stderr, level=level)


def cmd_run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from idrive.fleet.coordinator import Coordinator
    from idrive.fleet.plan import load_field

    plan, settings = load_field(args.field, geo_origin=args.geo_origin)
    over = {k: v for k, v in (("broker", args.broker), ("username", args.username),
                              ("password_file", args.password_file), ("socket", args.socket)) if v is not None}
    try:  # the command line's over the file's, held to the same rules
        settings = type(settings).model_validate({**settings.model_dump(), **over})
    except ValidationError as exc:  # a value from the command line is named as its option
        lines = format_validation_error(exc, "coordinator")
        for key in over:
            lines = [line.replace(f"coordinator.{key}:", f"--{key.replace('_', '-')}:", 1) for line in lines]
        raise InputError(f"{args.field} [coordinator]", lines) from None
    coord = Coordinator(plan, settings, settings.password())
    _logs(logging.INFO)

    async def main() -> None:
        async with asyncio.TaskGroup() as tg:
            if settings.socket:
                tg.create_task(serve_status(coord, settings.socket))
            run = tg.create_task(coord.run())
            await coord.finished.wait()
            run.cancel()
            raise asyncio.CancelledError

    with contextlib.suppress(asyncio.CancelledError):
        asyncio.run(main())
    print(json.dumps(coord.status()))
    return Exit.OK


def cmd_simulate(args: argparse.Namespace) -> int:
    from idrive.config.fleet import parse_broker
    from idrive.fleet.broker import available
    from idrive.fleet.plan import load_field
    from idrive.fleet.simulate import Fleet

    plan, _ = load_field(args.field, geo_origin=args.geo_origin)
    if args.broker is not None:
        try:
            parse_broker(args.broker)
        except ValueError as exc:
            raise InputError("--broker", [str(exc)]) from None
    why = available()
    if why and args.broker is None:
        print(f"error: {why}", file=sys.stderr)
        return Exit.FAILED
    _logs(logging.WARNING)
    with Fleet(plan, args.robots, speed=args.speed, broker=args.broker) as fleet:
        try:
            out = asyncio.run(fleet.run(args.timeout))
        except TimeoutError:
            print(f"error: the field was not done in {args.timeout} s of wall time; "
                  f"{json.dumps(fleet.coordinator.status() if fleet.coordinator else {})}", file=sys.stderr)
            return Exit.FAILED
    if args.json:
        print(json.dumps(out))
    else:
        print(f"field {out['field']}: {out['rows_done']}/{out['rows']} rows by {out['robots']} robots in "
              f"{out['field_time_s']} s (one robot: ~{out['one_robot_estimate_s']} s, ratio "
              f"{out['ratio_to_one_robot']}), {out['energy_wh']} Wh, {out['wall_s']} s wall")
        for rid, rows in out["rows_per_robot"].items():
            print(f"  {rid}: rows {rows}")
        print(f"  conflicts avoided: {out['conflicts_avoided']}, reassignments: {out['reassignments']}")
    return Exit.OK


def cmd_bench(args: argparse.Namespace) -> int:
    from idrive.fleet.bench import bench_estop

    robots = getattr(args, "robots", None) or 3  # also reached as ``idrive bench fleet``
    tries = getattr(args, "tries", None) or (10 if getattr(args, "quick", False) else 50)
    out = asyncio.run(bench_estop(robots, tries))
    if args.json:
        print(json.dumps(out))
    else:
        print(f"fleet e-stop, publish -> every robot's slide stop command ({out['robots']} robots, "
              f"{out['tries']} tries, idrive run on real time; a loaded machine: the tail is noisy)")
        print(f"  slowest robot per try: p50 {out['p50_ms']} ms, p99 {out['p99_ms']} ms, max {out['max_ms']} ms")
        print(f"  every robot, every try: p50 {out['all_p50_ms']} ms, p99 {out['all_p99_ms']} ms")
        print(f"  baseline, an MQTT round trip through the broker: p50 {out['rtt_p50_ms']} ms, "
              f"p99 {out['rtt_p99_ms']} ms (ratio p50 {out['ratio_p50']})")
    return Exit.OK


def add_commands(sub: Any) -> None:
    f = sub.add_parser("fleet", help="a swarm on one field: coordinator, simulation, e-stop benchmark (MQTT)")
    fs = f.add_subparsers(dest="fleet_command", required=True)
    r = fs.add_parser("run", help="the coordinator: share FIELD.toml's rows among the robots online")
    r.add_argument("field", help="a field file: a mission with one field step, optional [coordinator]; or the "
                                 "farm's GeoJSON / ISOXML rows (with --geo-origin)")
    r.add_argument("--geo-origin", default=None, metavar="LAT,LON[,ALT[,HEADING_DEG]]",
                   help="for a GeoJSON or ISOXML field: the robots' grid on WGS84 (their [field] geo_origin)")
    r.add_argument("--broker", default=None, help="mqtt://host:port (default: [coordinator] broker)")
    r.add_argument("--username", default=None, help="broker login")
    r.add_argument("--password-file", default=None, help="file holding the broker password")
    r.add_argument("--socket", default=None, help="serve JSON-RPC status on this unix socket")
    r.set_defaults(fn=cmd_run)
    s = fs.add_parser("simulate", help="Mosquitto, the coordinator and N simulated daemons on FIELD.toml")
    s.add_argument("field", help="a field file (configs/fields/fleet-9.toml), or GeoJSON / ISOXML rows")
    s.add_argument("--geo-origin", default=None, metavar="LAT,LON[,ALT[,HEADING_DEG]]",
                   help="for a GeoJSON or ISOXML field: the grid on WGS84")
    s.add_argument("--robots", type=number(integer=True, ge=1, le=20), default=3, help="robots (1-20)")
    s.add_argument("--speed", type=number(gt=0, le=1000), default=50.0,
                   help="simulated seconds per wall second for every robot (default 50)")
    s.add_argument("--broker", default=None, help="use this running broker (mqtt://host:port, anonymous) instead "
                                                  "of starting Mosquitto")
    s.add_argument("--timeout", type=number(gt=0, le=86400), default=600.0, help="wall seconds to give up after")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(fn=cmd_simulate)
    b = fs.add_parser("bench", help="fleet e-stop latency: publish to every robot's slide stop, p50/p99")
    b.add_argument("--robots", type=number(integer=True, ge=1, le=10), default=3,
                   help="daemons on real time, each its own process (1-10, default 3)")
    b.add_argument("--tries", type=number(integer=True, ge=1, le=1000), default=50,
                   help="e-stops published, each reset before the next (default 50)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(fn=cmd_bench)
