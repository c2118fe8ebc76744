"""The black box survives the disk: a disk that fills (an injected ENOSPC, or the free-space floor) puts the
recorder down, the failsafe pauses the mission, and when space returns recording resumes in a new file, with
nothing that was recorded (or published meanwhile) lost. Files 0640; retention deletes the oldest closed first."""

from __future__ import annotations

import asyncio
import errno
import os
import stat
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from hal.clock import Clock
from idrive.bus import Bus
from idrive.config import ROOT, RecorderConfig, load_config
from idrive.control._state import Event, State
from idrive.control.failsafe import Action, Failsafe, Inputs, Limits
from idrive.control.mission import load_mission, parse_mission
from idrive.control.records import TOPIC_RECORDER, TOPIC_TRANSITION, PowerRecord, RecorderState
from idrive.control.summary import Summary
from idrive.control.supervisor import Supervisor
from idrive.recording.recorder import Recorder
from idrive.recording.retention import Retention
from idrive.recording.sink import Sink
from idrive.review.logs import check
from idrive.review.payload import Decoder
from idrive.vtime import run_virtual

MISSION = ROOT / "configs" / "missions" / "paper-straight.toml"
RECORDER_OWN = {"/recorder/stats", "/tf"}  # written by the recorder itself, not published on the bus


class Disk:
    """A filesystem of ``capacity`` bytes shared by every file opened on it: a write that does not fit
    fails with ENOSPC (nothing of it written), as a full ext4 does. ``grow`` is the operator freeing space."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.used = 0
        self.lock = threading.Lock()
        self.refused = 0

    def open(self, path: Path) -> DiskFile:
        return DiskFile(self, path)

    def grow(self, extra: int) -> None:
        with self.lock:
            self.capacity += extra


class DiskFile(Sink):
    def __init__(self, disk: Disk, path: Path) -> None:
        super().__init__(path)
        self.disk = disk

    def write(self, data: bytes | bytearray | memoryview) -> int:
        with self.disk.lock:
            if self.disk.used + len(data) > self.disk.capacity:
                self.disk.refused += 1
                raise OSError(errno.ENOSPC, "No space left on device")
            self.disk.used += len(data)
        return super().write(data)


def _file_counts(path: Path) -> Counter[str]:
    """Per-topic counts from the file's summary (an indexed, finished file), checked against a full read."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, path
        by_id = summary.statistics.channel_message_counts
        counts = Counter({summary.channels[cid].topic: n for cid, n in by_id.items()})
        assert Counter(ch.topic for _s, ch, _m in reader.iter_messages()) == counts
    return counts


