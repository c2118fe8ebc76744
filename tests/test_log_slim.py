"""``idrive log slim IN OUT`` and ``[recorder] slim``: the uplink's copy of a recording.

The recording read here is the real drivers' (``configs/sim-drivers.toml``: raw frames on every
``/<device>/raw``), geo-referenced (``/field/rows``), with an IMU outage (a ``/fault``) and strokes.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import io
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from hal.messages import ImuSample, RawFrame
from idrive.cli import main
from idrive.config import ROOT, RecorderConfig
from idrive.control.records import FaultRecord, LogRecord
from idrive.errors import Exit
from idrive.recording.recorder import Recorder
from idrive.recording.slimjob import slim_path_for
from idrive.review.slim import HIGH_RATE_FACTOR, KEEP_ALL, SLIM_METADATA, is_event

GEO = '\n[field]\ngeo_origin = {lat = 48.137, lon = 11.575, alt = 520.0, heading_deg = 20.0}\n'
MISSION = ('name = "short-row"\n[field]\norigin = [0.0, 0.0]\nheading_deg = 0.0\nrow_spacing_m = 0.75\n'
           '[[steps]]\nmaneuver = "row"\nlength_m = 1.2\n')
FAULTS = '[[fault]]\nat_s = 12.0\ndevice = "imu"\nkind = "silent"\nduration_s = 0.5\n'

Msg = tuple[int, int, int, bytes]  # log time, publish time, sequence, data


def _by_topic(path: Path) -> tuple[dict[str, list[Msg]], dict[str, tuple[str, str, bytes, str]], Any]:
    """Every message per topic in file order, each topic's (encoding, schema name, schema, its encoding),
    and the summary, through mcap's own reader."""
    msgs: dict[str, list[Msg]] = defaultdict(list)
    kinds: dict[str, tuple[str, str, bytes, str]] = {}
    with path.open("rb") as f:
        r = make_reader(f)
        for schema, ch, m in r.iter_messages(log_time_order=False):
            msgs[ch.topic].append((m.log_time, m.publish_time, m.sequence, m.data))
            assert schema is not None
            kinds[ch.topic] = (ch.message_encoding, schema.name, schema.data, schema.encoding)
        summary = r.get_summary()
    return msgs, kinds, summary


def _metadata(path: Path, name: str) -> dict[str, str]:
    with path.open("rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == name:
                return dict(m.metadata)
    return {}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("slim")
    (d / "cfg.toml").write_text((ROOT / "configs" / "sim-drivers.toml").read_text(encoding="utf-8") + GEO)
    (d / "m.toml").write_text(MISSION)
    (d / "faults.toml").write_text(FAULTS)
    with contextlib.redirect_stdout(io.StringIO()):
        main(["simulate", str(d / "m.toml"), "--config", str(d / "cfg.toml"), "--faults", str(d / "faults.toml"),
              "--log", str(d / "run.mcap"), "--json"])
    return d / "run.mcap"


@pytest.fixture(scope="module")
def slimmed(full: Path) -> Path:
    out = full.with_name("run.slim.mcap")
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["log", "slim", str(full), str(out)]) == Exit.OK
    return out


def test_events_kept_byte_for_byte_high_rate_thinned_raw_frames_gone(full: Path, slimmed: Path) -> None:
    src, src_kinds, _ = _by_topic(full)
    out, out_kinds, _ = _by_topic(slimmed)
    # the recording has what the copy must treat: raw frames, a fault, rows, strokes, transitions, log lines
    raw = [t for t in src if t.endswith("/raw")]
    assert len(raw) >= 5 and sum(len(src[t]) for t in raw) > 5000
    for t in ("/fault", "/field/rows", "/stroke", "/fsm/transition", "/log", "/mission", "/recorder/state"):
        assert src[t], t
    assert not [t for t in out if t.endswith("/raw")]
    events = [t for t in src if is_event(t)]
    assert {"/fault", "/log", "/fsm/transition", "/mission", "/stroke", "/status", "/field/rows"} <= set(events)
    for t in events:  # every message, its times, its sequence and its bytes, in order
        assert out[t] == src[t], t
    for t in out:  # every channel as it was: encoding, schema name and data
        assert out_kinds[t] == src_kinds[t], t
    # /imu/imu at 50 Hz, over twice 5 Hz: the first message of each 200 ms of log time, nothing else
    imu, kept = src["/imu/imu"], out["/imu/imu"]
    expected, last = [], -1
    for m in imu:
        if m[0] // 200_000_000 > last:
            last = m[0] // 200_000_000
            expected.append(m)
    assert kept == expected and len(imu) > 9 * len(kept)
    span_s = (kept[-1][0] - kept[0][0]) / 1e9
    assert len(kept) <= span_s * 5.0 + 2  # a partial interval at either end
    for t, ms in out.items():  # no topic of the copy is over the rule's rate unless every message is kept
        if len(ms) > 1 and ms != src[t]:
            assert (len(ms) - 1) / ((ms[-1][0] - ms[0][0]) / 1e9) <= 5.0 * 1.01, t
        elif len(src[t]) > 1 and t not in events:
            rate = (len(src[t]) - 1) / ((src[t][-1][0] - src[t][0][0]) / 1e9)
            assert rate <= HIGH_RATE_FACTOR * 5.0, (t, rate)


