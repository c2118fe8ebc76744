"""Reading recordings back: ``idrive log info | export | check | recover | replay``.

The reading itself (``scan``: every intact record, through damage; a file that is not MCAP is an
``InputError``) is ``idrive.review.reader``; ``recover`` is ``idrive.review.recover``.
"""

from __future__ import annotations

import csv
import io
import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import Channel, Message

from hal.messages import TOPIC_SIM_TRUTH, SimTruth
from idrive.control.records import TOPIC_FAULT, TOPIC_POSE, FaultRecord, PoseRecord
from idrive.errors import InputError
from idrive.recording import foxglove
from idrive.review.payload import Decoder
from idrive.review.reader import (
    RECOVER_METADATA,
    Progress,
    Recording,
    epoch_of,
    open_recording,
    scan,
    skipped_report,
)
from idrive.review.recover import recover

__all__ = ["RECOVER_METADATA", "Decoder", "Progress", "Recording", "check", "export_csv", "export_jsonl", "info",
           "iter_messages", "read_messages", "recover", "scan", "skipped_report"]


# ---- decoding ----------------------------------------------------------------------------------
# ``Decoder`` (idrive.review.payload): JSON or protobuf payloads back to the daemon's types.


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
            out.append((ch.topic, m.log_time / 1e9 - epoch[0], dec(ch, m.data, rec.schemas.get(ch.schema_id))))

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
        with open_recording(path) as f:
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
        "ok": rec.complete and indexed and rec.error is None and index_error is None,
        "partial": rec.damaged, "skipped": skipped_report(rec), "lost_messages": rec.lost_messages()}
    recovered = recovered_from(rec)
    if recovered is not None:
        out["recovered_from"] = recovered
    return out


def recovered_from(rec: Recording) -> dict[str, Any] | None:
    """For a copy ``recover`` wrote: what its source lost, for people (None for any other file).

    The copy itself is whole, so ``check`` passes it; this says what it does not hold."""
    meta = rec.metadata.get(RECOVER_METADATA)
    if meta is None:
        return None
    epoch = epoch_of(rec)

    def count(key: str) -> int | None:
        text = meta.get(key, "")
        return int(text) if text.isdigit() else None

    out: dict[str, Any] = {"source": meta.get("source", ""), "source_complete": meta.get("source_complete") == "true",
                           "damaged_spans": count("skipped_spans") or 0, "bytes_skipped": count("skipped_bytes") or 0,
                           "lost_messages": count("lost_messages"),
                           # the run's time either side of each hole (no "before": the source ended in it)
                           "gaps": [{"after_s": round(a / 1e9 - epoch, 3) if a else None,
                                     "before_s": round(b / 1e9 - epoch, 3) if b else None}
                                    for a, b in rec.recovered_gaps]}
    try:
        by_topic = json.loads(meta["lost_by_topic"]) if meta.get("lost_by_topic") else None
    except ValueError:
        by_topic = None
    if by_topic:
        out["lost_by_topic"] = by_topic
    if meta.get("reasons"):
        out["reasons"] = meta["reasons"]
    return out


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
        if not counts:  # the first message: the config is attached as the file opens (the tool's place)
            summary.use_config(rec.attachment_json("config.json"))
        counts[t] += 1
        first.setdefault(t, m.log_time)
        last[t] = m.log_time
        msg = dec(ch, m.data, rec.schemas.get(ch.schema_id))
        if t == TOPIC_POSE and isinstance(msg, dict):
            msg = pose_from_foxglove(msg, m.publish_time / 1e9 - epoch_of(rec))
        elif t == "/recorder/stats":
            stats.update(msg if isinstance(msg, dict) else vars_of(msg))
        if isinstance(msg, FaultRecord) and t == TOPIC_FAULT:
            faults.append({"t": round(msg.t, 3), "source": msg.source, "reason": msg.reason})
        elif isinstance(msg, SimTruth) and t == TOPIC_SIM_TRUTH:  # a simulated run: the truth's heading beside
            summary.reference_heading("truth", msg.heading_deg)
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
    if rec.damaged:
        out.update(partial=True, skipped=skipped_report(rec), lost_messages=rec.lost_messages())
    recovered = recovered_from(rec)
    if recovered is not None:
        out["recovered_from"] = recovered
    from idrive.review.slim import slim_of

    slimmed = slim_of(rec)
    if slimmed is not None:
        out["slim_of"] = slimmed
    return out


def vars_of(obj: Any) -> dict[str, Any]:
    return {k: getattr(obj, k) for k in getattr(obj, "__slots__", ())} or dict(getattr(obj, "__dict__", {}))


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
    """One row per message of ``topic``: log time (s) and every field, nested ones dotted. Returns the
    rows written: 0 (nothing written) for a topic without messages, which is a finding, not an error (a run
    with no fault has no ``/fault``)."""
    rows: list[dict[str, Any]] = []
    seen = [False]
    dec = Decoder()

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        if ch.topic == topic:
            seen[0] = True
            payload = dec.as_json(ch, m.data, rec.schemas.get(ch.schema_id))
            rows.append({"log_time_s": round(m.log_time / 1e9 - epoch_of(rec), 6), **_flatten(payload)})

    scan(path, on)
    if not seen[0]:
        return 0  # no header either: there are no columns to name (the CLI says why on stderr)
    columns: list[str] = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    w = csv.DictWriter(out, columns, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return len(rows)


def export_jsonl(path: str | Path, topic: str, out: IO[str]) -> int:
    """One JSON object a line per message of ``topic``, as recorded (nothing flattened, arrays whole):
    ``topic``, ``log_time_ns`` (Unix), ``log_time_s`` (the run's clock, as the CSV's column) and
    ``message``, the recorded payload as JSON (``payload.Decoder.as_json``: NaN is null, bytes base64, either
    encoding). Written while reading: a long recording is never held in memory, and ``jq`` can start at once."""
    n = [0]
    dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
    dec = Decoder()

    def on(rec: Recording, ch: Channel, m: Message) -> None:
        if ch.topic == topic:
            n[0] += 1
            out.write(dumps({"topic": topic, "log_time_ns": m.log_time,
                             "log_time_s": round(m.log_time / 1e9 - epoch_of(rec), 6),
                             "message": dec.as_json(ch, m.data, rec.schemas.get(ch.schema_id))}) + "\n")

    scan(path, on)
    return n[0]


def export_to_string(path: str | Path, topic: str) -> str:
    buf = io.StringIO()
    export_csv(path, topic, buf)
    return buf.getvalue()

