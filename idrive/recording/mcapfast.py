"""``FastWriter``: mcap's ``Writer`` with a message path of one ``struct.pack``, for the recorder's thread.

``mcap.writer.Writer.add_message`` builds a ``Message`` record object, writes it field by field
through ``RecordBuilder`` (a ``struct.pack`` and a seek each) and keeps a message index per channel
even when none is written: about 10 µs a message, most of the writer thread's time at the daemon's
~900 messages a second, all of it holding the interpreter lock against the control
loop. Without message indexes (the recorder's default) this subclass writes the same bytes — the
record's header and fields in one pack, then the data — and keeps the same statistics and chunk
bounds; with message indexes it is the library's own path. ``tests/test_mcapfast.py`` checks
that both write the same file, byte for byte.

It reaches into ``Writer``'s private state (``_Writer__...``, as mcap 1.2-1.6 have it): a writer
without that shape takes the library's path (``_fast`` False), and the test fails first.

``zstd_level``: the library compresses each chunk with ``zstandard.compress`` (level 3); another
level closes the chunk here, with the library's steps (the chunk, its index, the message indexes
if any) and a ``ZstdCompressor`` of that level, which releases the interpreter lock while it works.
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import zstandard
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex
from mcap.writer import CompressionType, IndexType, Writer

# opcode, record length, channel id, sequence, log time, publish time (the MCAP message record)
_HEAD = struct.Struct("<BQHIQQ")
_FIELDS = 2 + 4 + 8 + 8
_PRIVATE = ("chunk_builder", "statistics", "index_types", "chunk_size", "finalize_chunk")
_CHUNK_PRIVATE = ("compression", "enable_crcs", "flush", "stream", "record_builder", "chunk_indices")
LIBRARY_LEVEL = 3  # zstandard.compress's


class FastWriter(Writer):
    def __init__(self, *args: Any, zstd_level: int = LIBRARY_LEVEL, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        shape = all(hasattr(self, f"_Writer__{a}") for a in _PRIVATE)
        self._fast = shape and not (self._Writer__index_types & IndexType.MESSAGE)  # type: ignore[attr-defined]
        own = (zstd_level != LIBRARY_LEVEL and shape and all(hasattr(self, f"_Writer__{a}") for a in _CHUNK_PRIVATE)
               and self._Writer__compression == CompressionType.ZSTD)  # type: ignore[attr-defined]
        self._cctx = zstandard.ZstdCompressor(level=zstd_level) if own else None
        # where the stream stood when the last chunk began to be written: after a failed ``put``, a
        # stream past it means that chunk (and every message given before) reached the file
        self.chunk_from: int | None = None

    def _Writer__finalize_chunk(self) -> None:  # the library's own calls land here too (name mangling)
        self.chunk_from = self._Writer__stream.tell()  # type: ignore[attr-defined]
        if self._cctx is None:
            Writer._Writer__finalize_chunk(self)  # type: ignore[attr-defined]
            return
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if not cb or cb.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1  # type: ignore[attr-defined]
        chunk_data = cb.end()
        compressed = self._cctx.compress(chunk_data)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=cb.message_start_time,
                      message_end_time=cb.message_end_time,
                      uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,  # type: ignore[attr-defined]
                      uncompressed_size=len(chunk_data))
        rb = self._Writer__record_builder  # type: ignore[attr-defined]
        self._Writer__flush()  # type: ignore[attr-defined]
        start = self._Writer__stream.tell()  # type: ignore[attr-defined]
        chunk.write(rb)
        index = ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                           chunk_start_offset=start, chunk_length=rb.count, message_index_offsets={},
                           message_index_length=0, compression="zstd", compressed_size=len(compressed),
                           uncompressed_size=chunk.uncompressed_size)
        self._Writer__flush()  # type: ignore[attr-defined]
        index_start = self._Writer__stream.tell()  # type: ignore[attr-defined]
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for cid, mi in cb.message_indices.items():
                index.message_index_offsets[cid] = index_start + rb.count
                mi.write(rb)
        index.message_index_length = rb.count
        self._Writer__flush()  # type: ignore[attr-defined]
        self._Writer__chunk_indices.append(index)  # type: ignore[attr-defined]
        cb.reset()

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        self.put(channel_id, log_time, data, publish_time, sequence)

    def put(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> bool:
        """``add_message``, telling whether a chunk was written to the stream by it (the recorder then
        knows the messages before are on disk without asking the stream where it is, twice a message)."""
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if not self._fast or cb is None:
            stream = self._Writer__stream  # type: ignore[attr-defined]
            before = stream.tell()
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return bool(stream.tell() != before)
        st = self._Writer__statistics  # type: ignore[attr-defined]
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        cb.num_messages += 1
        buf = cb.record_writer._buffer
        buf.write(_HEAD.pack(Opcode.MESSAGE, _FIELDS + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()
            return True
        return False
