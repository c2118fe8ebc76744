"""Reading recordings back: ``idrive log info | export | check | recover | replay``.

Everything reads through ``idrive.recording.mcapwalk``, record by record, because a file killed
mid-write has no footer and no summary (``make_reader`` cannot open it, libraries.md §1), and a
file with a bad sector in the middle must not stop at it: the walk verifies each chunk and
resynchronises after damage, so every intact record is read, before and after, and what was skipped
is said (``Recording.skipped``). Channels and schemas come from the records, and from the file's
summary when it has one (a damaged chunk may have held a channel's only definition). A file that is
not MCAP at all is an ``InputError`` naming it: every ``log`` verb exits 2 on it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import mmap
import os
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema, Statistics

from idrive.control.records import TOPIC_FAULT, TOPIC_POSE, FaultRecord, PoseRecord
from idrive.errors import InputError
from idrive.recording import foxglove
from idrive.recording.codec import TypeCodec, codec_from_path
from idrive.recording.mcapwalk import NotMcap, Skipped, Walk, check_magic

RECOVER_METADATA = "idrive.recover"  # what ``recover`` could not copy, written into the copy


@dataclass
class Recording:
    """What a pass over a file found: its records, what could not be read, and where reading ended."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: int = 0
    complete: bool = False  # footer reached
    error: str | None = None
    end_offset: int = 0
    skipped: list[Skipped] = field(default_factory=list)  # damaged spans, in file order
    orphans: int = 0  # messages read whose channel is defined nowhere readable
    statistics: Statistics | None = None  # the file's own counts, when its summary is intact

    def attachment_json(self, name: str) -> Any:
        data = self.attachments.get(name)
        return json.loads(data) if data else None

    @property
    def partial(self) -> bool:
        """Not all of the recording was read: damage, a missing end, or a recovered copy of such a file."""
        return bool(self.skipped) or not self.complete or bool(self.recovered_gaps)

    @property
    def recovered_gaps(self) -> list[tuple[int, int]]:
        """For a copy written by ``recover``: the (after, before) log times (ns) of what its source lost."""
        meta = self.metadata.get(RECOVER_METADATA, {})
        out = []
        for part in filter(None, meta.get("gaps_ns", "").split(";")):
            with contextlib.suppress(ValueError):
                a, b = part.split("-")
                out.append((int(a), int(b)))
        return out

    @property
    def gaps(self) -> list[tuple[int, int]]:
        """Every hole in the record, as the log times (ns) either side: this file's damage and its source's."""
        own = [(s.after_ns, s.before_ns) for s in self.skipped]
        return sorted(self.recovered_gaps + own)

    def lost_messages(self) -> int | None:
        """Messages the file's own summary counts and the read did not find (None: no summary to tell)."""
        if self.statistics is None:
            return None
        return max(0, self.statistics.message_count - self.messages)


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
    """The file, opened for reading, known to start like an MCAP file; else an ``InputError`` saying why."""
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise InputError(str(path), [f"cannot read: {exc.strerror or exc}"]) from None
    try:
        check_magic(f.read(8), "the file")
    except NotMcap as exc:
        f.close()
        raise InputError(str(path), [str(exc)]) from None
    f.seek(0)
    return f


def _summary_of(f: IO[bytes]) -> Any:
    """The file's summary section, if its footer and summary are intact (else None)."""
    try:
        return make_reader(f).get_summary()
    except Exception:  # a truncated or damaged end: no summary, which is what we are here for
        return None


def scan(path: str | Path, on_message: Callable[[Recording, Channel, Message], None] | None = None,
         validate_crcs: bool = True, on_record: Callable[[Any], None] | None = None) -> Recording:
    """One pass over every intact record; never raises for a damaged file (``skipped`` says what was
    not read, ``error`` sums it up). ``on_record`` gets the data section's records, a chunk's one by one."""
    rec = Recording(Path(path))
    with _open(path) as f:
        summary = _summary_of(f)
        if summary is not None:
            rec.schemas.update(summary.schemas)
            rec.channels.update(summary.channels)
            rec.statistics = summary.statistics
        size = os.fstat(f.fileno()).st_size
        progress = Progress(size, f"reading {Path(path).name}")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            walk = Walk(buf, validate_crcs=validate_crcs, name=str(path))
            in_data = True
            for i, item in enumerate(walk):
                r = item.record
                if isinstance(r, DataEnd):
                    in_data = False
                elif isinstance(r, Footer):
                    rec.complete = True
                if not in_data:
                    continue
                for inner in item.inner if isinstance(r, Chunk) else [r]:
                    _take(rec, inner, on_message, on_record)
                if i % 200 == 0:
                    progress.update(item.offset)
            rec.skipped = walk.skipped
            rec.end_offset = walk.end_offset
        progress.close()
    if rec.skipped:
        first = rec.skipped[0]
        more = f" (and {len(rec.skipped) - 1} more damaged spans)" if len(rec.skipped) > 1 else ""
        rec.error = f"skipped {first.describe()}{more}"
    elif not rec.complete:
        rec.error = f"the file ends at byte {rec.end_offset} without its footer (truncated)"
    return rec


