"""A kept recording's size under other chunk periods, zstd levels and topic rates, without re-running the daemon.

``python -m idrive.bench.recsize FILE.mcap`` (e.g. one kept by ``idrive.bench.lean.bench_daemon(keep=...)``)
re-chunks the file's own message records (their payloads, times and channels as written) the way the
recorder would, and prints MB per field hour for each option, with the top topics alone: what a
longer chunk (what a power cut may cost), a higher zstd level (the writer thread's CPU), ``/pose`` at a
control rate, or leaving a topic out would buy toward 20 MB per field hour. Offline and approximate (100 bytes per chunk
for its record and index); the recording's own size is ``idrive bench``'s.
"""

from __future__ import annotations

import json
import struct
import sys
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

_HEAD = struct.Struct("<BQHIQQ")  # an MCAP message record's header
Record = tuple[str, int, int, int, int, bytes]  # topic, channel id, log time, publish time, sequence, data
TOP = ("/imu/raw", "/imu/imu", "/pose", "/nav/estimate", "/position/raw", "/slide/raw", "/power", "/slide/telemetry",
       "/tf")


def load(path: Path) -> list[Record]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return [(ch.topic, ch.id, m.log_time, m.publish_time, m.sequence, m.data)
                for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def mb_per_hour(records: Iterable[Record], span_s: float, chunk_s: float = 1.0, level: int = 3,
                chunk_bytes: int = 1 << 20) -> float:
    import zstandard

    cctx = zstandard.ZstdCompressor(level=level)
    total, buf, size, start = 0, [], 0, None
    for _t, cid, log_ns, pub_ns, seq, data in records:
        rec = _HEAD.pack(5, 22 + len(data), cid, seq, log_ns, pub_ns) + data
        buf.append(rec)
        size += len(rec)
        start = log_ns if start is None else start
        if log_ns - start >= chunk_s * 1e9 or size > chunk_bytes:
            total += len(cctx.compress(b"".join(buf))) + 100
            buf, size, start = [], 0, None
    if buf:
        total += len(cctx.compress(b"".join(buf))) + 100
    return round(total / 1e6 / (span_s / 3600.0), 1)


def decimate(records: list[Record], topic: str, keep_every: int) -> list[Record]:
    """``topic`` at 1/keep_every of its rate (e.g. /pose 200 -> 50 Hz: 4)."""
    seen: Counter[str] = Counter()
    out = []
    for r in records:
        if r[0] == topic:
            seen[topic] += 1
            if (seen[topic] - 1) % keep_every:
                continue
        out.append(r)
    return out


def options(path: Path) -> dict[str, Any]:
    recs = load(path)
    span = (max(r[2] for r in recs) - min(r[2] for r in recs)) / 1e9

    def alone(rs: list[Record], **kw: Any) -> dict[str, float]:
        return {t: mb_per_hour([r for r in rs if r[0] == t], span, **kw) for t in TOP}

    no_twin = [r for r in recs if r[0] != "/imu/imu"]
    rows: list[tuple[str, list[Record], dict[str, Any]]] = [
        ("as recorded (1 s chunks, zstd 3)", recs, {}),
        ("10 s chunks, zstd 3", recs, {"chunk_s": 10.0}),
        ("1 s chunks, zstd 7", recs, {"level": 7}),
        ("10 s chunks, zstd 7", recs, {"chunk_s": 10.0, "level": 7}),
        ("/pose at a quarter of its rate", decimate(recs, "/pose", 4), {}),
        ("without /imu/imu (the raw frames' decoded twin)", no_twin, {}),
        ("without /imu/imu, /pose at a quarter, 10 s, zstd 7", decimate(no_twin, "/pose", 4),
         {"chunk_s": 10.0, "level": 7}),
    ]
    out: dict[str, Any] = {"file": str(path), "recorded_s": round(span, 1), "options": {}}
    for label, rs, kw in rows:
        out["options"][label] = mb_per_hour(rs, span, **kw)
    out["topics_alone_as_recorded"] = alone(recs)
    out["topics_alone_10s_zstd7"] = alone(recs, chunk_s=10.0, level=7)
    return out


def slim_mb_per_hour(path: Path, rate_hz: float | None = None) -> dict[str, Any]:
    """The slim copy of a kept recording (``idrive log slim``, the uplink's file) beside the full one, both
    per field hour over the recording's own span (first to last message), and how long the copy took."""
    import tempfile
    import time

    from mcap.reader import make_reader

    from idrive.recording.slimjob import DEFAULT_RATE_HZ
    from idrive.review.slim import slim

    rate = DEFAULT_RATE_HZ if rate_hz is None else rate_hz
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{path}: no summary (not a finished recording)")
    stats = summary.statistics
    span = max(1e-9, (stats.message_end_time - stats.message_start_time) / 1e9)
    with tempfile.TemporaryDirectory() as d:
        w0, c0 = time.perf_counter(), time.process_time()
        res = slim(path, Path(d) / "slim.mcap", rate_hz=rate)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    hours = span / 3600.0
    return {"rate_hz": rate, "recorded_s": round(span, 1),
            "slim_mb_per_field_hour": round(res["bytes"] / 1e6 / hours, 2),
            "full_mb_per_field_hour": round(res["source_bytes"] / 1e6 / hours, 1), "ratio": res["ratio"],
            "messages": res["messages"], "source_messages": res["source_messages"],
            "dropped_topics": sorted(k for k, v in res["topics"].items() if v["how"] == "dropped"),
            "decimated_topics": sorted(k for k, v in res["topics"].items() if v["how"] == "decimated"),
            "slim_wall_s": round(wall, 2), "slim_cpu_s": round(cpu, 2)}


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m idrive.bench.recsize FILE.mcap")
    print(json.dumps(options(Path(sys.argv[1])), indent=1))
