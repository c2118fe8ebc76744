"""An MCAP file record by record, through damage: what a crash, a full disk or a bad sector left of it.

The mcap package's readers stop at the first broken record (``StreamReader``) or need the summary
(``make_reader``). The black box needs more, twice: the writer seals, in place, a file that a failed
write left without its end (``idrive.recording.seal``), and ``idrive log recover`` keeps every
readable message after a corrupt chunk. Both walk the file here, on the bytes (an ``mmap``):

- A record is its length prefix (opcode u8, length u64 LE) and content; each is parsed with the
  mcap package's own record classes, and its fields must take exactly its length (a length that
  lies would make the walk jump over good records).
- A chunk counts only when it decompresses to its stated size and its CRC matches (when it has one);
  its schemas, channels and messages are then all trusted. One bit wrong in a chunk costs that chunk
  (a second of recording at the recorder's flush period), never what follows it.
- After damage (a record that does not parse, a chunk that fails its checks, an unknown opcode, a
  length past the end of the file) the walk resynchronises: it looks for the next offset where a
  chunk, attachment, metadata or data-end record verifies, and reports the bytes it skipped, with
  the log times of the messages either side (``Skipped``).
- The walk ends at the footer (``complete``) or at the end of the bytes (``truncated``).
"""

from __future__ import annotations

import io
import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30  # a chunk that says it inflates to more is damage, not data
SUMMARY_OPCODES = frozenset({Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
                             Opcode.STATISTICS, Opcode.SUMMARY_OFFSET})
_RESYNC = re.compile(b"[\x06\x09\x0c\x0f]")  # where a resync may land: chunk, attachment, metadata, data end
_U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time

_READERS: dict[int, Any] = {
    Opcode.HEADER: Header.read, Opcode.FOOTER: Footer.read, Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read, Opcode.ATTACHMENT: Attachment.read, Opcode.CHUNK: Chunk.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read, Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read, Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read, Opcode.DATA_END: DataEnd.read,
}


class NotMcap(ValueError):
    """The bytes do not start with the MCAP magic (or there are none)."""


@dataclass
class Skipped:
    """A span of the file that could not be read, and the log times (ns) of the messages around it."""

    offset: int
    length: int
    reason: str
    after_ns: int = 0  # log time of the last message read before the span (0: none)
    before_ns: int = 0  # log time of the first message read after it (0: none, e.g. the file ends)
    span_ns: tuple[int, int] | None = None  # the damaged chunk's own message times, when its header said

    def describe(self) -> str:
        return f"{self.length} bytes at offset {self.offset}: {self.reason}"


@dataclass(slots=True)
class Item:
    """One intact record: where it is, what it is, and for a chunk its verified records."""

    offset: int
    length: int  # the whole record, its 9-byte opcode and length included
    record: McapRecord
    inner: list[McapRecord] = field(default_factory=list)


def check_magic(head: bytes, name: str = "file") -> None:
    if not head:
        raise NotMcap(f"{name} is empty: not an MCAP recording")
    if head[: len(MAGIC)] != MAGIC:
        raise NotMcap(f"{name} is not an MCAP recording (it starts with {head[:8].hex(' ')}, "
                      f"not the MCAP magic {MAGIC.hex(' ')})")


def _decompress(chunk: Chunk) -> bytes:
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk says it inflates to {chunk.uncompressed_size} bytes")
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"chunk inflates to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    return data


def chunk_records(chunk: Chunk, validate_crcs: bool = True) -> list[McapRecord]:
    """A chunk's schemas, channels and messages; ``ValueError`` if the chunk is damaged anywhere."""
    data = _decompress(chunk)
    if validate_crcs and chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    out: list[McapRecord] = []
    i, n = 0, len(data)
    head, unpack_msg = _U64.unpack_from, _MSG_HEAD.unpack_from
    while i < n:
        if n - i < 9:
            raise ValueError("chunk ends inside a record header")
        op = data[i]
        (length,) = head(data, i + 1)
        j = i + 9 + length
        if j > n:
            raise ValueError("a record overruns its chunk")
        if op == Opcode.MESSAGE:  # the hot path (hundreds of thousands per file): struct, not a stream
            if length < _MSG_HEAD.size:
                raise ValueError("message record shorter than its header")
            cid, seq, log_time, pub_time = unpack_msg(data, i + 9)
            out.append(Message(channel_id=cid, log_time=log_time, data=data[i + 9 + _MSG_HEAD.size : j],
                               publish_time=pub_time, sequence=seq))
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(_parse(op, data[i + 9 : j], length))
        i = j
    return out


