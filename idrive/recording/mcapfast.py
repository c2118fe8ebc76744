"""``FastWriter``: mcap's ``Writer`` with a message path of one ``struct.pack``, for the recorder's thread.

``mcap.writer.Writer.add_message`` builds a ``Message`` record object, writes it field by field
through ``RecordBuilder`` (a ``struct.pack`` and a seek each) and keeps a message index per channel
even when none is written: about 10 µs a message, most of the writer thread's time at the daemon's
~900 messages a second (issue 15), all of it holding the interpreter lock against the control
loop. Without message indexes (the recorder's default) this subclass writes the same bytes — the
record's header and fields in one pack, then the data — and keeps the same statistics and chunk
bounds; with message indexes it is the library's own path. ``tests/test_mcapfast.py`` checks
that both write the same file, byte for byte.

It reaches into ``Writer``'s private state (``_Writer__...``, as mcap 1.2-1.6 have it): a writer
without that shape takes the library's path (``_fast`` False), and the test fails first.
"""

from __future__ import annotations

import struct
from typing import Any

from mcap.opcode import Opcode
from mcap.writer import IndexType, Writer

# opcode, record length, channel id, sequence, log time, publish time (the MCAP message record)
_HEAD = struct.Struct("<BQHIQQ")
_FIELDS = 2 + 4 + 8 + 8
_PRIVATE = ("chunk_builder", "statistics", "index_types", "chunk_size", "finalize_chunk")


class FastWriter(Writer):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        shape = all(hasattr(self, f"_Writer__{a}") for a in _PRIVATE)
        self._fast = shape and not (self._Writer__index_types & IndexType.MESSAGE)  # type: ignore[attr-defined]

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if not self._fast or cb is None:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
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
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]
