"""The recorder: `idrive simulate --log` writes every topic at its rate, readable by the mcap package alone."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
import structlog
from mcap.reader import make_reader

from idrive.bench.simulate import simulate
from idrive.config import ROOT, load_config
from idrive.control.mission import load_mission

# its module fixtures are costly: under xdist every test of the file runs on one worker
pytestmark = pytest.mark.xdist_group("test_recorder")

EXPECTED_HZ = {
    "/imu/imu": 50.0, "/slide/telemetry": 20.0, "/spike_left/state": 10.0, "/spike_right/state": 10.0,
    "/tool/state": 10.0, "/position/fix": 5.0, "/power": 20.0, "/pose": 50.0, "/tf": 10.0,
}


@pytest.fixture(scope="module")
def straight_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("rec") / "straight.mcap"
    cfg = load_config(None)
    mission = load_mission(ROOT / "configs" / "missions" / "paper-straight.toml", cfg.robot.stroke_m)

    async def say_something(sup: Any) -> None:
        await sup.wait_ready()
        await asyncio.sleep(1.0)
        structlog.get_logger("idrive.test").warning("operator_note", note="soil wet")

    result = simulate(cfg, mission, log_path=str(path), extra_tasks=[say_something])
    return path, result


def test_every_topic_at_its_rate_read_by_the_mcap_package(straight_log: tuple[Path, dict[str, Any]]) -> None:
    path, result = straight_log
    assert result["final_state"] == "IDLE"
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = summary.statistics.channel_message_counts
        by_topic = {ch.topic: (ch, counts.get(cid, 0)) for cid, ch in summary.channels.items()}
        times: dict[str, list[int]] = {}
        for _schema, channel, message in reader.iter_messages(topics=list(EXPECTED_HZ)):
            times.setdefault(channel.topic, []).append(message.log_time)
    for topic, hz in EXPECTED_HZ.items():
        ts = times[topic]
        rate = (len(ts) - 1) / ((ts[-1] - ts[0]) / 1e9)
        assert abs(rate - hz) <= 0.05 * hz, f"{topic}: {rate:.2f} Hz, expected {hz}"
        assert by_topic[topic][1] == len(ts)
    for topic in ("/fsm/transition", "/fsm/input", "/stroke", "/status", "/slide/cmd", "/spike_left/cmd",
                  "/tool/cmd", "/slide/link", "/recorder/stats", "/log"):
        assert by_topic.get(topic, (None, 0))[1] > 0, f"{topic} missing"
    assert by_topic["/stroke"][1] == 10  # 5 cycles


def test_schemas_named_for_foxglove_and_per_type(straight_log: tuple[Path, dict[str, Any]]) -> None:
    path, _ = straight_log
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        encodings = {ch.topic: (summary.schemas[ch.schema_id].encoding, ch.message_encoding)
                     for ch in summary.channels.values()}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    assert names["/pose"] == "foxglove.PoseInFrame"
    assert names["/tf"] == "foxglove.FrameTransform"
    assert names["/log"] == "foxglove.Log"
    assert names["/imu/imu"] == "idrive.ImuSample"
    assert names["/fsm/transition"] == "idrive.Transition"
    # protobuf (the default encoding), every topic: the journal and the recorder's own account too
    assert set(encodings.values()) == {("protobuf", "protobuf")}, encodings
    for topic in ("/pose", "/tf", "/imu/imu", "/slide/telemetry", "/fsm/transition", "/fsm/input", "/status",
                  "/log", "/recorder/stats", "/recorder/state"):
        assert topic in encodings, topic
    assert len(encodings) == len(summary.channels)  # one channel per topic: nothing fell back to JSON
    assert meta["idrive"]["version"].startswith("0.")
    assert b'"stroke_m"' in attachments["config.json"] and b"paper-straight" in attachments["mission.json"]


def test_log_event_recorded_as_foxglove_log(straight_log: tuple[Path, dict[str, Any]]) -> None:
    from idrive.review.payload import Decoder

    path, _ = straight_log
    with open(path, "rb") as f:
        logs = [Decoder().as_json(c, m.data, s) for s, c, m in make_reader(f).iter_messages(topics=["/log"])]
    note = [entry for entry in logs if "operator_note" in entry["message"]]
    assert len(note) == 1
    assert note[0]["level"] == 3 and "soil wet" in note[0]["message"] and note[0]["name"]


def test_rotation_by_size(tmp_path: Path) -> None:
    from hal.clock import Clock
    from idrive.bus import Bus
    from idrive.control.records import PowerRecord
    from idrive.recording.recorder import Recorder

    async def main() -> list[Path]:
        clock = Clock(wall_epoch=1_750_000_000.0)
        bus = Bus()
        rec = Recorder.for_run(tmp_path / "r.mcap", clock=clock, rotate_bytes=20_000, flush_s=0.01)
        rec.attach(bus, logs=False)
        rec.start()
        for i in range(3000):
            bus.publish("/power", PowerRecord(i * 0.05, 24.0, 1.0 + i % 7, 24.0, i / 3600, 0.9))
            if i % 100 == 0:
                await asyncio.sleep(0.02)
        rec.close()
        return rec.files

    files = asyncio.run(main())
    assert len(files) >= 2
    total = 0
    for p in files:
        with open(p, "rb") as f:
            r = make_reader(f)
            s = r.get_summary()
            assert s is not None and s.statistics is not None
            total += sum(n for cid, n in s.statistics.channel_message_counts.items()
                         if s.channels[cid].topic == "/power")
            assert {a.name for a in r.iter_attachments()} >= {"config.json"}
    assert total >= 3000


def test_foxglove_layout_names_recorded_topics(straight_log: tuple[Path, dict[str, Any]]) -> None:
    import json
    import re

    layout = json.loads((ROOT / "configs" / "foxglove" / "idrive.json").read_text())
    text = json.dumps(layout["configById"])
    used = set(re.findall(r'"(/[a-z_]+(?:/[a-z_]+)?)(?=[.{"])', text))
    with open(straight_log[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    recorded = {ch.topic for ch in summary.channels.values()}
    optional = {"/position/location", "/fault"}  # geo-referenced grids only; faults only when there are some
    assert used - optional <= recorded, used - optional - recorded
    assert {"3D", "Plot", "StateTransitions", "RosOut"} <= {k.split("!")[0] for k in layout["configById"]}


def test_floats_written_at_their_quantitys_precision() -> None:
    import json
    from dataclasses import dataclass

    from hal.messages import ActuatorState, ImuSample, SlideTelemetry
    from idrive.recording.codec import codec_for

    imu = json.loads(codec_for(ImuSample).dump(ImuSample(500.93999999983436, "imu", 90.14686960197389,
                                                         0.283264051745629, -1.4620955915262288, 0.0, 0.0,
                                                         0.059871181783923706, 0.0666223, -0.25602737, 9.8030810814)))
    assert imu == {"t": 500.94, "device": "imu", "yaw_deg": 90.147, "pitch_deg": 0.283, "roll_deg": -1.462,
                   "rate_x": 0.0, "rate_y": 0.0, "rate_z": 0.05987, "accel_x": 0.0666, "accel_y": -0.256,
                   "accel_z": 9.8031}
    slide = json.loads(codec_for(SlideTelemetry).dump(SlideTelemetry(1.0000004, "slide", 7, 0.123456, 0.0415123,
                                                                      1.97061059, 2.1, 24.98765, command=0.812345)))
    assert (slide["t"], slide["position_m"], slide["speed_mps"], slide["motor_amps"], slide["battery_volts"],
            slide["command"]) == (1.0, 0.1235, 0.0415, 1.971, 24.988, 0.8123)
    act = codec_for(ActuatorState)
    assert json.loads(act.dump(ActuatorState(2.0, "tool", float("nan"), 0.12345, True, 99.96)))[
        "position_mm"] is None
    assert json.loads(act.dump(ActuatorState(2.0, "tool", 12.34, 0.12345, True, 99.96)))["target_mm"] == 100.0
    assert json.loads(act.schema)["properties"]["current_a"]["description"] == "rounded to 0.001"

    @dataclass(frozen=True)
    class Odd:  # a float the table does not name is written exactly
        t: float
        gain: float

    assert json.loads(codec_for(Odd).dump(Odd(0.1234567891, 0.1234567891))) == {"t": 0.123457, "gain": 0.1234567891}


def test_every_protobuf_channel_decodes_with_protobuf_from_its_embedded_schema(
        straight_log: tuple[Path, dict[str, Any]]) -> None:
    """What Foxglove does with a protobuf channel: build the message type from the schema record alone (a
    FileDescriptorSet, self-contained) and parse every message with it. Here with the ``protobuf`` package."""
    descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
    from google.protobuf import descriptor_pool, message_factory

    path, _ = straight_log
    types: dict[int, Any] = {}
    parsed: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf":
                continue
            assert schema is not None and schema.encoding == "protobuf"
            if channel.id not in types:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                types[channel.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            msg = types[channel.id].FromString(message.data)
            assert msg.ByteSize() > 0 or channel.topic == "/recorder/state"
            parsed[channel.topic] = parsed.get(channel.topic, 0) + 1
    assert parsed["/imu/imu"] > 1000 and parsed["/pose"] >= parsed["/imu/imu"] - 10 and parsed["/tf"] > 100
    assert len(parsed) >= 15


def test_the_layouts_message_paths_are_fields_of_the_recorded_schemas(
        straight_log: tuple[Path, dict[str, Any]]) -> None:
    """``/imu/imu.yaw_deg`` in the Foxglove layout names a field of that channel's protobuf schema, by its
    .proto name: the schemas carry no json_name, by which protobufjs (Foxglove's reader) would camelCase them."""
    import re

    from idrive.recording import pbwire

    text = (ROOT / "configs" / "foxglove" / "idrive.json").read_text()
    paths = set(re.findall(r"(/[a-z_]+(?:/[a-z_]+)?)\.([a-z_]+)", text))
    assert len(paths) >= 10
    with open(straight_log[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic, fname in paths:
        schema = by_topic[topic]
        assert schema.encoding == "protobuf", topic
        fields = {f.name for f in pbwire.parse_descriptor_set(schema.data)[schema.name].fields.values()}
        assert fname in fields, (topic, fname)
    descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
    for schema in by_topic.values():
        if schema.encoding == "protobuf":
            for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                for m in fd.message_type:
                    assert not any(f.HasField("json_name") for f in m.field), (schema.name, m.name)
