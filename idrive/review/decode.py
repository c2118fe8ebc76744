"""``idrive decode DEVICE [FILE|-]``: a byte capture to JSON lines, through the real codecs.

Each driver package provides ``decode.decode_capture(data: bytes) -> Iterator[dict]``: one dict
per message, and ``{"error": reason, "raw": hex}`` per rejected frame. Looked up lazily by name,
like the backends, so ``idrive`` does not import every driver.
"""

from __future__ import annotations

import importlib
import json
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from idrive.errors import InputError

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


def run_decode(name: str, path: str, stats: bool, out: IO[str] | None = None) -> int:
    out = out or sys.stdout
    fn = decoder_for(name)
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
    return 0
