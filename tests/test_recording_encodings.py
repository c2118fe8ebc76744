"""Both message encodings of a recording: protobuf (the default) and JSON (``[recorder] encoding``),
and the JSON recordings made before protobuf existed, read by the same ``idrive log`` readers."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import io
import json
import math
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from hal.clock import Clock
from hal.messages import ImuSample, PrismFix, RawFrame, SlideTelemetry
from idrive.bus import Bus
from idrive.control.records import PoseRecord, PowerRecord
from idrive.errors import InputError
from idrive.recording.codec import precision_for
from idrive.recording.recorder import Recorder
from idrive.review.logs import export_csv, export_jsonl, info, pose_from_foxglove, read_messages

DATA = Path(__file__).parent / "data"
OLD = DATA / "recording-json-3c4b063.mcap"  # written by the recorder at main 3c4b063 (JSON only), the messages below


def bus_messages() -> list[tuple[str, Any]]:
    """What the fixture holds (tests/data/recording-json-3c4b063.mcap was recorded from these)."""
    out: list[tuple[str, Any]] = []
    for i in range(20):
        t = 1.0 + i * 0.005
        out.append(("/imu/raw", RawFrame(t, "imu", "rx", bytes([0xFA, 0x01, i, 0xFF, 0x00]))))
        out.append(("/imu/imu", ImuSample(t, "imu", 10.0 + i * 0.01, 0.5, -0.25, 0.0, 0.0, 0.001 * i, 0.1, -0.1, 9.81)))
        out.append(("/pose", PoseRecord(t, 0.001 * i, 0.002 * i, 0.0, 10.0 + i * 0.01, 0.0, 0.0)))
        if i % 4 == 0:
            out.append(("/slide/telemetry", SlideTelemetry(t, "slide", 100 * i, 0.01 * i, 0.2, 2.1, 2.3, 24.9,
                                                           command=0.8)))
            out.append(("/power", PowerRecord(t, 24.9, 2.3, 57.27, 0.001 * i, 0.97)))
            out.append(("/spike_left/raw", RawFrame(t, "spike_left", "rx", b"\x01\x02", can_id=0x18FF0020)))
    out.append(("/position/fix", PrismFix(1.05, "position", 1.25, 2.5, 0.1, 3, 0.004)))
    return out


def record(path: Path, encoding: str) -> Path:
    async def run() -> None:
        bus = Bus()
        rec = Recorder.for_run(path, clock=Clock(wall_epoch=1.75e9), encoding=encoding)
        rec.attach(bus, logs=False)
        rec.start()
        for topic, m in bus_messages():
            bus.publish(topic, m)
        rec.close()
        assert rec.failed is None and rec.dropped == 0

    asyncio.run(run())
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("enc")
    return {"old-json": OLD, "json": record(d / "json.mcap", "json"), "protobuf": record(d / "pb.mcap", "protobuf")}


def _close(cls: str, name: str, a: Any, b: Any) -> bool:
    """Equal, floats to half the step of the field's decimals (``codec.PRECISION``: what JSON rounds to,
    and what the protobuf grid is no coarser than), or to float32's precision where it is float32."""
    if isinstance(a, float) and isinstance(b, float):
        nd = precision_for(cls, name)
        tol = 0.5 * 10.0**-nd if nd is not None else 1e-7 * max(1.0, abs(b))
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol * (1 + 1e-9)
    return bool(a == b)