def _take(rec: Recording, r: Any, on_message: Callable[[Recording, Channel, Message], None] | None,
          on_record: Callable[[Any], None] | None) -> None:
    if isinstance(r, Message):
        ch = rec.channels.get(r.channel_id)
        if ch is None:
            rec.orphans += 1
            return
        rec.messages += 1
        if on_record is not None:
            on_record(r)
        if on_message is not None:
            on_message(rec, ch, r)
        return
    if isinstance(r, Schema):
        rec.schemas[r.id] = r
    elif isinstance(r, Channel):
        rec.channels[r.id] = r
    elif isinstance(r, Attachment):
        rec.attachments[r.name] = r.data
    elif isinstance(r, Metadata):
        rec.metadata[r.name] = dict(r.metadata)
    if on_record is not None:
        on_record(r)


def skipped_report(rec: Recording) -> list[dict[str, Any]]:
    """The damaged spans, for people: where, how big, why, and the run's time either side (s)."""
    epoch = _epoch(rec)
    return [{"offset": s.offset, "bytes": s.length, "reason": s.reason,
             "after_s": round(s.after_ns / 1e9 - epoch, 6) if s.after_ns else None,
             "before_s": round(s.before_ns / 1e9 - epoch, 6) if s.before_ns else None} for s in rec.skipped]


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


def read_messages(path: str | Path, topics: set[str] | None = None
                  ) -> tuple[Recording, list[tuple[str, float, Any]]]:
    """One pass: the recording's records, and (topic, clock seconds, decoded message) in file order
    (= bus order), every readable one (a damaged span is skipped: ``Recording.skipped``)."""
    out: list[tuple[str, float, Any]] = []
    dec = Decoder()
    epoch = [0.0]

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        if not epoch[0]:
            epoch[0] = float(rec.metadata.get("idrive", {}).get("clock_wall_epoch", 0.0))
        if topics is None or ch.topic in topics:
            out.append((ch.topic, m.log_time / 1e9 - epoch[0], dec(ch, m.data)))

    rec = scan(path, on)
    return rec, out


def iter_messages(path: str | Path, topics: set[str] | None = None) -> Iterator[tuple[str, float, Any]]:
    """(topic, clock seconds, decoded message) in file order (= bus order), every readable one."""
    yield from read_messages(path, topics)[1]


# ---- check and recover -------------------------------------------------------------------------
def check(path: str | Path) -> dict[str, Any]:
    """Readable (every record parses, every chunk verifies), complete (footer), indexed (a summary
    ``make_reader`` can use). ``partial``: some of the recording could not be read (or, for a copy
    ``recover`` wrote, its source could not)."""
    rec = scan(path, validate_crcs=True)
    indexed, index_error = False, None
    try:
        with _open(path) as f:
            summary = make_reader(f).get_summary()
            indexed = summary is not None and bool(summary.chunk_indexes)
    except InputError:
        raise
    except Exception as exc:
        index_error = f"{type(exc).__name__}: {exc}"
    crc_bad = any("CRC" in x.reason or "corrupt" in x.reason.lower() for x in rec.skipped)
    out: dict[str, Any] = {
        "file": str(path), "messages": rec.messages, "complete": rec.complete, "indexed": indexed,
        "crc_ok": not crc_bad, "truncated": not rec.complete, "error": rec.error or index_error,
        "ok": rec.complete and indexed and rec.error is None and not rec.recovered_gaps,
        "partial": rec.partial, "skipped": skipped_report(rec), "lost_messages": rec.lost_messages()}
    if rec.recovered_gaps:
        out["recovered_from"] = dict(rec.metadata.get(RECOVER_METADATA, {}))
    return out


def recover(src: str | Path, dst: str | Path, force: bool = False) -> dict[str, Any]:
    """Every intact record of ``src`` into a new, finished, indexed ``dst`` (``idrive.review.recover``)."""
    from idrive.review.recover import recover as _recover

    return _recover(src, dst, force)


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
    out = {"file": str(path), "complete": rec.complete, "error": rec.error, "duration_s": round(duration, 3),
           "messages": rec.messages, "topics": topics, "dropped": int(stats.get("dropped", 0)),
           "faults": faults, "version": rec.metadata.get("idrive", {}).get("version", ""), "summary": figures}
    if rec.partial:
        out.update(partial=True, skipped=skipped_report(rec), lost_messages=rec.lost_messages())
    return out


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

