"""``idrive log slim IN OUT``: a small copy of a recording for the farm's mobile uplink.

The full recording stays on the tablet (the black box: every sample, every raw frame); what goes home
over a mobile link must be a few MB per field hour, and still open in ``idrive log info``, ``log plot``
and Foxglove. So the copy keeps:

- **every message of an event or low-rate topic, byte for byte**. By kind, whatever its rate in the
  file (a fault brings a burst of log lines and transitions): ``KEEP_ALL`` (faults, the journal, the
  state machine's transitions, rejections and inputs, the mission, strokes and legs, the status line,
  the power status, the recorder's own state and stats, the map's rows, the RPC requests and replies,
  injected faults, the invalid poses), and every ``/<device>/link`` and ``/<device>/fault`` (a link
  lost or a device's own fault is an event). Any other topic whose rate in the file (its messages
  less one over the span between its first and last) is at most ``HIGH_RATE_FACTOR`` (2) times the
  slim rate is kept whole too: thinning it would buy little and make its spacing irregular.
- **the other topics decimated to the slim rate** (default 5 Hz): the first message of each
  1/rate interval of log time, the intervals counted from the Unix epoch (so consecutive files, and
  the same file slimmed twice, keep the same messages: the result is deterministic).
- **no raw frames** (``/<device>/raw``, ``idrive.RawFrame``): the bytes on the wire are for re-running
  the codecs (``log replay``) on the tablet, and 200 Hz of float noise is most of a full recording.

Each kept message keeps its log time, publish time and sequence, its channel's topic, encoding,
metadata and schema; the attachments (config, mission) and the source's metadata are copied. An
``idrive.slim`` metadata record says what was left out, and of which recording: the source's file
name, SHA-256 and size, the rate, the rule, and per topic how many messages were kept of how many.
A damaged source is slimmed as far as it can be read (``scan`` reads through damage); the copy then
also carries the ``idrive.recover`` record ``log recover`` writes, so ``log check`` and ``log replay``
know what its source lost. The output is written like ``recover``'s: to a temporary file beside it,
renamed when finished; the input is never written, an existing output replaced only if asked.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Message, Metadata
from mcap.writer import CompressionType, IndexType

from idrive.errors import InputError
from idrive.recording.mcapfast import FastWriter
from idrive.recording.recorder import software_version
from idrive.recording.sink import Sink
from idrive.recording.slimjob import DEFAULT_RATE_HZ, MAX_RATE_HZ
from idrive.review.reader import RECOVER_METADATA, Recording, scan, skipped_report
from idrive.review.recover import ChannelMap, check_output, loss_metadata, write_whole

SLIM_METADATA = "idrive.slim"
HIGH_RATE_FACTOR = 2.0  # a topic over this many times the slim rate is decimated (unless it is an event topic)
KEEP_ALL = frozenset({
    "/fault", "/log", "/fsm/transition", "/fsm/rejected", "/fsm/input", "/mission", "/stroke", "/nav/leg",
    "/status", "/power/status", "/recorder/state", "/recorder/stats", "/field/rows", "/sim/fault",
    "/pose/invalid", "/rpc/request", "/rpc/reply", "/rpc/client",
})
KEEP_ALL_SUFFIXES = ("/link", "/fault")
RAW_SCHEMA = "idrive.RawFrame"
RULE = (f"raw frames (/<device>/raw) dropped; every message kept of {', '.join(sorted(KEEP_ALL))}, "
        f"every /<device>/link and /<device>/fault, and of any topic at most {HIGH_RATE_FACTOR:g}x the rate; "
        "the other topics: the first message of each 1/rate interval of log time (from the Unix epoch)")
# Chunks: the copy is written offline, not a black box that a power cut may cut, so a chunk is closed by
# size alone, bigger than the recorder's one-second ones, and compressed harder: the uplink pays for bytes.
CHUNK_BYTES = 4 * 1024 * 1024
ZSTD_LEVEL = 19


def is_raw(topic: str, schema_name: str) -> bool:
    return topic.endswith("/raw") or schema_name == RAW_SCHEMA


def is_event(topic: str) -> bool:
    return topic in KEEP_ALL or topic.endswith(KEEP_ALL_SUFFIXES)


@dataclass
class _Topic:
    schema: str = ""
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    kept: int = 0
    how: str = "all"  # all | decimated | dropped
    last_bucket: int = -(2**62)

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        if self.count < 2:
            return 0.0
        return (self.count - 1) / span if span > 0 else float("inf")


@dataclass
class _Plan:
    rate_hz: float
    topics: dict[str, _Topic] = field(default_factory=dict)

    def decide(self) -> None:
        for name, t in self.topics.items():
            if is_raw(name, t.schema):
                t.how = "dropped"
            elif is_event(name) or t.rate_hz <= HIGH_RATE_FACTOR * self.rate_hz:
                t.how = "all"
            else:
                t.how = "decimated"


def _survey(src: Path, rate_hz: float) -> tuple[_Plan, Recording]:
    """The first pass: each topic's count and span, from which its treatment follows."""
    plan = _Plan(rate_hz)

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        t = plan.topics.get(ch.topic)
        if t is None:
            schema = rec.schemas.get(ch.schema_id)
            t = plan.topics[ch.topic] = _Topic(schema=schema.name if schema is not None else "", first_ns=m.log_time)
        t.count += 1
        t.first_ns = min(t.first_ns, m.log_time)
        t.last_ns = max(t.last_ns, m.log_time)

    rec = scan(src, on)
    plan.decide()
    return plan, rec


