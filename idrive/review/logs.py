"""Reading recordings back: ``idrive log info | export | check | recover | replay``.

Everything reads through the mcap package's ``StreamReader``, record by record, because a file
killed mid-write has no footer and no summary, and ``make_reader`` cannot open it (libraries.md
§1). The stream reader yields every intact record up to the damage; ``recover`` writes those into a
new, indexed file, which is what the upstream ``mcap recover`` does.
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from idrive.control.records import TOPIC_FAULT, TOPIC_POSE, FaultRecord, PoseRecord
from idrive.errors import InputError
from idrive.recording import foxglove
from idrive.recording.codec import TypeCodec, codec_from_path


@dataclass
class Recording:
    """What a pass over a file found: its records, and where (and why) reading stopped."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: int = 0
    complete: bool = False  # footer reached
    error: str | None = None
    end_offset: int = 0

    def attachment_json(self, name: str) -> Any:
        data = self.attachments.get(name)
        return json.loads(data) if data else None


class Progress:
    """A percentage on stderr while a long file is read (only on a terminal)."""

    def __init__(self, total: int, label: str, stream: IO[str] | None = None) -> None:
        self.total = max(total, 1)
        self.label = label
        self.stream = stream or sys.stderr
        self.on = self.stream.isatty() and total > 5_000_000
        self._last = -1

    def update(self, done: int) -> None:
        if self.on:
            pct = int(100 * done / self.total)
            if pct != self._last:
                self._last = pct
                self.stream.write(f"\r{self.label}: {pct:3d} %")
                self.stream.flush()

    def close(self) -> None:
        if self.on:
            self.stream.write("\r" + " " * (len(self.label) + 8) + "\r")


def _open(path: str | Path) -> IO[bytes]:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise InputError(str(path), [f"cannot read: {exc.strerror or exc}"]) from None


def scan(path: str | Path, on_message: Callable[[Recording, Channel, Message], None] | None = None,
         validate_crcs: bool = True, on_record: Callable[[Any], None] | None = None) -> Recording:
    """One pass over every intact record; never raises for a damaged file (``error`` says why)."""
    rec = Recording(Path(path))
    with _open(path) as f:
        size = os.fstat(f.fileno()).st_size
        progress = Progress(size, f"reading {Path(path).name}")
        reader = StreamReader(f, validate_crcs=validate_crcs, record_size_limit=max(size, 1024))
        in_data = True
        try:
            for i, r in enumerate(reader.records):
                if on_record is not None and in_data:
                    on_record(r)
                if isinstance(r, Message):
                    if in_data:
                        rec.messages += 1
                        if on_message is not None:
                            on_message(rec, rec.channels[r.channel_id], r)
                elif isinstance(r, Schema):
                    rec.schemas[r.id] = r
                elif isinstance(r, Channel):
                    rec.channels[r.id] = r
                elif isinstance(r, Attachment):
                    rec.attachments[r.name] = r.data
                elif isinstance(r, Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, DataEnd):
                    in_data = False
                elif isinstance(r, Footer):
                    rec.complete = True
                if i % 2000 == 0:
                    progress.update(f.tell())
                    rec.end_offset = f.tell()
        except Exception as exc:  # truncation shows as EndOfFile, struct.error, CRC errors...: catch all
            rec.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        rec.end_offset = f.tell()
        progress.close()
    return rec


# ---- decoding ----------------------------------------------------------------------------------
class Decoder:
    """JSON payloads back to the daemon's types where the channel names one, else plain dicts."""

    def __init__(self) -> None:
        self._codecs: dict[int, TypeCodec | None] = {}

    def __call__(self, ch: Channel, data: bytes) -> Any:
        if ch.id in self._codecs:
            codec = self._codecs[ch.id]
        else:
            path = ch.metadata.get("python_type")
            codec = self._codecs[ch.id] = codec_from_path(path) if path else None
        if codec is not None:
            try:
                return codec.load(data)
            except Exception:
                return json.loads(data)
        return json.loads(data)


def pose_from_foxglove(d: dict[str, Any], t: float) -> PoseRecord:
    """A /pose PoseInFrame back to the daemon's pose (heading wrapped: the record's is unwrapped)."""
    p, q = d["pose"]["position"], d["pose"]["orientation"]
    yaw = foxglove.Quaternion(**q).yaw_deg()
    return PoseRecord(t, p["x"], p["y"], p["z"], yaw, 0.0, 0.0, True)


def iter_messages(path: str | Path, topics: set[str] | None = None) -> Iterator[tuple[str, float, Any]]:
    """(topic, clock seconds, decoded message) in file order (= bus order); stops at damage."""
    yield from read_messages(path, topics)[1]


def read_messages(path: str | Path, topics: set[str] | None = None) -> tuple[Recording, list[tuple[str, float, Any]]]:
    """One pass: the recording (attachments, metadata) and its (topic, clock seconds, message) list."""
    out: list[tuple[str, float, Any]] = []
    dec = Decoder()
    epoch = [0.0]

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        if not epoch[0]:
            epoch[0] = float(rec.metadata.get("idrive", {}).get("clock_wall_epoch", 0.0))
        if topics is None or ch.topic in topics:
            out.append((ch.topic, m.log_time / 1e9 - epoch[0], dec(ch, m.data)))

    return scan(path, on), out


