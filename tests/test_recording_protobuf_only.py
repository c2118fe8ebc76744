"""A protobuf recording is protobuf through and through: a reader that knows only protobuf (Foxglove, the
``mcap`` library's protobuf decoder) builds each channel's message type from the schema record in the file
and parses every message of every channel with it, the journal (``/log``), the faults, the rows on the map
and the recorder's own account included; and ``idrive log`` (info, export, replay, plot) reads the same file.

The run: a geo-referenced 2 m row (``/field/rows``, ``/position/location``) with the IMU silent for 2 s
(a ``/fault`` with its measured values) and the disk's free space falling under the recorder's floor for a
while (``/recorder/state`` down, then recording again in a second file, and the ``recorder_down`` fault).
"""

from __future__ import annotations

import asyncio
import io
import json
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from idrive.bench.inject import resume_when_clear
from idrive.bench.simulate import simulate
from idrive.config import load_config
from idrive.control.mission import parse_mission
from idrive.control.supervisor import Supervisor
from idrive.recording.recorder import Recorder
from sim_backends.faults import FaultSpec

descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
from google.protobuf import descriptor_pool, message_factory  # noqa: E402
from google.protobuf.json_format import MessageToDict  # noqa: E402

pytestmark = pytest.mark.xdist_group("test_recording_protobuf_only")

ORIGIN = {"lat": 48.137, "lon": 11.575, "alt": 520.0, "heading_deg": 20.0}
MISSION = {"name": "short-row", "field": {"origin": [0.0, 0.0], "heading_deg": 0.0, "row_spacing_m": 0.75},
           "steps": [{"maneuver": "row", "length_m": 2.0}]}
FLOOR = 10**6  # the recorder's free-space floor (bytes)
DISK_FILLS_AT_S = 45.0


async def _wall_until(cond: Callable[[], bool], timeout_s: float = 60.0) -> None:
    """Wait in real time with the virtual clock standing still (the writer thread's answer, like a device's)."""
    def wait() -> None:
        deadline = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < deadline:
            time.sleep(0.005)

    await asyncio.to_thread(wait)
    assert cond(), "condition not met in real time"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], dict[str, Any]]:
    d = tmp_path_factory.mktemp("pbonly")
    cfg = load_config(None, {"field.geo_origin": ORIGIN, "sim.seed": 5})
    mission = parse_mission(MISSION, cfg.robot.stroke_m)
    free = [10**12]
    box: dict[str, Recorder] = {}

    def setup(sup: Supervisor, bus: Any) -> None:  # the recorder simulate --log makes, with a disk we control
        rec = Recorder.for_run(d / "run.mcap", clock=sup.clock, cfg=cfg, mission=mission, min_free_bytes=FLOOR,
                               free_bytes_of=lambda _p: free[0], retry_s=0.01, flush_s=0.05)
        rec.attach(bus, machine=sup.fsm)
        rec.start()
        box["rec"] = rec

    async def disk_fills(sup: Supervisor) -> None:
        rec = box["rec"]
        await sup.wait_ready()
        await sup.clock.sleep_until(DISK_FILLS_AT_S)
        free[0] = FLOOR // 2
        await _wall_until(lambda: rec.state == "down")
        await asyncio.sleep(2.0)
        free[0] = 10**12
        await _wall_until(lambda: rec.state == "recording" and len(rec.files) == 2)
        await resume_when_clear(sup)

    try:
        result = simulate(cfg, mission, setup=setup, extra_tasks=[disk_fills], truth=True,
                          faults=[FaultSpec(at_s=20.0, device="imu", kind="silent", duration_s=2.0)])
    finally:
        if "rec" in box:
            box["rec"].close()
    rec = box["rec"]
    assert rec.failed is None and rec.dropped == 0
    assert [s.state for s in rec.states] == ["recording", "down", "recording"]
    return list(rec.files), result