def sha256_of(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def slim(src: str | Path, dst: str | Path, rate_hz: float = DEFAULT_RATE_HZ, force: bool = False) -> dict[str, Any]:
    """Write the slim copy of ``src`` to ``dst``; report what was kept and left out (``partial``: the
    source could be read only in part, and the copy holds what was readable)."""
    s, d = Path(src), Path(dst)
    if not (0 < rate_hz <= MAX_RATE_HZ):
        raise InputError("--rate", [f"must be > 0 and <= {MAX_RATE_HZ:g} Hz (got {rate_hz:g})"])
    check_output(s, d, "slim", force)
    plan, first = _survey(s, rate_hz)  # raises the clear "cannot read" / "not an MCAP recording" error
    res = write_whole(d, lambda tmp: _write(s, tmp, plan, first), "the slim copy")
    res["output"] = str(d)
    res["bytes"] = d.stat().st_size
    res["ratio"] = round(res["bytes"] / res["source_bytes"], 4) if res["source_bytes"] else None
    return res


def _write(src: Path, tmp: Path, plan: _Plan, first: Recording) -> dict[str, Any]:
    period_ns = max(1, round(1e9 / plan.rate_hz))
    topics = plan.topics
    out = Sink(tmp)
    try:
        writer = FastWriter(out, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD,
                            index_types=IndexType.ALL & ~IndexType.MESSAGE, zstd_level=ZSTD_LEVEL)
        writer.start(profile="idrive", library=f"idrive log slim {software_version()}")
        channel = ChannelMap(writer)
        read: Counter[int] = Counter()

        def on_message(rec: Recording, ch: Channel, m: Message) -> None:
            read[ch.id] += 1
            t = topics.get(ch.topic)
            if t is None or t.how == "dropped":
                return
            if t.how == "decimated":
                bucket = m.log_time // period_ns
                if bucket <= t.last_bucket:
                    return
                t.last_bucket = bucket
            t.kept += 1
            writer.put(channel(rec, ch), m.log_time, m.data, m.publish_time, m.sequence)

        def on_record(r: Any) -> None:
            if isinstance(r, Attachment):
                writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
            elif isinstance(r, Metadata) and r.name not in (SLIM_METADATA, RECOVER_METADATA):
                writer.add_metadata(r.name, dict(r.metadata))

        rec = scan(src, on_message, validate_crcs=True, on_record=on_record)
        source_recovery = first.metadata.get(RECOVER_METADATA)
        if rec.damaged:
            writer.add_metadata(RECOVER_METADATA, loss_metadata(rec, src, _lost_by_topic(rec, read)))
        elif source_recovery is not None:  # a recovered copy's holes are this copy's holes too
            writer.add_metadata(RECOVER_METADATA, dict(source_recovery))
        size = src.stat().st_size
        per_topic = {name: {"how": t.how, "kept": t.kept, "of": t.count, "rate_hz": _rate(t.rate_hz)}
                     for name, t in sorted(topics.items())}
        meta = {
            "source": src.name, "source_path": str(src), "source_sha256": sha256_of(src), "source_bytes": str(size),
            "source_messages": str(rec.messages), "source_complete": str(not rec.damaged).lower(),
            "messages": str(sum(t.kept for t in topics.values())), "rate_hz": f"{plan.rate_hz:g}",
            "rule": RULE, "topics": json.dumps(per_topic, sort_keys=True),
            "dropped_topics": ",".join(n for n, t in sorted(topics.items()) if t.how == "dropped"),
            "decimated_topics": ",".join(n for n, t in sorted(topics.items()) if t.how == "decimated"),
            "version": software_version(),
        }
        writer.add_metadata(SLIM_METADATA, meta)
        writer.finish()
        os.fsync(out.fileno())
    finally:
        out.close()
    return {"source": str(src), "source_sha256": meta["source_sha256"], "source_bytes": size,
            "source_messages": rec.messages, "messages": int(meta["messages"]), "rate_hz": plan.rate_hz,
            "topics": per_topic, "partial": rec.damaged, "stopped_at": rec.error,
            "skipped": skipped_report(rec)}


def _rate(r: float) -> float | None:
    return round(r, 3) if r != float("inf") else None


def _lost_by_topic(rec: Recording, read: Counter[int]) -> dict[str, int] | None:
    if rec.statistics is None:
        return None
    out: Counter[str] = Counter()
    for cid, n in rec.statistics.channel_message_counts.items():
        ch = rec.channels.get(cid)
        if ch is not None and n > read.get(cid, 0):
            out[ch.topic] += n - read.get(cid, 0)
    return dict(sorted(out.items()))


def slim_of(rec: Recording) -> dict[str, Any] | None:
    """For a slim copy: what it is a copy of and what it left out, for ``log info`` (None: not a slim copy)."""
    meta = rec.metadata.get(SLIM_METADATA)
    if meta is None:
        return None
    try:
        topics = json.loads(meta.get("topics", "{}"))
    except ValueError:
        topics = {}
    dropped = {k: v.get("of") for k, v in topics.items() if isinstance(v, dict) and v.get("how") == "dropped"}
    decimated = {k: f"{v.get('kept')} of {v.get('of')}" for k, v in topics.items()
                 if isinstance(v, dict) and v.get("how") == "decimated"}
    return {"source": meta.get("source", ""), "source_sha256": meta.get("source_sha256", ""),
            "source_bytes": int(meta["source_bytes"]) if meta.get("source_bytes", "").isdigit() else None,
            "source_complete": meta.get("source_complete") == "true", "rate_hz": meta.get("rate_hz", ""),
            "dropped": dropped, "decimated": decimated}