# ---- check and recover -------------------------------------------------------------------------
def check(path: str | Path) -> dict[str, Any]:
    """Readable (records parse), indexed (a summary make_reader can use), CRCs good."""
    rec = scan(path, validate_crcs=True)
    indexed, index_error = False, None
    try:
        with _open(path) as f:
            summary = make_reader(f).get_summary()
            indexed = summary is not None and bool(summary.chunk_indexes)
    except Exception as exc:
        index_error = f"{type(exc).__name__}: {exc}"
    crc_bad = rec.error is not None and "CRC" in rec.error
    return {"file": str(path), "messages": rec.messages, "complete": rec.complete, "indexed": indexed,
            "crc_ok": not crc_bad, "truncated": not rec.complete, "error": rec.error or index_error,
            "ok": rec.complete and indexed and rec.error is None}


def recover(src: str | Path, dst: str | Path) -> dict[str, Any]:
    """Copy every intact record of ``src`` into a new, finished, indexed ``dst``."""
    writer: Writer | None = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    copied = Counter[str]()
    out = open(dst, "wb")  # noqa: SIM115
    try:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="idrive", library="idrive log recover")

        def on_record(r: Any) -> None:
            assert writer is not None
            if isinstance(r, Schema) and r.id not in schema_ids:
                schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel) and r.id not in channel_ids:
                pending_channels[r.id] = r
                sid = schema_ids.get(r.schema_id, 0)
                channel_ids[r.id] = writer.register_channel(r.topic, r.message_encoding, sid, dict(r.metadata))
            elif isinstance(r, Message) and r.channel_id in channel_ids:
                writer.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
                copied["messages"] += 1
            elif isinstance(r, Attachment):
                writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                copied["attachments"] += 1
            elif isinstance(r, Metadata):
                writer.add_metadata(r.name, dict(r.metadata))
                copied["metadata"] += 1

        rec = scan(src, on_record=on_record, validate_crcs=True)
        writer.finish()
    finally:
        out.close()
    return {"source": str(src), "output": str(dst), "messages": copied["messages"],
            "attachments": copied["attachments"], "metadata": copied["metadata"],
            "source_complete": rec.complete, "stopped_at": rec.error, "lossy": not rec.complete}


# ---- info ----------------------------------------------------------------------------------------
def info(path: str | Path) -> dict[str, Any]:
    from idrive.control.summary import Summary

    counts: Counter[str] = Counter()
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    faults: list[dict[str, Any]] = []
    summary = Summary()
    stats: dict[str, Any] = {}
    dec = Decoder()

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        t = ch.topic
        counts[t] += 1
        first.setdefault(t, m.log_time)
        last[t] = m.log_time
        msg = dec(ch, m.data)
        if t == TOPIC_POSE and isinstance(msg, dict):
            msg = pose_from_foxglove(msg, m.publish_time / 1e9 - _epoch(rec))
        elif t == "/recorder/stats":
            stats.update(msg if isinstance(msg, dict) else vars_of(msg))
        if isinstance(msg, FaultRecord) and t == TOPIC_FAULT:
            faults.append({"t": round(msg.t, 3), "source": msg.source, "reason": msg.reason})
        summary.feed(t, msg)

    rec = scan(path, on)
    t0 = min(first.values(), default=0)
    t1 = max(last.values(), default=0)
    duration = (t1 - t0) / 1e9
    topics = {}
    for ch in rec.channels.values():
        n = counts[ch.topic]
        span = (last.get(ch.topic, 0) - first.get(ch.topic, 0)) / 1e9
        topics[ch.topic] = {"schema": rec.schemas[ch.schema_id].name if ch.schema_id in rec.schemas else "",
                            "count": n, "rate_hz": round((n - 1) / span, 3) if n > 1 and span > 0 else 0.0}
    mission_data = rec.attachment_json("mission.json")
    mission = None
    if mission_data:
        from idrive.control.mission import Mission

        try:
            mission = Mission.model_validate(mission_data)
        except Exception:
            mission = None
    figures = summary.result(mission)
    return {"file": str(path), "complete": rec.complete, "error": rec.error, "duration_s": round(duration, 3),
            "messages": rec.messages, "topics": topics, "dropped": int(stats.get("dropped", 0)),
            "faults": faults, "version": rec.metadata.get("idrive", {}).get("version", ""), "summary": figures}


def vars_of(obj: Any) -> dict[str, Any]:
    return {k: getattr(obj, k) for k in getattr(obj, "__slots__", ())} or dict(getattr(obj, "__dict__", {}))


def _epoch(rec: Recording) -> float:
    return float(rec.metadata.get("idrive", {}).get("clock_wall_epoch", 0.0))


# ---- export --------------------------------------------------------------------------------------
def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    if isinstance(d, list | tuple):
        out = {}
        for i, v in enumerate(d):
            out.update(_flatten(v, f"{prefix}{i}."))
        return out
    return {prefix[:-1]: d}


def export_csv(path: str | Path, topic: str, out: IO[str]) -> int:
    """One row per message of ``topic``: log time (s) and every field, nested ones dotted."""
    rows: list[dict[str, Any]] = []
    seen = [False]

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        if ch.topic == topic:
            seen[0] = True
            rows.append({"log_time_s": round(m.log_time / 1e9 - _epoch(rec), 6), **_flatten(json.loads(m.data))})

    rec = scan(path, on)
    if not seen[0]:
        known = sorted({c.topic for c in rec.channels.values()})
        raise InputError(str(path), [f"--topic: no messages on {topic!r}; topics: {', '.join(known)}"])
    columns: list[str] = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    w = csv.DictWriter(out, columns, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return len(rows)


def export_to_string(path: str | Path, topic: str) -> str:
    buf = io.StringIO()
    export_csv(path, topic, buf)
    return buf.getvalue()