async def _until(cond: Callable[[], bool], timeout_s: float = 600.0, step_s: float = 0.05) -> float:
    """Wait on virtual time (the simulation runs meanwhile) until ``cond``; returns the time waited."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    while not cond():
        if loop.time() - t0 > timeout_s:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(step_s)
    return loop.time() - t0


async def _wall_until(cond: Callable[[], bool], timeout_s: float = 20.0) -> None:
    """Wait in real time with the virtual clock standing still (a thread's answer, like a device's)."""
    def wait() -> None:
        deadline = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < deadline:
            time.sleep(0.005)

    await asyncio.to_thread(wait)
    assert cond(), "condition not met in real time"


def test_disk_full_pauses_the_mission_and_recording_resumes_in_a_new_file(tmp_path: Path) -> None:
    cfg = load_config(None)
    mission = parse_mission({"name": "two", "steps": [{"maneuver": "straight", "cycles": 2}]}, cfg.robot.stroke_m)
    disk = Disk(capacity=250_000)  # full about a minute into the two cycles
    bus_counts: Counter[str] = Counter()
    steps: list[tuple[str, float]] = []
    seen: dict[str, Any] = {}

    async def main() -> Recorder:
        clock = Clock(wall_epoch=1_750_000_000.0)
        bus = Bus()
        summary = Summary()
        bus.listen(summary.feed)
        sup = Supervisor(cfg, bus, clock)
        rec = Recorder.for_run(tmp_path / "run.mcap", clock=clock, cfg=cfg, mission=mission, flush_s=0.02,
                               chunk_size=16_000, retry_s=0.02, open_stream=disk.open)
        rec.attach(bus, machine=sup.fsm)
        bus.listen(lambda topic, _m: bus_counts.update([topic]))

        def on_state(_t: str, m: RecorderState) -> None:
            steps.append((f"recorder {m.state}", m.t))

        def on_transition(_t: str, tr: Any) -> None:
            moved = tr.from_state != tr.to_state
            if tr.table == "supervisor" and tr.to_state in (State.PAUSED, State.RUNNING) and moved:
                steps.append((f"mission {tr.to_state.lower()}", tr.t))

        bus.listen(on_state, [TOPIC_RECORDER])
        bus.listen(on_transition, [TOPIC_TRANSITION])
        rec.start()

        async def scenario(s: Supervisor) -> None:
            await _until(lambda: rec.state == "down")  # the disk fills as the robot drives
            await _until(lambda: s.state is State.PAUSED, timeout_s=1.0, step_s=0.01)
            st = s.status_record()
            seen["status"] = (st.state, st.recorder, st.recorder_reason, st.failsafe)
            seen["first_file"] = rec.files[0]
            await asyncio.sleep(5.0)  # the robot stands; the disk is still full
            refused = disk.refused
            await _wall_until(lambda: disk.refused >= refused + 3)  # the recorder keeps trying, in vain
            seen["refused_while_down"] = s.dispatch(Event.RESUME, source="test").refused
            steps.append(("space returns", s.now()))
            disk.grow(50_000_000)
            await _wall_until(lambda: rec.state == "recording")
            await _until(lambda: not s.dispatch(Event.RESUME, source="test").refused, timeout_s=5.0, step_s=0.1)

        try:
            await sup.run(mission, extra_tasks=[scenario])
        finally:
            await asyncio.to_thread(rec.close)
        await asyncio.sleep(0)
        seen["result"] = summary.result(mission)
        return rec

    rec = run_virtual(main())
    names = [s for s, _ in steps]
    # the steps, in order: recorder down, mission paused, space back, recorder up again, mission resumed
    assert names.count("recorder recording") == 2 and names.count("recorder down") == 1, steps
    order = ["recorder down", "mission paused", "space returns", "recorder recording", "mission running"]
    at = [names.index(order[0])]
    for n in order[1:]:
        at.append(names.index(n, at[-1] + 1))
    times = [steps[i][1] for i in at]
    assert times == sorted(times) and times[1] - times[0] < 0.2, steps  # paused within a tick of the fault
    state, recorder, reason, failsafe = seen["status"]
    assert (state, recorder, failsafe) == ("PAUSED", "down", "pause") and "disk full" in reason
    assert "cannot resume" in seen["refused_while_down"] and "recorder" in seen["refused_while_down"]
    result = seen["result"]
    assert result["final_state"] == "IDLE" and result["cycles"] == 2 and result["faults"]  # finished after the resume
    assert [f["cause"] for f in result["faults"]] == ["recorder_down"], result["faults"]
    # two files, both finished and indexed: the one the fault cut (sealed in place) and the one after it
    assert len(rec.files) == 2 and rec.files[0] == seen["first_file"] and rec.files[1].name == "run-001.mcap"
    assert all(check(p)["ok"] for p in rec.files), [check(p) for p in rec.files]
    first, second = _file_counts(rec.files[0]), _file_counts(rec.files[1])
    assert first["/imu/imu"] > 1000 and second["/imu/imu"] > 1000
    # nothing lost: every message published on the bus is in one of the two files, exactly once
    recorded = first + second
    recorded["/pose"] += recorded.pop("/pose/invalid", 0)
    for own in RECORDER_OWN:
        recorded.pop(own, None)
    assert rec.dropped == 0
    assert recorded == bus_counts
    assert [s.state for s in rec.states] == ["recording", "down", "recording"]
    assert stat.S_IMODE(os.stat(rec.files[1]).st_mode) == 0o640
    # the new file says what the disk did: /recorder/stats with the fault, and /recorder/state down then up
    with rec.files[1].open("rb") as f:
        reader = make_reader(f)
        stats = [Decoder().as_json(c, m.data, s) for s, c, m in reader.iter_messages(topics=["/recorder/stats"])]
    with rec.files[1].open("rb") as f:
        states = [Decoder().as_json(c, m.data, s)
                  for s, c, m in make_reader(f).iter_messages(topics=["/recorder/state"])]
    assert stats and stats[0]["faults"] == 1 and "disk full" in stats[0]["last_fault"] and stats[0]["down_s"] > 0
    assert stats[0]["retries"] >= 3
    assert [s["state"] for s in states] == ["down", "recording"] and "resumed after" in states[1]["reason"]


def test_free_space_floor_puts_the_recorder_down_until_there_is_room(tmp_path: Path) -> None:
    free = [10_000_000_000]
    logs = tmp_path / "logs"

    async def main() -> tuple[Recorder, list[RecorderState]]:
        clock = Clock(wall_epoch=1.75e9)
        bus = Bus()
        states: list[RecorderState] = []
        bus.listen(lambda _t, m: states.append(m), [TOPIC_RECORDER])
        rec = Recorder.for_daemon(logs, clock, recorder=RecorderConfig(min_free_mb=100, retry_s=0.01), flush_s=0.01,
                                  free_bytes_of=lambda _p: free[0], batch_s=0.005)  # the file opens at once
        rec.attach(bus, logs=False)
        rec.start()
        for i in range(300):
            bus.publish("/power", PowerRecord(i * 0.05, 24.0, 1.0, 24.0, 0.0, 0.9))
            await asyncio.sleep(0.001)
            if i == 100:
                free[0] = 99_000_000  # under the floor
                await _wall_until(lambda: rec.state == "down")
            elif i == 200:
                free[0] = 105_000_000  # over the floor, not by a tenth: still down
                await asyncio.sleep(0.05)
                assert rec.state == "down"
                free[0] = 111_000_000
                await _wall_until(lambda: rec.state == "recording")
        await asyncio.to_thread(rec.close)
        await asyncio.sleep(0)
        return rec, states

    rec, states = asyncio.run(main())
    assert [s.state for s in states] == ["recording", "down", "recording"]
    assert "MB free, under the 100 MB limit" in states[1].reason
    files = sorted(logs.glob("idrive-*.mcap"))
    assert len(files) == 2 and all(check(p)["ok"] for p in files)
    counts = [_file_counts(p)["/power"] for p in files]
    assert sum(counts) == 300 and min(counts) > 0 and rec.dropped == 0  # each message once, in one of the two


def test_a_disk_that_stays_full_holds_what_it_can_and_counts_the_rest(tmp_path: Path) -> None:
    disk = Disk(capacity=10_000)  # the header and a few chunks of 4 kB

    async def main() -> Recorder:
        rec = Recorder.for_run(tmp_path / "r.mcap", clock=Clock(wall_epoch=1.75e9), flush_s=0.01, retry_s=0.01,
                               chunk_size=4_000, hold_bytes=20_000, open_stream=disk.open)
        bus = Bus()
        rec.attach(bus, logs=False)
        rec.start()
        for i in range(2000):
            bus.publish("/power", PowerRecord(i * 0.05, 24.0, 1.0, 24.0, 0.0, 0.9))
            if i % 50 == 0:
                await asyncio.sleep(0.005)
        await _wall_until(lambda: rec.state == "down")
        await asyncio.to_thread(rec.close)
        return rec

    rec = asyncio.run(main())
    assert rec.down is not None and "disk full" in rec.down and rec.failed is None
    written = _file_counts(rec.files[0])["/power"]  # the file the fault cut, sealed at close
    assert 0 < written < 2000
    assert 0 < rec.dropped < 2000  # more than the hold: counted, not silently gone


def test_recorder_down_is_a_failsafe_condition_with_a_configurable_action() -> None:
    fs = Failsafe(Limits())
    [d] = fs.evaluate(1.0, Inputs(recorder_down="recording stopped: disk full: x.mcap"))
    assert (d.cause, d.device, d.action) == ("recorder_down", "recorder", Action.PAUSE)
    assert [h.cause for h in fs.holding_pause()] == ["recorder_down"]
    assert fs.evaluate(1.5, Inputs()) == []  # gone, but a pause clears after clear_s
    [c] = fs.evaluate(2.6, Inputs())
    assert c.cleared and not fs.holding_pause()
    warn = Failsafe(Limits(actions={"recorder_down": Action.WARN}))
    assert warn.evaluate(0.0, Inputs(recorder_down="x"))[0].action is Action.WARN
    stop = Failsafe(Limits(actions={"recorder_down": Action.SAFE_STOP}))
    assert stop.evaluate(0.0, Inputs(recorder_down="x"))[0].action is Action.SAFE_STOP
    assert stop.reset_blockers()  # a stop latches until a reset, refused while the disk is still full
    with pytest.raises(ValueError, match="estop is not one of warn, pause, safe_stop"):
        Limits(actions={"recorder_down": Action.ESTOP})
    with pytest.raises(ValueError, match="not configurable"):
        Limits(actions={"stale_imu": Action.WARN})


def test_fault_action_comes_from_the_recorder_config() -> None:
    cfg = load_config(None)
    assert Limits.from_config(cfg).rule("recorder_down").action is Action.PAUSE  # the default
    for name, action in (("warn", Action.WARN), ("safe_stop", Action.SAFE_STOP)):
        with_recorder = cfg.model_copy(update={"recorder": RecorderConfig(fault_action=name)})  # type: ignore[arg-type]
        assert Limits.from_config(with_recorder).rule("recorder_down").action is action
    with pytest.raises(ValueError, match="fault_action"):
        RecorderConfig(fault_action="ignore")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        RecorderConfig(keep_gb=float("nan"))


def test_a_mission_does_not_start_while_the_recorder_is_down(tmp_path: Path) -> None:
    cfg = load_config(None)
    mission = load_mission(MISSION, cfg.robot.stroke_m)
    out: dict[str, Any] = {}

    async def main() -> None:
        clock = Clock(wall_epoch=1.75e9)
        bus = Bus()
        sup = Supervisor(cfg, bus, clock)

        async def scenario(s: Supervisor) -> None:
            await s.wait_ready()
            bus.publish(TOPIC_RECORDER, RecorderState(s.now(), "down", "recording stopped: disk full: x"))
            out["refused"] = s.dispatch(Event.START, mission=mission).refused
            out["status"] = s.status_record().recorder
            bus.publish(TOPIC_RECORDER, RecorderState(s.now(), "recording", "resumed"))
            await asyncio.sleep(1.5)  # the pause condition clears after its clear_s
            out["started"] = s.dispatch(Event.START, mission=mission).ok
            s.dispatch(Event.ABORT)

        await sup.run(None, extra_tasks=[scenario])

    run_virtual(main())
    assert "cannot start" in out["refused"] and "disk full" in out["refused"]
    assert out["status"] == "down" and out["started"]


def test_recordings_are_created_0640_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o000)
    try:
        (tmp_path / "old.mcap").write_bytes(b"x")
        os.chmod(tmp_path / "old.mcap", 0o666)
        for name in ("new.mcap", "old.mcap"):
            Sink(tmp_path / name).close()
            assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == 0o640, name
    finally:
        os.umask(old)


def test_retention_deletes_the_oldest_closed_recordings_first(tmp_path: Path) -> None:
    now = 1_750_000_000.0
    sizes = {"idrive-20250101-000000-000.mcap": 400, "idrive-20250102-000000-000.mcap": 300,
             "idrive-20250103-000000-000.mcap": 200, "idrive-20250104-000000-000.mcap": 100,
             "notes.mcap": 5000}
    for i, (name, size) in enumerate(sizes.items()):
        p = tmp_path / name
        p.write_bytes(b"\0" * size)
        os.utime(p, (now - (10 - i) * 86400, now - (10 - i) * 86400))
    current = tmp_path / "idrive-20250101-000000-000.mcap"  # the oldest, but being written: never deleted
    by_size = Retention(tmp_path, keep_bytes=650)
    assert [p.name for p in by_size.plan([current], now)] == ["idrive-20250102-000000-000.mcap",
                                                                "idrive-20250103-000000-000.mcap"]
    by_age = Retention(tmp_path, keep_s=7.5 * 86400)
    assert [p.name for p in by_age.plan([], now)] == ["idrive-20250101-000000-000.mcap",
                                                       "idrive-20250102-000000-000.mcap",
                                                       "idrive-20250103-000000-000.mcap"]
    assert Retention(tmp_path).plan([], now) == []  # no limit set: nothing is ever deleted
    deleted = by_size.apply([current], now)
    assert len(deleted) == 2 and not deleted[0].exists() and current.exists() and (tmp_path / "notes.mcap").exists()


def test_the_daemon_recorder_applies_retention_when_a_file_closes(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    old = logs / "idrive-20240101-000000-000.mcap"
    old.write_bytes(b"\0" * 1000)
    os.utime(old, (time.time() - 40 * 86400,) * 2)

    async def main() -> Recorder:
        rec = Recorder.for_daemon(logs, Clock(wall_epoch=1.75e9), recorder=RecorderConfig(keep_days=30, min_free_mb=0),
                                  flush_s=0.01)
        bus = Bus()
        rec.attach(bus, logs=False)
        rec.start()
        for i in range(20):
            bus.publish("/power", PowerRecord(i * 0.05, 24.0, 1.0, 24.0, 0.0, 0.9))
        await asyncio.to_thread(rec.close)
        return rec

    rec = asyncio.run(main())
    assert not old.exists() and len(rec.files) == 1 and rec.files[0].exists()
