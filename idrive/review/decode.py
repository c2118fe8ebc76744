"""``idrive decode DEVICE [FILE|-]``: a byte capture to JSON lines, through the real codecs.

Each driver package provides ``decode.decode_capture(data: bytes) -> Iterator[dict]``: one dict
per message, its kind in ``type`` (a name, never a number), and ``{"error": reason, "raw": hex}`` per
rejected frame. Looked up lazily by name, like the backends, so ``idrive`` does not import every driver.

``decode la25`` reads LA25 commands and feedback only from the configured actuators: the driver's
defaults, the LA25 devices of ``--config FILE``, or ``--address ADDR[=NAME]`` / ``--pgn PGN``; any
other frame comes out ``unattributed``, with the reason.

A capture in which nothing decodes (every frame rejected, or none found: the wrong device, an empty
file) is exit 4 with a message on stderr, never an empty output that looks like success.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from pydantic import ValidationError

from idrive.errors import Exit, InputError, format_validation_error

DECODERS: dict[str, tuple[str, str]] = {
    "roboteq": ("drivers.roboteq.decode", "decode_capture"),
    "vn100": ("drivers.vn100.decode", "decode_capture"),
    "nmea": ("drivers.trimble.decode", "decode_nmea_capture"),
    "gsof": ("drivers.trimble.decode", "decode_gsof_capture"),
    "la25": ("drivers.la25.decode", "decode_capture"),
}


def decoder_for(name: str) -> Callable[[bytes], Iterator[dict[str, Any]]]:
    entry = DECODERS.get(name)
    if entry is None:
        raise InputError("decode", [f"unknown device {name!r}; known: {', '.join(sorted(DECODERS))}"])
    try:
        module = importlib.import_module(entry[0])
    except ImportError as exc:
        raise InputError("decode", [f"{name}: decoder not available ({exc})"]) from None
    fn: Callable[[bytes], Iterator[dict[str, Any]]] = getattr(module, entry[1])
    return fn


@dataclass(frozen=True)
class DecodeOptions:
    """``decode la25``'s attribution options (``--config``, ``--address``, ``--pgn``)."""

    config: str | None = None
    addresses: tuple[str, ...] = ()
    pgns: tuple[str, ...] = ()

    @property
    def given(self) -> bool:
        return bool(self.config or self.addresses or self.pgns)


_OPTIONS: ContextVar[DecodeOptions | None] = ContextVar("decode_options", default=None)


def add_options(p: argparse.ArgumentParser) -> None:
    """The la25 attribution options, on the ``decode`` parser."""
    p.add_argument("--config", default=None, metavar="FILE.toml",
                   help="la25: the actuators (addresses, node ids, PGNs, layouts) of this config's LA25 devices")
    p.add_argument("--address", action="append", default=[], metavar="ADDR[=NAME]",
                   help="la25: an actuator's J1939 address (and CANopen node id), e.g. 0x20=spike_left; repeat "
                        "for each (default: spike_left 0x20, spike_right 0x21, tool 0x22)")
    p.add_argument("--pgn", action="append", default=[], metavar="PGN",
                   help="la25: a feedback PGN (default 0xFF00); repeat for several")


@contextlib.contextmanager
def options_from(args: argparse.Namespace) -> Iterator[None]:
    """While the ``decode`` command runs: the options its arguments gave (see ``idrive.review.cli``)."""
    token = _OPTIONS.set(DecodeOptions(getattr(args, "config", None), tuple(getattr(args, "address", []) or ()),
                                       tuple(getattr(args, "pgn", []) or ())))
    try:
        yield
    finally:
        _OPTIONS.reset(token)


def _number(text: str, what: str, hi: int) -> int:
    try:
        v = int(text.strip(), 0)
    except ValueError:
        raise InputError(what, [f"{text!r} is not a number (decimal, or 0x.. hex)"]) from None
    if not 0 <= v <= hi:
        raise InputError(what, [f"{text!r} is out of range 0..0x{hi:X}"])
    return v


def la25_attribution(opts: DecodeOptions) -> Any:
    """The ``drivers.la25.decode.Attribution`` the options describe (the driver's defaults if none)."""
    la25 = importlib.import_module("drivers.la25.decode")
    att = la25.Attribution()
    if opts.config:
        from idrive.config import DEVICES, load_config

        cfg = load_config(opts.config)
        found = {n: getattr(cfg.devices, n).settings for n in DEVICES if getattr(cfg.devices, n).backend == "la25"}
        if not found:
            raise InputError(opts.config, ["--config: no device with backend = \"la25\" in it"])
        try:
            att = la25.Attribution.from_settings(found)
        except ValidationError as exc:
            name = next(iter(found))
            raise InputError(opts.config, format_validation_error(exc, f"devices.{name}.settings")) from None
        except ValueError as exc:  # La25Error
            raise InputError(opts.config, [str(exc)]) from None
    devices = dict(att.devices)
    if opts.addresses:
        devices = {}
        for a in opts.addresses:
            addr, _, name = a.partition("=")
            n = _number(addr, "--address", 0xFD)
            devices[n] = name.strip() or f"actuator_0x{n:02X}"
    pgns = frozenset(_number(p, "--pgn", 0x3FFFF) for p in opts.pgns) if opts.pgns else att.feedback_pgns
    if opts.addresses or opts.pgns:
        att = la25.Attribution(devices=devices, feedback_pgns=pgns, command_pgn=att.command_pgn,
                               own_address=att.own_address, layouts=att.layouts)
    return att


def run_decode(name: str, path: str, stats: bool, out: IO[str] | None = None,
               options: DecodeOptions | None = None) -> int:
    out = out or sys.stdout
    opts = options or _OPTIONS.get() or DecodeOptions()
    fn = decoder_for(name)
    if opts.given:
        if name != "la25":
            raise InputError("decode", [f"--config, --address and --pgn are for la25, not {name}"])
        att = la25_attribution(opts)
        la25_fn = fn
        fn = lambda data: la25_fn(data, att)  # type: ignore[call-arg]  # noqa: E731
    try:
        data = sys.stdin.buffer.read() if path == "-" else Path(path).read_bytes()
    except OSError as exc:
        raise InputError(path, [f"cannot read: {exc.strerror or exc}"]) from None
    counts: Counter[str] = Counter()
    t0 = time.perf_counter()
    for item in fn(data):
        counts["error" if "error" in item else str(item.get("type", "message"))] += 1
        if not stats:
            out.write(json.dumps(item, default=str) + "\n")
    dt = max(time.perf_counter() - t0, 1e-9)
    if stats:
        out.write(json.dumps({"bytes": len(data), "seconds": round(dt, 6),
                              "mb_per_s": round(len(data) / dt / 1e6, 3), "counts": dict(counts)}) + "\n")
    rejected = counts.pop("error", 0)
    if not counts:  # an empty output and exit 0 would read as "decoded, and it was fine"
        where = "stdin" if path == "-" else path
        what = (f"{rejected} frame{'s' if rejected != 1 else ''} rejected" if rejected
                else "no frame of this format found")
        hint = "the capture is empty" if not data else (
            f"is it another device's capture? (devices: {', '.join(sorted(DECODERS))})")
        print(f"decode {name}: nothing decoded from {where} ({len(data)} bytes; {what}): {hint}", file=sys.stderr)
        return Exit.CHECK
    return Exit.OK
