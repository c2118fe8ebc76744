"""Recovery loses nothing it can keep: a corrupt chunk in the middle costs that chunk only; recover never
touches its input; check and replay say a damaged file is partial; a file that is not MCAP is exit 2 everywhere."""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message

from hal.clock import Clock
from idrive.bus import Bus
from idrive.cli import main
from idrive.config import load_config
from idrive.control.mission import parse_mission
from idrive.control.supervisor import Supervisor
from idrive.errors import Exit, InputError
from idrive.recording.mcapwalk import Item, Walk, chunk_records
from idrive.recording.recorder import Recorder
from idrive.review.logs import check, recover
from idrive.review.replay import replay
from idrive.vtime import run_virtual

# its module fixtures are costly: under xdist every test of the file runs on one worker
pytestmark = pytest.mark.xdist_group("test_log_damage")


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two cycles, recorded in chunks of 64 kB: on virtual time the chunks close by size, and a field
    recording's close by time, about one a second; either way a file of many chunks."""
    path = tmp_path_factory.mktemp("damage") / "run.mcap"
    cfg = load_config(None)
    mission = parse_mission({"name": "short", "steps": [{"maneuver": "straight", "cycles": 2}]}, cfg.robot.stroke_m)

    async def main() -> None:
        clock = Clock(wall_epoch=1_750_000_000.0)
        bus = Bus()
        sup = Supervisor(cfg, bus, clock)
        rec = Recorder.for_run(path, clock=clock, cfg=cfg, mission=mission, chunk_size=64_000)
        rec.attach(bus, machine=sup.fsm)
        rec.start()
        try:
            await sup.run(mission)
        finally:
            await asyncio.to_thread(rec.close)

    run_virtual(main())
    return path


def _chunks(path: Path) -> list[Item]:
    return [it for it in Walk(path.read_bytes()) if isinstance(it.record, Chunk)]


# Messages as a multiset of (channel or topic, log time, payload): the recorder writes sequence 0 (unused), and
# on virtual time many messages of a topic share a log time.
def _ids(items: list[Item]) -> Counter[tuple[int, int, bytes]]:
    return Counter((m.channel_id, m.log_time, m.data) for it in items for m in it.inner if isinstance(m, Message))


