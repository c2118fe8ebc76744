"""Finish, in place, an MCAP file that a failed write left without its end.

When a write fails (disk full, I/O error) the mcap ``Writer`` cannot go on, and the file ends at its
last whole record (the recorder's sink cuts a half-written record off at once). Once the disk has room
again, ``seal`` writes what ``Writer.finish`` would have: the data end, a summary (schemas, channels,
statistics, and the chunk, attachment and metadata indexes, all rebuilt from the records themselves)
and the footer. The file then opens indexed in Foxglove, ``mcap`` and ``idrive log``, with everything
it held.

It only ever appends after the last intact record: a file with damage anywhere but its tail is left
as it is (``idrive log recover`` copies it), and a failed seal cuts its own bytes off again, so a seal
never makes a recording worse.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from idrive.recording.mcapwalk import MAGIC, SUMMARY_OPCODES, Walk


@dataclass(frozen=True)
class SealHints:
    """What the writer knows of the file it was writing when the write failed: the schemas and channels
    it registered and the messages it knows reached the disk (per channel id, and their log times).
    With them, ``seal`` takes each chunk by its header instead of inflating and counting it: seconds
    less of the writer thread's time (and of the interpreter lock) for a file of hundreds of MB."""

    schemas: tuple[Schema, ...]
    channels: tuple[Channel, ...]
    counts: dict[int, int]
    start_ns: int
    end_ns: int


@dataclass(frozen=True, slots=True)
class Sealed:
    path: Path
    messages: int
    chunks: int
    cut_bytes: int  # bytes of a half-written record removed from the tail
    already: bool = False  # the file was complete: nothing done


class SealError(RuntimeError):
    """The file cannot be sealed in place (damage before its end); it was left untouched."""


def seal(path: str | Path, fsync: bool = True, hints: SealHints | None = None) -> Sealed:
    """Write the summary and footer of ``path``; raises ``OSError`` (disk still full: the file is
    left as it was) or ``SealError`` (damage before the tail: left untouched). Without ``hints``
    every chunk is verified and counted from the file itself."""
    p = Path(path)
    with open(p, "r+b") as f:
        size = os.fstat(f.fileno()).st_size
        if size < len(MAGIC):
            raise SealError(f"{p}: {size} bytes, not even the MCAP magic")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            summary, info = _rebuild(p, buf, hints)
        if summary is None:
            return info
        cut = info.cut_bytes
        data_end = size - cut
        f.seek(data_end)
        f.truncate()
        try:
            f.write(summary)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        except OSError:
            with contextlib.suppress(OSError):
                f.truncate(data_end)  # never leave half a summary behind
            raise
    return info