class _Strict(ReadDataStream):
    """The mcap package's stream, where a short read is an error (its own returns what there is: a
    string length that lies would then read whatever follows as the string)."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise EndOfFile()
        return data


def _parse(op: int, content: bytes, length: int) -> McapRecord:
    stream = _Strict(io.BytesIO(content))
    rec: McapRecord = Message.read(stream, length) if op == Opcode.MESSAGE else _READERS[op](stream)
    # Reading past the content raises EndOfFile; content left over means the length lies too (the
    # spec lets later versions append fields, and none has: a record of ours is exactly its fields).
    # Trusting a long length would jump over good records without a word.
    if stream.count != length:
        raise ValueError(f"{length} bytes long, its fields take {stream.count}")
    return rec


class Walk:
    """Iterate the intact records of ``buf`` (an MCAP file's bytes); ``skipped`` lists the damage."""

    def __init__(self, buf: Any, validate_crcs: bool = True, name: str = "file", inner: bool = True) -> None:
        check_magic(bytes(buf[: len(MAGIC)]), name)
        self.buf = buf
        self.n = len(buf)
        self.validate_crcs = validate_crcs
        self.inner = inner  # False: chunks are taken by their header, not inflated (a writer's own file)
        self.skipped: list[Skipped] = []
        self.complete = False  # the footer was reached
        self.data_end_offset: int | None = None  # where the data section's end record is
        self.end_offset = len(MAGIC)  # end of the last intact record
        self.messages = 0
        self._last_ns = 0

    @property
    def truncated(self) -> bool:
        return not self.complete

    @property
    def partial(self) -> bool:
        """Not every byte was read: a damaged span, or an end before the footer."""
        return bool(self.skipped) or not self.complete

    def __iter__(self) -> Iterator[Item]:
        buf, n = self.buf, self.n
        pos = len(MAGIC)
        while pos < n:
            if n - pos < 9:
                self._skip(pos, n, "the file ends inside a record header (truncated)")
                return
            op = buf[pos]
            (length,) = _U64.unpack_from(buf, pos + 1)
            end = pos + 9 + length
            if op not in _READERS and op != Opcode.MESSAGE:
                nxt = self._resync(pos + 1)
                self._skip(pos, nxt, f"unknown record opcode 0x{op:02x}")
                pos = nxt
                continue
            if end > n:
                nxt = self._resync(pos + 1)
                self._skip(pos, nxt, f"a record of {length} bytes runs past the end of the file"
                           + (" (truncated)" if nxt >= n else ""))
                pos = nxt
                continue
            try:
                item = self._item(op, pos, end, length)
            except Exception as exc:  # struct.error, EndOfFile, zstd errors, our ValueErrors: all damage
                nxt = self._resync(pos + 1)
                self._skip(pos, nxt, f"{Opcode(op).name.lower()} record: {type(exc).__name__}: {exc}",
                           _chunk_span(buf, pos, length) if op == Opcode.CHUNK else None)
                pos = nxt
                continue
            if op == Opcode.FOOTER:
                if bytes(buf[end : end + len(MAGIC)]) != MAGIC:
                    self._skip(pos, n, "the footer is not followed by the closing magic (truncated)")
                    return
                self.complete = True
            self.end_offset = end
            pos = end
            self._note_messages(item)
            yield item
            if op == Opcode.DATA_END and self.data_end_offset is None:
                self.data_end_offset = item.offset
            if op == Opcode.FOOTER:
                return

    def _item(self, op: int, pos: int, end: int, length: int) -> Item:
        content = bytes(self.buf[pos + 9 : end])
        rec = _parse(op, content, length)
        item = Item(pos, end - pos, rec)
        if isinstance(rec, Chunk) and self.inner:
            item.inner = chunk_records(rec, self.validate_crcs)
        elif isinstance(rec, Attachment) and self.validate_crcs:
            (crc,) = struct.unpack_from("<I", content, len(content) - 4)
            if crc and zlib.crc32(content[:-4]) != crc:
                raise ValueError("attachment CRC mismatch")
        return item

    def _note_messages(self, item: Item) -> None:
        times = [r.log_time for r in (item.inner or [item.record]) if isinstance(r, Message)]
        if not times:
            return
        self.messages += len(times)
        if self.skipped and not self.skipped[-1].before_ns:
            self.skipped[-1].before_ns = min(times)
        self._last_ns = max(self._last_ns, max(times))

    def _skip(self, start: int, stop: int, reason: str, span: tuple[int, int] | None = None) -> None:
        self.skipped.append(Skipped(start, stop - start, reason, self._last_ns, 0, span))

    def _resync(self, start: int) -> int:
        """The next offset from ``start`` where a record verifies (the end of the file if none)."""
        buf, n = self.buf, self.n
        for m in _RESYNC.finditer(buf, start):
            p = m.start()
            if n - p < 9:
                break
            op = buf[p]
            (length,) = _U64.unpack_from(buf, p + 1)
            end = p + 9 + length
            if end > n:
                continue
            if op == Opcode.DATA_END:
                if length == 4:
                    return p
                continue
            if op == Opcode.CHUNK:
                if length < _CHUNK_HEAD.size + 8:
                    continue
                *_, clen = _CHUNK_HEAD.unpack_from(buf, p + 9)
                if clen > 8 or length != _CHUNK_HEAD.size + clen + 8 + _U64.unpack_from(
                        buf, p + 9 + _CHUNK_HEAD.size + clen)[0]:
                    continue
            try:
                self._item(op, p, end, length)
            except Exception:
                continue
            return p
        return n


def _chunk_span(buf: Any, pos: int, length: int) -> tuple[int, int] | None:
    """A damaged chunk's message times, if its header is there and plausible."""
    if length < _CHUNK_HEAD.size or pos + 9 + _CHUNK_HEAD.size > len(buf):
        return None
    start, end, *_ = _CHUNK_HEAD.unpack_from(buf, pos + 9)
    return (start, end) if 0 < start <= end else None
