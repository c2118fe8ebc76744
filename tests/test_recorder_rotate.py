"""log.rotate: the daemon closes its recording mid-mission and goes on in a new file, losing nothing."""

from __future__ import annotations

import asyncio
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from hal.clock import Clock
from idrive.bus import Bus
from idrive.control.records import PowerRecord
from idrive.daemon.ctl import Client
from idrive.daemon.service import Daemon
from idrive.recording.recorder import Recorder, RecorderError
from tests.daemon_helpers import run_in_process, sim_cfg

RECORDER_OWN = {"/recorder/stats", "/tf"}  # written by the recorder, not published on the bus


def _file_counts(path: Path) -> Counter[str]:
    """Per-topic counts from the file's summary, checked against a full read of its messages."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = Counter({summary.channels[cid].topic: n
                          for cid, n in summary.statistics.channel_message_counts.items()})
        read = Counter(ch.topic for _s, ch, _m in reader.iter_messages())
        assert {a.name for a in reader.iter_attachments()} >= {"config.json"}
    assert read == counts
    return counts


async def _drive(c: Client, seconds: float) -> None:
    """Wait while keeping the motion lease (any call renews it)."""
    for _ in range(int(seconds / 0.5)):
        await asyncio.sleep(0.5)
        await c.call("heartbeat")


def test_log_rotate_mid_mission_two_readable_files_nothing_lost(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    sock = tmp_path / "d.sock"
    cfg = sim_cfg(**{"daemon.log_dir": str(logs)})

    async def scenario(d: Daemon) -> tuple[dict[str, Any], Daemon]:
        c = await Client.connect(sock)
        await c.call("mission.start", {"name": "rot", "steps": [{"maneuver": "straight", "cycles": 2}]})
        await _drive(c, 4.0)
        assert d.sup is not None and d.sup.state.value == "RUNNING"
        out = await c.call("log.rotate")
        await _drive(c, 4.0)
        assert d.sup.state.value == "RUNNING"
        await c.close()
        return out, d

    out, d = run_in_process(cfg, sock, scenario)
    files = sorted(logs.glob("*.mcap"))
    assert len(files) == 2
    assert out == {"closed": str(files[0]), "current": str(files[1])}
    first, second = _file_counts(files[0]), _file_counts(files[1])
    assert first["/imu/imu"] > 100 and second["/imu/imu"] > 100  # both halves of a moving robot
    assert first["/rpc/request"] >= 2 and second["/rpc/reply"] >= 1  # the rotate's reply is in the new file
    recorded = first + second
    recorded["/pose"] += recorded.pop("/pose/invalid", 0)  # one bus topic, two channels
    for own in RECORDER_OWN:
        recorded.pop(own, None)
    bus = Counter({t: n for t, n in d.bus.counts.items() if n})
    assert d.recorder.dropped == 0
    assert sum(bus.values()) - d.recorder.dropped == sum(recorded.values()), (bus - recorded, recorded - bus)
    assert recorded == bus
    assert not d.recorder.alive()  # closed with the daemon


def test_rotate_refuses_clearly_and_alive_follows_the_thread(tmp_path: Path) -> None:
    async def main() -> tuple[list[bool], list[str], Path, list[Path]]:
        rec = Recorder.for_run(tmp_path / "r.mcap", clock=Clock(wall_epoch=1.75e9), flush_s=0.01)
        bus = Bus()
        rec.attach(bus, logs=False)
        alive = [rec.alive()]
        errors = []
        with pytest.raises(RecorderError) as info:
            rec.rotate()
        errors.append(str(info.value))
        rec.start()
        alive.append(rec.alive())
        with pytest.raises(RecorderError) as info:
            rec.rotate()  # nothing recorded yet
        errors.append(str(info.value))
        for i in range(50):
            bus.publish("/power", PowerRecord(i * 0.05, 24.0, 1.0, 24.0, 0.0, 0.9))
        closed = await asyncio.to_thread(rec.rotate)
        rec.close()
        alive.append(rec.alive())
        return alive, errors, closed, rec.files

    alive, errors, closed, files = asyncio.run(main())
    assert alive == [False, True, False]
    assert errors == ["not recording", "nothing recorded yet: no file to close"]
    assert closed == tmp_path / "r.mcap" and files == [closed, tmp_path / "r-001.mcap"]
    assert _file_counts(files[0])["/power"] == 50
    assert _file_counts(files[1])["/power"] == 0
