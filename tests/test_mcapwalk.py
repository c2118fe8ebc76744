"""The damage-tolerant MCAP walk and the in-place seal, as properties: arbitrary bytes never raise anything but
``NotMcap``; after any garbage a valid chunk is still found; a seal never makes a file worse."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.writer import CompressionType, Writer

from idrive.recording.mcapwalk import MAGIC, NotMcap, Walk
from idrive.recording.seal import SealError, seal


def _file(n: int = 400, chunk_size: int = 2000) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start("idrive", "test")
    w.add_metadata("idrive", {"clock_wall_epoch": "0"})
    w.add_attachment(1, 1, "config.json", "application/json", b"{}")
    cid = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
    for i in range(n):
        w.add_message(cid, 1000 + i, b'{"i": %d}' % i, 1000 + i, i)
    w.finish()
    return buf.getvalue()


FILE = _file()
CHUNKS = [it for it in Walk(FILE) if isinstance(it.record, Chunk)]


def _messages(data: bytes) -> list[int]:
    return [m.sequence for it in Walk(data) for m in (it.inner or [it.record]) if isinstance(m, Message)]


def test_a_whole_file_walks_complete() -> None:
    w = Walk(FILE)
    assert list(w) and w.complete and not w.skipped and not w.partial and len(_messages(FILE)) == 400


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_arbitrary_bytes_raise_only_not_mcap(data: bytes) -> None:
    try:
        w = Walk(data)
    except NotMcap:
        assert data[:8] != MAGIC
        return
    list(w)  # the walk itself never raises


@settings(max_examples=300)
@given(st.binary(max_size=3000))
def test_after_any_garbage_a_valid_chunk_is_found(garbage: bytes) -> None:
    chunk = CHUNKS[3]
    data = MAGIC + garbage + FILE[chunk.offset : chunk.offset + chunk.length]
    w = Walk(data)
    found = [it for it in w if isinstance(it.record, Chunk)]
    assert found and found[-1].offset == len(MAGIC) + len(garbage)  # the real chunk, whatever came before
    assert [m.sequence for m in found[-1].inner if isinstance(m, Message)] == [
        m.sequence for m in chunk.inner if isinstance(m, Message)]


@settings(max_examples=200, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(9, len(FILE) - 1), st.binary(max_size=40))
def test_seal_of_a_cut_file_keeps_every_whole_chunk_or_refuses(tmp_path: Path, cut: int, tail: bytes) -> None:
    p = tmp_path / "cut.mcap"
    p.write_bytes(FILE[:cut] + tail)
    whole = [c for c in CHUNKS if c.offset + c.length <= cut]
    before = p.read_bytes()
    try:
        res = seal(p, fsync=False)
    except SealError:
        assert p.read_bytes() == before  # refused: left exactly as it was
        return
    with p.open("rb") as f:
        got = [m.sequence for _s, _c, m in make_reader(f).iter_messages()]  # indexed now
    assert got == list(range(len(got)))  # a prefix of the recording, in order
    assert len(got) >= sum(1 for c in whole for m in c.inner if isinstance(m, Message))  # every whole chunk
    assert res.messages == len(got)


def test_seal_of_a_complete_file_changes_nothing(tmp_path: Path) -> None:
    p = tmp_path / "ok.mcap"
    p.write_bytes(FILE)
    assert seal(p).already and p.read_bytes() == FILE


def test_seal_refuses_a_file_damaged_before_its_end(tmp_path: Path) -> None:
    data = bytearray(FILE[: CHUNKS[-2].offset])
    c = CHUNKS[2]
    data[c.offset + c.length // 2] ^= 0xFF
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(SealError, match="damaged before its end"):
        seal(p)
    assert p.read_bytes() == bytes(data)


@pytest.mark.parametrize(("cut", "tail"), [
    (len(FILE) - 1, b"\n \x1eI\x11\x1a\xcb"),  # found by the property: junk after a whole file
    (len(FILE), b"\x00" * 5),  # a torn write past the end
    (len(FILE) - 3, b""),  # cut inside the closing magic
])
def test_seal_gives_a_whole_file_its_exact_end(tmp_path: Path, cut: int, tail: bytes) -> None:
    """A footer is not the end: the mcap reader finds the footer from the file's last bytes, so
    anything after the closing magic, or a magic cut short, leaves it unreadable."""
    p = tmp_path / "tail.mcap"
    p.write_bytes(FILE[:cut] + tail)
    res = seal(p, fsync=False)
    assert not res.already and p.read_bytes() == FILE
    with p.open("rb") as f:
        assert len(list(make_reader(f).iter_messages())) == 400 == res.messages