def _message_class(schema: Any) -> Any:
    """The message class protobuf builds from the schema record alone (a fresh pool: nothing else to lean on)."""
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _parse_all(path: Path) -> tuple[dict[str, list[Any]], int]:
    """Every message of the file, parsed by protobuf from its channel's schema: topic -> messages; and the
    number of messages the file's own summary counts."""
    out: dict[str, list[Any]] = {}
    classes: dict[int, Any] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "protobuf", channel.topic
            assert schema is not None and schema.encoding == "protobuf", channel.topic
            if channel.id not in classes:
                classes[channel.id] = _message_class(schema)
            out.setdefault(channel.topic, []).append(classes[channel.id].FromString(message.data))
    return out, summary.statistics.message_count


def test_every_message_of_every_channel_parses_with_protobuf_from_the_files_schema(
        run: tuple[list[Path], dict[str, Any]]) -> None:
    files, result = run
    assert len(files) == 2 and result["final_state"] == "IDLE"
    parsed = [_parse_all(p) for p in files]
    for (topics, count), path in zip(parsed, files, strict=True):
        assert sum(len(v) for v in topics.values()) == count > 1000, path
    first, second = parsed[0][0], parsed[1][0]
    every = set(first) | set(second)
    assert {"/log", "/fault", "/field/rows", "/recorder/state", "/recorder/stats", "/position/location", "/pose",
            "/tf", "/imu/imu", "/fsm/input", "/fsm/transition", "/mission", "/sim/fault"} <= every, every

    # the journal: foxglove.Log, its level an enum protobuf names
    logs = first["/log"] + second["/log"]
    stale = [m for m in logs if m.message.startswith("fault cause=stale_imu")]
    assert len(stale) == 1 and stale[0].level == 3
    assert stale[0].DESCRIPTOR.fields_by_name["level"].enum_type.values_by_number[stale[0].level].name == "WARNING"
    assert stale[0].timestamp.seconds > 1_700_000_000 and stale[0].name == "idrive"
    assert any(m.message.startswith("mission_ended ") for m in second["/log"])

    # the faults: the IMU's (before the outage) with its measured values as a map, the recorder's (held, after)
    faults = {m.cause: m for m in first.get("/fault", []) + second.get("/fault", [])}
    assert set(faults) == {"stale_imu", "recorder_down"}
    imu = faults["stale_imu"]
    assert imu.source == "imu" and imu.action == "pause" and imu.state == "RUNNING"
    assert 0.2 <= dict(imu.values)["age_s"] < 0.5 and 20.0 < imu.t < 21.0
    assert faults["recorder_down"].t >= DISK_FILLS_AT_S and "MB free" in faults["recorder_down"].reason

    # the recorder's own account: recording, down (the floor), recording again in the second file
    states = [(m.state, m.reason) for m in first["/recorder/state"] + second["/recorder/state"]]
    assert [s for s, _r in states] == ["recording", "down", "recording"], states
    assert "under the 1 MB limit" in states[1][1] and "resumed" in states[2][1]
    stats = second["/recorder/stats"][-1]
    assert stats.faults == 1 and stats.file_index == 1 and stats.written > 1000 and stats.dropped == 0

    # the map: the rows open every file (latched), the row starting at the geo origin, [lon, lat]
    for topics in (first, second):
        (rows,) = topics["/field/rows"]
        doc = json.loads(rows.geojson)
        (feature,) = doc["features"]
        lon, lat = feature["geometry"]["coordinates"][0]
        assert abs(lon - ORIGIN["lon"]) < 1e-7 and abs(lat - ORIGIN["lat"]) < 1e-7
    loc = first["/position/location"][0]
    assert abs(loc.latitude - ORIGIN["lat"]) < 1e-4 and loc.position_covariance_type == 2