def test_the_copy_names_its_source_and_what_it_left_out(full: Path, slimmed: Path) -> None:
    meta = _metadata(slimmed, SLIM_METADATA)
    assert meta["source"] == "run.mcap" and meta["source_path"] == str(full)
    assert meta["source_sha256"] == hashlib.sha256(full.read_bytes()).hexdigest()
    assert int(meta["source_bytes"]) == full.stat().st_size and meta["rate_hz"] == "5"
    topics = json.loads(meta["topics"])
    src, _, _ = _by_topic(full)
    assert topics["/imu/raw"] == {"how": "dropped", "kept": 0, "of": len(src["/imu/raw"]),
                                  "rate_hz": pytest.approx(50.0, rel=0.05)}
    assert topics["/fault"]["how"] == "all" and topics["/fault"]["kept"] == len(src["/fault"])
    assert topics["/imu/imu"]["how"] == "decimated"
    assert set(meta["dropped_topics"].split(",")) == {t for t in src if t.endswith("/raw")}
    assert _metadata(slimmed, "idrive")["clock_wall_epoch"] == _metadata(full, "idrive")["clock_wall_epoch"]
    with slimmed.open("rb") as f:  # the config and the mission travel with it
        assert {a.name for a in make_reader(f).iter_attachments()} >= {"config.json", "mission.json"}