def _copy_ids(path: Path) -> Counter[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return Counter((ch.topic, m.log_time, m.data) for _s, ch, m in make_reader(f).iter_messages())


def _topic_ids(path: Path, items: list[Item]) -> Counter[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out: Counter[tuple[str, int, bytes]] = Counter()
    for (c, t, d), n in _ids(items).items():
        out[(summary.channels[c].topic, t, d)] += n
    return out


def _fsm_inputs_after(path: Path, t_ns: int) -> int:
    with path.open("rb") as f:
        return sum(1 for _s, _c, m in make_reader(f).iter_messages(topics=["/fsm/input"]) if m.log_time > t_ns)


def _damage(src: Path, dst: Path, how: str) -> tuple[Item, list[Item]]:
    """Corrupt the middle chunk of ``src`` into ``dst``: its compressed bytes, or its length field."""
    chunks = _chunks(src)
    assert len(chunks) > 20
    k = len(chunks) // 2
    bad = chunks[k]
    data = bytearray(src.read_bytes())
    if how == "content":
        mid = bad.offset + bad.length // 2
        data[mid : mid + 16] = bytes(b ^ 0x5A for b in data[mid : mid + 16])
    else:  # the record's length: the walk must find the next chunk by itself
        data[bad.offset + 1 : bad.offset + 9] = (bad.length * 7).to_bytes(8, "little")
    dst.write_bytes(bytes(data))
    return bad, chunks[k + 1 :]


@pytest.mark.parametrize("how", ["content", "length"])
def test_a_corrupt_middle_chunk_costs_that_chunk_only(run_log: Path, tmp_path: Path, how: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    bad_file = tmp_path / "bad.mcap"
    bad, after = _damage(run_log, bad_file, how)
    wanted_after = _topic_ids(run_log, after)
    lost_in_chunk = _ids([bad]).total()
    c = check(bad_file)
    assert c["partial"] and not c["ok"] and len(c["skipped"]) == 1 and c["skipped"][0]["offset"] == bad.offset
    assert c["lost_messages"] == lost_in_chunk  # the file's own summary says how many

    out = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(bad_file), str(out), "--json"]) == Exit.PARTIAL
    res = json.loads(capsys.readouterr().out)
    kept = _copy_ids(out)
    kept_after = (wanted_after & kept).total() / wanted_after.total()
    assert kept_after >= 0.95, kept_after
    assert kept_after == 1.0  # in fact every message after the bad chunk
    assert res["lost_messages"] == lost_in_chunk and res["lossy"] and len(res["skipped"]) == 1
    assert res["messages"] == _copy_ids(run_log).total() - lost_in_chunk
    fixed = check(out)
    assert fixed["ok"] and not fixed["partial"]  # a whole file, which says what its source lost
    assert fixed["recovered_from"]["lost_messages"] == lost_in_chunk
    if how != "content":
        return
    # replay: the prefix up to the hole, and the count of what was not replayed, on the file and on the copy
    total_inputs = _fsm_inputs_after(run_log, 0)
    for f in (bad_file, out):
        assert main(["log", "replay", str(f), "--json"]) == Exit.PARTIAL
        r = json.loads(capsys.readouterr().out)["fsm"]
        assert r["partial"] and r["differences"] == 0, r
        assert r["inputs"] + r["not_replayed"] == total_inputs, (r["inputs"], r["not_replayed"], total_inputs)
        assert r["not_replayed"] > 0 and "hole in the recording" in r["reason"]


def test_a_whole_recording_replays_complete(run_log: Path) -> None:
    r = replay(run_log)["fsm"]
    assert not r["partial"] and r["not_replayed"] == 0 and r["differences"] == 0 and r["inputs"] > 10


def test_a_truncated_file_replays_what_it_has_and_says_the_rest_is_unknown(run_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[: run_log.stat().st_size * 2 // 3])
    r = replay(cut)["fsm"]
    assert r["partial"] and r["not_replayed"] is None and r["inputs"] > 0
    assert main(["log", "replay", str(cut)]) == Exit.PARTIAL


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_recover_never_writes_over_its_input(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "a.mcap"
    src.write_bytes(run_log.read_bytes()[:200_000])
    before = _digest(src)
    (tmp_path / "link.mcap").symlink_to(src)
    os.link(src, tmp_path / "hard.mcap")
    for out in (src, tmp_path / "." / "a.mcap", tmp_path / "link.mcap", tmp_path / "hard.mcap"):
        assert main(["log", "recover", str(src), str(out)]) == Exit.USAGE, out
        assert "is the input file" in capsys.readouterr().err
        assert main(["log", "recover", str(src), str(out), "--force"]) == Exit.USAGE  # not even forced
        capsys.readouterr()
    assert _digest(src) == before and src.stat().st_size == 200_000
    other = tmp_path / "other.mcap"
    other.write_bytes(b"keep me")
    assert main(["log", "recover", str(src), str(other)]) == Exit.USAGE
    assert "exists already" in capsys.readouterr().err and other.read_bytes() == b"keep me"
    assert main(["log", "recover", str(src), str(other), "--force"]) == Exit.PARTIAL  # truncated input
    assert check(other)["indexed"] and _digest(src) == before


def test_recover_writes_a_temporary_file_and_renames_it(run_log: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from mcap.writer import Writer

    out = tmp_path / "out.mcap"

    def boom(self: Any) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Writer, "finish", boom)
    with pytest.raises(InputError, match="cannot write the copy: No space left on device"):
        recover(run_log, out)
    assert sorted(tmp_path.iterdir()) == []  # no output, no temporary left behind
    monkeypatch.undo()
    recover(run_log, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap"] and check(out)["ok"]
    assert oct(out.stat().st_mode & 0o777) == "0o640"


NOT_MCAP = {"empty.mcap": b"", "text.mcap": b"hello, this is a CSV file\n1,2,3\n", "short.mcap": b"\x89MCA",
            "zip.mcap": b"PK\x03\x04" + bytes(100)}


@pytest.mark.parametrize("name", sorted(NOT_MCAP))
def test_every_log_verb_refuses_a_file_that_is_not_mcap(tmp_path: Path, name: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / name
    f.write_bytes(NOT_MCAP[name])
    verbs = [["log", "info", str(f)], ["log", "check", str(f)], ["log", "check", str(f), "--json"],
             ["log", "recover", str(f), str(tmp_path / "out.mcap")], ["log", "export", str(f), "--topic", "/x"],
             ["log", "plot", str(f), "--out", str(tmp_path / "figs")], ["log", "replay", str(f)],
             ["calibrate", str(f)]]
    for argv in verbs:
        assert main(argv) == Exit.USAGE, argv
        err = capsys.readouterr().err
        expect = "is empty: not an MCAP recording" if not NOT_MCAP[name] else "is not an MCAP recording"
        assert expect in err and str(f) in err and "Traceback" not in err, (argv, err)
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "figs").exists()
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_chunk_records_rejects_a_chunk_that_lies_about_its_size(run_log: Path) -> None:
    bad = _chunks(run_log)[3].record
    assert isinstance(bad, Chunk)
    liar = Chunk(compression=bad.compression, data=bad.data, message_start_time=bad.message_start_time,
                 message_end_time=bad.message_end_time, uncompressed_crc=bad.uncompressed_crc,
                 uncompressed_size=bad.uncompressed_size + 1)
    with pytest.raises(Exception):  # noqa: B017 (zstd's own error or ours: damage either way)
        chunk_records(liar)