def test_foxgloves_own_classes_read_its_topics_alike(run: tuple[list[Path], dict[str, Any]]) -> None:
    """The Foxglove topics parse with the ``foxglove-schemas-protobuf`` package's classes to the same values
    as with the schema in the file: the wire is Foxglove's, not only self-consistent."""
    fsp = pytest.importorskip("foxglove_schemas_protobuf")
    import importlib

    want = {"/log": "Log", "/field/rows": "GeoJSON", "/pose": "PoseInFrame", "/tf": "FrameTransform",
            "/position/location": "LocationFix"}
    seen: Counter[str] = Counter()
    with run[0][0].open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=list(want)):
            name = want[channel.topic]
            assert schema is not None and schema.name == f"foxglove.{name}"
            official = getattr(importlib.import_module(f"{fsp.__name__}.{name}_pb2"), name).FromString(message.data)
            ours = _message_class(schema).FromString(message.data)
            assert MessageToDict(official) == MessageToDict(ours), channel.topic
            seen[channel.topic] += 1
    assert set(seen) == set(want) and seen["/pose"] > 1000


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from idrive.cli import main

    capsys.readouterr()
    code = main(argv)
    out, _err = capsys.readouterr()
    return code, out


def test_idrive_log_reads_the_protobuf_topics(run: tuple[list[Path], dict[str, Any]], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from idrive.errors import Exit

    files, _ = run
    code, out = _cli(["log", "info", "--json", str(files[0])], capsys)
    info = json.loads(out)
    assert code == Exit.OK and info["error"] is None
    assert info["topics"]["/log"]["schema"] == "foxglove.Log" and info["topics"]["/fault"]["count"] == 1
    assert [(f["source"], round(f["t"])) for f in info["faults"]] == [("imu", 20)]
    code, out = _cli(["log", "info", "--json", str(files[1])], capsys)
    assert code == Exit.OK and json.loads(out)["faults"][0]["source"] == "recorder"

    # export: the messages as a JSON recording has them (the fault's values a JSON object, the log's fields all)
    code, out = _cli(["log", "export", str(files[0]), "--topic", "/fault", "--json"], capsys)
    (fault,) = [json.loads(line)["message"] for line in out.splitlines()]
    assert code == Exit.OK and fault["cause"] == "stale_imu" and set(fault["values"]) == {"age_s"}
    code, out = _cli(["log", "export", str(files[0]), "--topic", "/log", "--json"], capsys)
    logs = [json.loads(line)["message"] for line in out.splitlines()]
    assert code == Exit.OK and len(logs) >= 5
    assert all(set(m) == {"timestamp", "level", "message", "name", "file", "line"} for m in logs)
    assert set(logs[0]["timestamp"]) == {"sec", "nsec"}
    code, out = _cli(["log", "export", str(files[1]), "--topic", "/recorder/state", "--csv"], capsys)
    rows = out.splitlines()
    assert code == Exit.OK and rows[0].split(",")[:3] == ["log_time_s", "t", "state"]
    assert [r.split(",")[2] for r in rows[1:]] == ["down", "recording"]
    buf = io.StringIO()
    from idrive.review.logs import export_jsonl

    assert export_jsonl(files[1], "/field/rows", buf) == 1
    assert json.loads(json.loads(buf.getvalue())["message"]["geojson"])["type"] == "FeatureCollection"

    # replay: every recorded input of the first file, read from protobuf, and every recorded decision
    from idrive.review.replay import replay_fsm

    inputs = len(_parse_all(files[0])[0]["/fsm/input"])
    decisions = len(_parse_all(files[0])[0]["/fsm/transition"])
    report = replay_fsm(files[0])
    assert report["inputs"] == inputs > 5 and report["recorded_decisions"] == decisions > 10

    # plot: the figures, from the protobuf poses, fixes and samples
    pytest.importorskip("matplotlib")
    code, _out = _cli(["log", "plot", str(files[0]), "--out", str(tmp_path / "fig")], capsys)
    assert code == Exit.OK and len(list((tmp_path / "fig").glob("*.png"))) >= 4