def _rebuild(p: Path, buf: mmap.mmap, hints: SealHints | None) -> tuple[bytes | None, Sealed]:
    walk = Walk(buf, validate_crcs=hints is None, name=str(p), inner=hints is None)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = defaultdict(int)
    chunk_indexes: list[ChunkIndex] = []
    attachment_indexes: list[AttachmentIndex] = []
    metadata_indexes: list[MetadataIndex] = []
    attachments = metadata = 0
    t0, t1 = 0, 0
    cut_at: int | None = None
    for item in walk:
        rec = item.record
        if isinstance(rec, Footer):
            # the walk yields a footer only with its closing magic after it; complete only if that
            # magic ends the file: bytes after it (a torn write past the end) are cut, or readers,
            # which find the footer from the file's last bytes, seek into them
            end = item.offset + item.length + len(MAGIC)
            n, chunks = sum(counts.values()), len(chunk_indexes)
            if end == len(buf):
                return None, Sealed(p, n, chunks, 0, already=True)
            return b"", Sealed(p, n, chunks, len(buf) - end)
        if cut_at is not None:
            continue  # in the summary: only a footer after it matters
        if isinstance(rec, DataEnd) or buf[item.offset] in SUMMARY_OPCODES:
            cut_at = item.offset  # a summary begun and not finished: written again whole
            continue
        records = item.inner if isinstance(rec, Chunk) else [rec]
        for r in records:
            if isinstance(r, Schema):
                schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                channels.setdefault(r.id, r)
            elif isinstance(r, Message):
                counts[r.channel_id] += 1
                t0 = r.log_time if not t0 else min(t0, r.log_time)
                t1 = max(t1, r.log_time)
        if isinstance(rec, Chunk):
            chunk_indexes.append(ChunkIndex(
                message_start_time=rec.message_start_time, message_end_time=rec.message_end_time,
                chunk_start_offset=item.offset, chunk_length=item.length, message_index_offsets={},
                message_index_length=0, compression=rec.compression, compressed_size=len(rec.data),
                uncompressed_size=rec.uncompressed_size))
        elif isinstance(rec, MessageIndex) and chunk_indexes:
            last = chunk_indexes[-1]
            last.message_index_offsets[rec.channel_id] = item.offset
            last.message_index_length = item.offset + item.length - (last.chunk_start_offset + last.chunk_length)
        elif isinstance(rec, Attachment):
            attachments += 1
            attachment_indexes.append(AttachmentIndex(
                offset=item.offset, length=item.length, log_time=rec.log_time, create_time=rec.create_time,
                data_size=len(rec.data), name=rec.name, media_type=rec.media_type))
        elif isinstance(rec, Metadata):
            metadata += 1
            metadata_indexes.append(MetadataIndex(offset=item.offset, length=item.length, name=rec.name))
    if walk.skipped and (cut_at is None or walk.skipped[0].offset < cut_at):
        first = walk.skipped[0]
        if first.offset + first.length < len(buf):  # damage followed by more records: not ours to cut
            raise SealError(f"{p}: damaged before its end ({first.describe()}); "
                            f"`idrive log recover` copies what is readable")
    data_end = cut_at if cut_at is not None else walk.end_offset
    if hints is not None:
        schemas = {s.id: s for s in hints.schemas}
        channels = {c.id: c for c in hints.channels}
        counts = defaultdict(int, hints.counts)
        t0, t1 = hints.start_ns, hints.end_ns
    stats = Statistics(message_count=sum(counts.values()), schema_count=len(schemas), channel_count=len(channels),
                       attachment_count=attachments, metadata_count=metadata, chunk_count=len(chunk_indexes),
                       message_start_time=t0, message_end_time=t1, channel_message_counts=dict(counts))
    summary = _summary(data_end, list(schemas.values()), list(channels.values()), stats, chunk_indexes,
                       attachment_indexes, metadata_indexes)
    return summary, Sealed(p, stats.message_count, len(chunk_indexes), len(buf) - data_end)


def _summary(data_end: int, schemas: list[Schema], channels: list[Channel], stats: Statistics,
             chunks: list[ChunkIndex], attachments: list[AttachmentIndex], metadata: list[MetadataIndex]) -> bytes:
    """DataEnd, the summary section, the footer and the closing magic, as ``Writer.finish`` lays them out."""
    head = RecordBuilder()
    DataEnd(0).write(head)
    summary_start = data_end + head.count
    b = RecordBuilder()
    offsets: list[SummaryOffset] = []
    for opcode, group in ((Opcode.SCHEMA, schemas), (Opcode.CHANNEL, channels), (Opcode.STATISTICS, [stats]),
                          (Opcode.CHUNK_INDEX, chunks), (Opcode.ATTACHMENT_INDEX, attachments),
                          (Opcode.METADATA_INDEX, metadata)):
        start = b.count
        for rec in group:
            rec.write(b)
        if b.count > start:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=b.count - start))
    summary_offset_start = summary_start + b.count
    for off in offsets:
        off.write(b)
    data = b.end()
    crc = zlib.crc32(data)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
    tail = RecordBuilder()
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(tail)
    return head.end() + data + tail.end() + MAGIC
