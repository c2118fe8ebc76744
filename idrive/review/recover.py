"""``idrive log recover IN OUT``: every readable record of a damaged recording into a new, finished, indexed file.

A tool of ours never destroys a recording (DESIGN.md principle 9), so:

- the input is only ever read; an output that *is* the input — the same path, a symlink to it, a
  hard link (same device and inode) — is refused before anything is opened for writing;
- the copy is written to a temporary file next to the output and renamed over it only once it is
  finished; an output that exists already is refused unless ``force``;
- the read goes through the damage (``idrive.recording.mcapwalk``): a corrupt chunk or record is
  skipped and every intact one after it kept, and the copy says what it lost — in the report, and
  in an ``idrive.recover`` metadata record (the damaged spans and the log times either side), so
  ``log check`` and ``log replay`` on the copy still know it is partial.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Message, Metadata
from mcap.writer import CompressionType, Writer

from idrive.errors import InputError
from idrive.recording.sink import Sink
from idrive.review.reader import RECOVER_METADATA, Recording, scan, skipped_report


def _same_file(src: Path, dst: Path) -> bool:
    if src.resolve() == dst.resolve():
        return True
    try:
        return os.path.samefile(src, dst)  # a hard link, or a path through another mount of it
    except OSError:
        return False  # dst does not exist (or src cannot be stat'ed: scan says so)


def recover(src: str | Path, dst: str | Path, force: bool = False) -> dict[str, Any]:
    """Copy every intact record of ``src`` into a new, finished, indexed ``dst``; report what was skipped."""
    s, d = Path(src), Path(dst)
    check_output(s, d, "recover", force)
    if not s.is_file():
        scan(s)  # raises the clear "cannot read" / "not an MCAP recording" error
    res = write_whole(d, lambda tmp: _copy(s, tmp), "the copy")
    res["output"] = str(d)
    return res


def check_output(src: Path, dst: Path, verb: str, force: bool) -> None:
    """A tool that copies a recording writes a new file: never its input, never a folder, never an
    existing file unless told to (``--force``)."""
    if _same_file(src, dst):
        raise InputError(str(dst), [f"is the input file ({src}): {verb} writes a new file and never "
                                    f"touches its input; give another output path"])
    if dst.is_dir():
        raise InputError(str(dst), ["is a directory: give the output file's path"])
    if (dst.exists() or dst.is_symlink()) and not force:
        raise InputError(str(dst), ["exists already: give a new path, or --force to replace it"])


def write_whole(dst: Path, write: Callable[[Path], dict[str, Any]], what: str) -> dict[str, Any]:
    """``write`` into a hidden file beside ``dst``, then renamed over it: ``dst`` is the whole copy or
    untouched, whatever stops the writing (a full disk, Ctrl-C)."""
    parent = dst.parent if str(dst.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise InputError(str(dst), [f"cannot write in {parent}: {exc.strerror or exc}"]) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        res = write(tmp)
        os.replace(tmp, dst)
    except OSError as exc:  # the output's disk, not the input: nothing was replaced
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise InputError(str(dst), [f"cannot write {what}: {exc.strerror or exc} (nothing was written)"]) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return res


class ChannelMap:
    """A source file's schemas and channels, registered once each in the copy as they are first met: the
    copy's ids are its own (a damaged source may name an id twice, or skip one)."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer  # mcap's Writer or idrive.recording.mcapfast.FastWriter: the same two calls
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}

    def __call__(self, rec: Recording, ch: Channel) -> int:
        cid = self.channel_ids.get(ch.id)
        if cid is None:
            sid = 0
            schema = rec.schemas.get(ch.schema_id)
            if schema is not None:
                sid = self.schema_ids.get(schema.id) or self.writer.register_schema(schema.name, schema.encoding,
                                                                                     schema.data)
                self.schema_ids[schema.id] = sid
            cid = self.channel_ids[ch.id] = self.writer.register_channel(ch.topic, ch.message_encoding, sid,
                                                                         dict(ch.metadata))
        return int(cid)


def _copy(src: Path, tmp: Path) -> dict[str, Any]:
    out = Sink(tmp)
    try:
        writer = Writer(out, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
        writer.start(profile="idrive", library="idrive log recover")
        channel = ChannelMap(writer)
        copied: Counter[str] = Counter()

        copied_by_channel: Counter[int] = Counter()

        def on_message(rec: Recording, ch: Channel, m: Message) -> None:
            writer.add_message(channel(rec, ch), m.log_time, m.data, m.publish_time, m.sequence)
            copied["messages"] += 1
            copied_by_channel[ch.id] += 1

        def on_record(r: Any) -> None:
            if isinstance(r, Attachment):
                writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                copied["attachments"] += 1
            elif isinstance(r, Metadata) and r.name != RECOVER_METADATA:
                writer.add_metadata(r.name, dict(r.metadata))
                copied["metadata"] += 1

        rec = scan(src, on_message, validate_crcs=True, on_record=on_record)
        lost = rec.lost_messages()
        by_topic = _lost_by_topic(rec, copied_by_channel)
        if rec.partial:
            writer.add_metadata(RECOVER_METADATA, loss_metadata(rec, src, by_topic))
        writer.finish()
        os.fsync(out.fileno())
    finally:
        out.close()
    return {"source": str(src), "messages": copied["messages"], "attachments": copied["attachments"],
            "metadata": copied["metadata"], "source_complete": rec.complete, "stopped_at": rec.error,
            "skipped": skipped_report(rec), "lost_messages": lost, "lost_by_topic": by_topic,
            "orphans": rec.orphans, "lossy": rec.partial or rec.orphans > 0}


def loss_metadata(rec: Recording, src: Path, by_topic: dict[str, int] | None) -> dict[str, str]:
    """The ``idrive.recover`` record of a copy of a file read in part: what its source lost, and where
    (``log slim`` writes it too, for a slim copy of a damaged file)."""
    lost = rec.lost_messages()
    return {"source": str(src), "skipped_spans": str(len(rec.skipped)),
            "skipped_bytes": str(sum(x.length for x in rec.skipped)),
            "source_complete": str(rec.complete).lower(),
            "lost_messages": "" if lost is None else str(lost),
            "lost_by_topic": json.dumps(by_topic) if by_topic is not None else "",
            "gaps_ns": ";".join(f"{a}-{b}" for a, b in rec.gaps),
            "reasons": "; ".join(x.describe() for x in rec.skipped[:20])}


def _lost_by_topic(rec: Recording, copied: Counter[int]) -> dict[str, int] | None:
    """Per topic, what the source's summary counts and the copy does not have (None: no summary)."""
    if rec.statistics is None:
        return None
    out: Counter[str] = Counter()
    for cid, n in rec.statistics.channel_message_counts.items():
        ch = rec.channels.get(cid)
        missing = n - copied.get(cid, 0)
        if ch is not None and missing > 0:
            out[ch.topic] += missing
    return dict(sorted(out.items()))