@pytest.mark.parametrize("kind", ["old-json", "json", "protobuf"])
def test_the_readers_give_back_the_bus_messages(files: dict[str, Path], kind: str) -> None:
    _rec, got = read_messages(files[kind])
    sent = bus_messages()
    by_topic: dict[str, list[Any]] = {}
    for topic, _t, m in got:
        by_topic.setdefault(topic, []).append(m)
    for topic in ("/imu/raw", "/imu/imu", "/slide/telemetry", "/power", "/spike_left/raw", "/position/fix"):
        want = [m for tp, m in sent if tp == topic]
        have = by_topic[topic]
        assert len(have) == len(want), topic
        for a, b in zip(have, want, strict=True):
            assert type(a) is type(b), topic
            for name in b.__dataclass_fields__:
                assert _close(type(b).__name__, name, getattr(a, name), getattr(b, name)), (kind, topic, name,
                                                                                           getattr(a, name))
    assert by_topic["/imu/raw"][3].data == bytes([0xFA, 0x01, 3, 0xFF, 0x00])
    assert by_topic["/spike_left/raw"][0].can_id == 0x18FF0020
    poses = [pose_from_foxglove(m, 0.0) for m in by_topic["/pose"]]
    assert len(poses) == 20 and abs(poses[7].x_m - 0.007) < 1e-5 and abs(poses[7].heading_deg - 10.07) < 1e-4


@pytest.mark.parametrize("kind", ["old-json", "json", "protobuf"])
def test_info_reads_every_encoding_alike(files: dict[str, Path], kind: str) -> None:
    out = info(files[kind])
    assert out["complete"] and out["error"] is None
    counts = {t: v["count"] for t, v in out["topics"].items()}
    assert counts["/imu/imu"] == 20 and counts["/pose"] == 20 and counts["/imu/raw"] == 20 and counts["/power"] == 5
    assert out["topics"]["/imu/imu"]["schema"] == "idrive.ImuSample"
    assert out["topics"]["/pose"]["schema"] == "foxglove.PoseInFrame"


@pytest.mark.parametrize("kind", ["old-json", "json", "protobuf"])
def test_export_is_the_same_json_whatever_the_encoding(files: dict[str, Path], kind: str) -> None:
    buf = io.StringIO()
    assert export_jsonl(files[kind], "/imu/raw", buf) == 20
    rows = [json.loads(line) for line in buf.getvalue().splitlines()]
    assert base64.b64decode(rows[3]["message"]["data"]) == bytes([0xFA, 0x01, 3, 0xFF, 0x00])
    assert set(rows[0]["message"]) >= {"t", "device", "direction", "data"}
    buf = io.StringIO()
    export_jsonl(files[kind], "/imu/imu", buf)
    imu = json.loads(buf.getvalue().splitlines()[2])["message"]
    assert list(imu)[:3] == ["t", "device", "yaw_deg"]  # the dataclass's order
    assert imu["pitch_deg"] == 0.5 and imu["accel_z"] == 9.81  # float32 at its shortest digits
    assert abs(imu["yaw_deg"] - 10.02) < 1e-5
    buf = io.StringIO()
    export_jsonl(files[kind], "/pose", buf)
    pose = json.loads(buf.getvalue().splitlines()[1])["message"]
    assert pose["timestamp"]["sec"] == 1_750_000_001 and pose["frame_id"] == "world"
    assert abs(pose["pose"]["position"]["x"] - 0.001) < 1e-5
    csv = io.StringIO()
    assert export_csv(files[kind], "/power", csv) == 5
    header = csv.getvalue().splitlines()[0].split(",")
    assert header[:3] == ["log_time_s", "t", "volts"]


def test_encodings_per_channel(files: dict[str, Path]) -> None:
    def encodings(path: Path) -> dict[str, str]:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        return {ch.topic: ch.message_encoding for ch in summary.channels.values()}

    assert set(encodings(files["json"]).values()) == {"json"}
    pb = encodings(files["protobuf"])
    assert {pb[t] for t in ("/imu/imu", "/imu/raw", "/pose", "/tf", "/power", "/position/fix")} == {"protobuf"}
    assert files["protobuf"].stat().st_size < files["json"].stat().st_size


