"""``FastWriter`` writes the very file mcap's own ``Writer`` writes."""

from __future__ import annotations

import io
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from idrive.recording.mcapfast import FastWriter

MESSAGES = st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2**63 - 1), st.binary(max_size=300),
                              st.integers(0, 2**32 - 1)), max_size=300)


def _write(cls: type[Writer], msgs: list[tuple[int, int, bytes, int]], index: IndexType, chunk: int) -> bytes:
    out = io.BytesIO()
    w = cls(out, chunk_size=chunk, compression=CompressionType.ZSTD, index_types=index)
    w.start(profile="idrive", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    ids = [w.register_channel(f"/c{i}", "json", sid) for i in range(3)]
    for n, (c, t, data, seq) in enumerate(msgs):
        w.add_message(ids[c], t, data, t, seq)
        if n % 97 == 96:
            w.flush()
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("index", [IndexType.ALL & ~IndexType.MESSAGE, IndexType.ALL], ids=["no-message-index", "all"])
@settings(max_examples=40)
@given(msgs=MESSAGES, chunk=st.sampled_from([64, 4096, 1 << 20]))
def test_same_file_as_the_library(index: IndexType, msgs: list[tuple[int, int, bytes, int]], chunk: int) -> None:
    a, b = _write(Writer, msgs, index, chunk), _write(FastWriter, msgs, index, chunk)
    assert a == b
    r = make_reader(io.BytesIO(b))
    got = [(m.channel_id, m.log_time, m.data, m.sequence) for _s, _c, m in r.iter_messages(log_time_order=False)]
    assert len(got) == len(msgs)
    stats = r.get_summary().statistics  # type: ignore[union-attr]
    assert stats is not None and stats.message_count == len(msgs)


def test_the_fast_path_is_taken() -> None:
    rnd = random.Random(1)
    msgs = [(rnd.randrange(3), rnd.randrange(10**12), rnd.randbytes(50), i) for i in range(500)]
    out = io.BytesIO()
    w = FastWriter(out, compression=CompressionType.ZSTD, index_types=IndexType.ALL & ~IndexType.MESSAGE)
    assert w._fast
    assert _write(FastWriter, msgs, IndexType.ALL & ~IndexType.MESSAGE, 1 << 20) == _write(
        Writer, msgs, IndexType.ALL & ~IndexType.MESSAGE, 1 << 20)


class _OwnChunks(FastWriter):
    """FastWriter closing its chunks itself (as for any level but 3), here at level 3: the library's file."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, zstd_level=4, **kwargs)  # type: ignore[arg-type]
        import zstandard

        assert self._cctx is not None
        self._cctx = zstandard.ZstdCompressor(level=3)


@pytest.mark.parametrize("index", [IndexType.ALL & ~IndexType.MESSAGE, IndexType.ALL], ids=["no-message-index", "all"])
@settings(max_examples=25)
@given(msgs=MESSAGES, chunk=st.sampled_from([64, 4096, 1 << 20]))
def test_own_chunk_closing_writes_the_library_file(index: IndexType, msgs: list[tuple[int, int, bytes, int]],
                                                   chunk: int) -> None:
    assert _write(_OwnChunks, msgs, index, chunk) == _write(Writer, msgs, index, chunk)


def test_a_higher_zstd_level_is_smaller_and_reads_back() -> None:
    rnd = random.Random(2)
    msgs = [(rnd.randrange(3), 10**9 + i * 5_000_000, (b"%.4f," % rnd.gauss(0, 1)) * 8, 0) for i in range(3000)]

    def write(level: int) -> bytes:
        out = io.BytesIO()
        w = FastWriter(out, compression=CompressionType.ZSTD, index_types=IndexType.ALL & ~IndexType.MESSAGE,
                       zstd_level=level)
        w.start(profile="idrive", library="test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        ids = [w.register_channel(f"/c{i}", "json", sid) for i in range(3)]
        for c, t, data, seq in msgs:
            w.add_message(ids[c], t, data, t, seq)
        w.finish()
        return out.getvalue()

    low, high = write(3), write(12)
    assert len(high) < 0.97 * len(low)
    got = [(m.log_time, m.data) for _s, _c, m in make_reader(io.BytesIO(high)).iter_messages(log_time_order=False)]
    assert got == [(t, d) for _c, t, d, _s in msgs]


@pytest.mark.parametrize("index", [IndexType.ALL & ~IndexType.MESSAGE, IndexType.ALL], ids=["no-message-index", "all"])
def test_put_says_when_a_chunk_reached_the_stream(index: IndexType) -> None:
    """The recorder confirms messages as on disk from ``put``'s answer instead of the stream's position."""
    out = io.BytesIO()
    w = FastWriter(out, chunk_size=1000, compression=CompressionType.ZSTD, index_types=index)
    w.start(profile="idrive", library="test")
    cid = w.register_channel("/c", "json", w.register_schema("s", "jsonschema", b"{}"))
    answers = []
    for i in range(60):
        before = out.tell()
        answers.append((w.put(cid, i, bytes(100), i), out.tell() != before))
    assert all(said == grew for said, grew in answers)
    assert sum(said for said, _ in answers) >= 4  # 60 messages of 131 bytes in 1000-byte chunks
    assert w.chunk_from is not None and w.chunk_from < out.tell()