def test_log_info_plot_check_and_mcaps_reader_open_it(slimmed: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(["log", "info", str(slimmed), "--json"], capsys)
    assert code == 0
    info = json.loads(out)
    assert info["slim_of"]["source"] == "run.mcap" and info["slim_of"]["rate_hz"] == "5"
    assert "/imu/raw" in info["slim_of"]["dropped"] and "/imu/imu" in info["slim_of"]["decimated"]
    assert info["summary"]["cycles"] >= 1
    code, out, err = _run(["log", "info", str(slimmed)], capsys)
    assert code == 0 and "is a slim copy of run.mcap" in err
    code, out, err = _run(["log", "plot", str(slimmed), "--out", str(tmp_path / "fig")], capsys)
    assert code == 0 and len(list((tmp_path / "fig").glob("*.png"))) >= 3, err
    assert _run(["log", "check", str(slimmed)], capsys)[0] == 0
    msgs, _, summary = _by_topic(slimmed)  # mcap's own reader: every message, the summary's counts
    assert summary is not None and summary.chunk_indexes
    assert sum(len(v) for v in msgs.values()) == summary.statistics.message_count == info["messages"]
    # as Foxglove reads it: each message parsed by protobuf from its channel's schema in the file, alone
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    parsed: dict[str, int] = defaultdict(int)
    classes: dict[int, Any] = {}
    with slimmed.open("rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "protobuf" and ch.message_encoding == "protobuf"
            if ch.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                classes[ch.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            msg = classes[ch.id].FromString(m.data)  # raises on bytes that are not that message
            if ch.topic == "/fault":
                assert "imu" in msg.reason, msg
            parsed[ch.topic] += 1
    assert parsed == {t: len(v) for t, v in msgs.items()}


def test_the_copy_is_small_and_deterministic(full: Path, slimmed: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, _, summary = _by_topic(full)
    span_h = (summary.statistics.message_end_time - summary.statistics.message_start_time) / 1e9 / 3600
    # at the simulator's default rates (IMU 50 Hz, prism 5 Hz) most topics are at 10 Hz or under and kept
    # whole; on the real drivers at full rates the copy is 7 % of the file (`idrive bench`)
    assert slimmed.stat().st_size <= 0.25 * full.stat().st_size
    assert slimmed.stat().st_size / 1e6 / span_h <= 10.0  # MB per field hour
    again = slimmed.with_name("again.mcap")
    assert _run(["log", "slim", str(full), str(again)], capsys)[0] == 0
    assert again.read_bytes() == slimmed.read_bytes()  # the same messages kept, the same bytes written


def test_the_rate_is_the_users(full: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src, _, _ = _by_topic(full)
    slow, fast = tmp_path / "slow.mcap", tmp_path / "fast.mcap"
    code, out, _ = _run(["log", "slim", str(full), str(slow), "--rate", "1", "--json"], capsys)
    assert code == 0 and json.loads(out)["rate_hz"] == 1.0
    kept = _by_topic(slow)[0]["/imu/imu"]
    assert len(kept) <= (kept[-1][0] - kept[0][0]) / 1e9 * 1.0 + 2  # a partial interval at either end
    assert _by_topic(slow)[0]["/fault"] == src["/fault"]
    assert _run(["log", "slim", str(full), str(fast), "--rate", "30"], capsys)[0] == 0
    assert _by_topic(fast)[0]["/imu/imu"] == src["/imu/imu"]  # 50 Hz is under twice 30: kept whole


def test_bad_inputs_are_refused_and_the_input_is_never_written(full: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    digest = hashlib.sha256(full.read_bytes()).hexdigest()
    code, _, err = _run(["log", "slim", str(full), str(full)], capsys)
    assert code == Exit.USAGE and "is the input file" in err
    link = tmp_path / "link.mcap"
    link.symlink_to(full)
    code, _, err = _run(["log", "slim", str(full), str(link), "--force"], capsys)
    assert code == Exit.USAGE and "is the input file" in err
    assert hashlib.sha256(full.read_bytes()).hexdigest() == digest
    exists = tmp_path / "exists.mcap"
    exists.write_bytes(b"keep me")
    code, _, err = _run(["log", "slim", str(full), str(exists)], capsys)
    assert code == Exit.USAGE and "exists already" in err and exists.read_bytes() == b"keep me"
    assert _run(["log", "slim", str(full), str(exists), "--force"], capsys)[0] == 0
    assert _metadata(exists, SLIM_METADATA)["source"] == "run.mcap"
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording")
    code, _, err = _run(["log", "slim", str(text), str(tmp_path / "o1.mcap")], capsys)
    assert code == Exit.USAGE and "not an MCAP" in err and not (tmp_path / "o1.mcap").exists()
    code, _, err = _run(["log", "slim", str(tmp_path / "missing.mcap"), str(tmp_path / "o2.mcap")], capsys)
    assert code == Exit.USAGE and "cannot read" in err
    code, _, err = _run(["log", "slim", str(full), str(tmp_path / "no" / "dir" / "o.mcap")], capsys)
    assert code == Exit.USAGE and "cannot write in" in err
    for rate in ("0", "-1", "nan", "5000"):
        code, _, err = _run(["log", "slim", str(full), str(tmp_path / "o3.mcap"), "--rate", rate], capsys)
        assert code == Exit.USAGE and "--rate" in err, rate
    assert not list(tmp_path.glob(".*.tmp"))  # nothing half-written left behind


def test_a_damaged_input_is_slimmed_as_far_as_it_reads(full: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    data = full.read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "killed.slim.mcap"
    code, _, err = _run(["log", "slim", str(cut), str(out)], capsys)
    assert code == Exit.PARTIAL and "read in part" in err and "holds what was readable" in err
    msgs, _, summary = _by_topic(out)  # whole and indexed, though its source is not
    assert summary is not None and msgs["/fault"] and msgs["/mission"]
    lost = _metadata(out, "idrive.recover")
    assert lost["source"] == str(cut) and lost["source_complete"] == "false"
    assert _metadata(out, SLIM_METADATA)["source_complete"] == "false"
    code, out_text, _ = _run(["log", "info", str(out), "--json"], capsys)
    assert code == 0 and json.loads(out_text)["recovered_from"]["source"] == str(cut)


def test_the_config_keys_are_checked() -> None:
    from pydantic import ValidationError

    assert RecorderConfig().slim is False and RecorderConfig().slim_rate_hz == 5.0
    for bad in (0.0, -1.0, 2000.0, float("nan")):
        with pytest.raises(ValidationError, match="slim_rate_hz"):
            RecorderConfig(slim_rate_hz=bad)


def _record(log_dir: Path, rotate: bool, epoch: float = 1.75e9) -> list[Path]:
    """The daemon's recorder with ``[recorder] slim``: raw frames and IMU samples at 200 Hz, a fault, log
    lines; a rotation half-way when asked. Virtual time: the 3 s take no wall time."""
    from hal.clock import Clock
    from idrive.bus import Bus
    from idrive.vtime import run_virtual

    async def run() -> list[Path]:
        clock = Clock(wall_epoch=epoch)
        rec = Recorder.for_daemon(log_dir, clock, recorder=RecorderConfig(slim=True, fsync=False, min_free_mb=0.0),
                                  slim_wait_s=120.0, flush_s=0.05)
        bus = Bus()
        rec.attach(bus, logs=False)
        rec.start()
        for i in range(600):
            t = clock.now()
            bus.publish("/imu/raw", RawFrame(t, "imu", "rx", bytes(range(i % 7, i % 7 + 40))))
            bus.publish("/imu/imu", ImuSample(t, "imu", 0.01 * i, 0.1, -0.1))
            if i % 100 == 50:
                bus.publish("/fault", FaultRecord(t, "imu", f"test {i}", "RUNNING"))
                for k in range(5):  # a burst: kept whole, whatever its rate
                    bus.publish("/log", LogRecord(t, "warning", f"line {i}.{k}"))
            if rotate and i == 300:
                rec.rotate()
            await asyncio.sleep(0.005)
        rec.close()
        assert rec.slims is not None
        assert not rec.slims.failed, rec.slims.failed
        return rec.files

    result: list[Path] = run_virtual(run())
    return result


def test_the_recorder_writes_a_slim_copy_beside_each_closed_file(tmp_path: Path) -> None:
    files = _record(tmp_path, rotate=True)
    assert len(files) == 2
    for f in files:
        slim = slim_path_for(f)
        assert slim.exists() and slim.name == f.name.replace(".mcap", ".slim.mcap")
        meta = _metadata(slim, SLIM_METADATA)
        assert meta["source"] == f.name and meta["source_sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
        src, _, _ = _by_topic(f)
        out, _, _ = _by_topic(slim)
        assert "/imu/raw" not in out and len(src["/imu/raw"]) >= 290
        assert out["/fault"] == src["/fault"] and out["/log"] == src["/log"] and len(src["/log"]) == 15
        assert 0 < len(out["/imu/imu"]) <= 1.5 * 5 + 2 < len(src["/imu/imu"])  # 1.5 s of 200 Hz at 5 Hz
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f.name for f in files]
                                                                + [slim_path_for(f).name for f in files])


def test_a_copy_the_last_run_did_not_finish_is_written_at_the_next_start(tmp_path: Path) -> None:
    first = _record(tmp_path, rotate=False)
    slim_path_for(first[0]).unlink()  # as if the daemon was killed while the copy ran
    (tmp_path / f".{slim_path_for(first[0]).name}.abc.tmp").write_bytes(b"half")  # what the kill left
    second = _record(tmp_path, rotate=False, epoch=1.75e9 + 3600)
    assert first[0] != second[0]
    for f in (*first, *second):
        assert _metadata(slim_path_for(f), SLIM_METADATA)["source"] == f.name
    assert not list(tmp_path.glob(".*.tmp"))


def test_keep_all_names_the_event_topics() -> None:
    for t in ("/fault", "/log", "/fsm/transition", "/mission", "/stroke", "/recorder/state", "/field/rows"):
        assert t in KEEP_ALL and is_event(t)
    assert is_event("/imu/link") and is_event("/slide/fault") and not is_event("/imu/imu")


def test_the_bench_prints_the_slim_figure_beside_the_full_recordings(full: Path) -> None:
    from idrive.bench.figures import headline
    from idrive.bench.lean import line
    from idrive.bench.recsize import slim_mb_per_hour

    fig = slim_mb_per_hour(full)
    span_h = fig["recorded_s"] / 3600
    assert fig["full_mb_per_field_hour"] == pytest.approx(full.stat().st_size / 1e6 / span_h, abs=0.06)
    assert 0 < fig["slim_mb_per_field_hour"] <= 10.0 and fig["rate_hz"] == 5.0
    assert "/imu/raw" in fig["dropped_topics"] and "/imu/imu" in fig["decimated_topics"]
    f = {"idle_pct": 5.0, "mission_pct": 5.5, "mb_per_field_hour": 86.0, "msg_per_s": 700.0,
         "loadavg_1m_at_start": 0.5, "slim": fig, "slim_mb_per_field_hour": fig["slim_mb_per_field_hour"]}
    text = line(f)
    assert "recording 86.0 MB per field hour" in text
    assert f"slim recording, MB per field hour: {fig['slim_mb_per_field_hour']} (goal <= 10" in text
    assert headline({"daemon_real_drivers": f})["slim_mb_per_field_hour_real_drivers"] == fig["slim_mb_per_field_hour"]