def test_a_message_its_protobuf_codec_refuses_goes_to_a_json_channel(tmp_path: Path) -> None:
    async def run() -> None:
        bus = Bus()
        rec = Recorder.for_run(tmp_path / "odd.mcap", clock=Clock(wall_epoch=1.75e9))
        rec.attach(bus, logs=False)
        rec.start()
        bus.publish("/power", PowerRecord(1.0, 24.9, 2.3, 57.27, 0.001, 0.97))
        bus.publish("/power", PowerRecord(1.1, 24.9, 2.3, 57.27, 0.001, "odd"))  # type: ignore[arg-type]
        rec.close()

    asyncio.run(run())
    with (tmp_path / "odd.mcap").open("rb") as f:
        got = [(ch.message_encoding, m.data) for _s, ch, m in make_reader(f).iter_messages(topics=["/power"])]
    assert [e for e, _d in got] == ["protobuf", "json"]
    odd = json.loads(got[1][1])
    assert "unserializable" in odd or odd["soc"] == "odd"


def test_the_encoding_is_validated_naming_the_field() -> None:
    from idrive.config import load_config

    with pytest.raises(InputError) as exc:
        load_config(None, {"recorder.encoding": "xml"})
    assert any("recorder.encoding" in e for e in exc.value.errors), exc.value.errors
    with pytest.raises(InputError) as exc:
        load_config(None, {"recorder.chunk_s": 0.0})
    assert any("recorder.chunk_s" in e for e in exc.value.errors), exc.value.errors
    cfg = load_config(None, {"recorder.encoding": "json", "recorder.chunk_s": 5.0, "recorder.zstd_level": 7})

    async def make() -> Recorder:
        return Recorder.for_run("/nonexistent/x.mcap", clock=Clock(wall_epoch=1.75e9), cfg=cfg)

    rec = asyncio.run(make())
    assert (rec.encoding, rec.flush_s, rec.zstd_level) == ("json", 5.0, 7)


def _stream(path: Path) -> list[tuple[str, int, int, Any]]:
    """Every message but the recorder's own account (``/recorder/*``: the file's name, the wall clock, and
    published from the writer thread whenever it gets there), in file order; ``/status`` without its
    ``recorder`` field, which says when that thread's first state reached the loop (thread timing)."""
    from idrive.review.payload import Decoder

    dec = Decoder()
    out: list[tuple[str, int, int, Any]] = []
    with path.open("rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.topic.startswith("/recorder/"):
                continue
            data: Any = m.data
            if ch.topic == "/status":
                data = dataclasses.replace(dec(ch, m.data, schema), recorder="")
                data = repr(data)  # NaN-safe comparison
            out.append((ch.topic, m.log_time, m.publish_time, data))
    return out


def test_simulate_log_is_the_same_recording_for_one_seed(tmp_path: Path) -> None:
    """Two simulated runs of one seed record the same messages, byte for byte, at the same times."""
    from idrive.bench.simulate import simulate
    from idrive.config import load_config
    from idrive.control.mission import parse_mission

    cfg = load_config(None, {"sim.seed": 7})
    mission = parse_mission({"name": "one", "steps": [{"maneuver": "straight", "cycles": 1}]}, cfg.robot.stroke_m)
    runs = []
    for i in range(2):
        path = tmp_path / f"run{i}.mcap"
        result = simulate(cfg, mission, log_path=str(path))
        assert result["final_state"] == "IDLE"
        runs.append(_stream(path))
    assert len(runs[0]) > 5000
    assert runs[0] == runs[1]
    assert {t for t, *_ in runs[0]} >= {"/imu/imu", "/pose", "/slide/telemetry", "/fsm/transition"}


def test_recsize_rechunks_a_kept_recording(files: dict[str, Path]) -> None:
    from idrive.bench import recsize

    recs = recsize.load(files["protobuf"])
    assert len(recsize.decimate(recs, "/pose", 4)) == len(recs) - 15  # 20 poses -> 5
    out = recsize.options(files["protobuf"])
    opts = out["options"]
    assert len(opts) == 7 and all(v > 0 for v in opts.values())
    assert opts["without /imu/imu (the raw frames' decoded twin)"] < opts["as recorded (1 s chunks, zstd 3)"]
    assert out["topics_alone_as_recorded"]["/imu/imu"] > 0
