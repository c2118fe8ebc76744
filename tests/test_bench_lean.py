"""``idrive.bench.lean``: the tablet's set-up itself — ``idrive run`` on every real driver against the
protocol simulators in another process (the LA25s behind the simulated SLCAN adapter, interface
``lawicel``), recording on — runs from this tree and records what a real daemon records.

Not a timed test: the CPU figures are printed by ``idrive bench``; here only that the set-up holds
(the mission drives, every device's traffic reaches the recording at about its configured rate).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from idrive.bench.lean import RATES, bench_daemon


def test_the_real_driver_set_up_drives_and_records_every_device(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    kept = tmp_path / "run.mcap"
    r = bench_daemon(idle_s=1.0, mission_s=3.0, warmup_s=2.0, keep=kept)
    assert r["state_in_mission"] == "RUNNING"
    assert 0.0 < r["idle_pct"] < 100.0 and 0.0 < r["mission_pct"] < 100.0
    assert "lawicel" in r["set_up"] and r["chunk_compression"] == ["zstd"]
    counts: Counter[str] = Counter()
    t0 = t1 = None
    with kept.open("rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            counts[ch.topic] += 1
            t0 = m.log_time if t0 is None else min(t0, m.log_time)
            t1 = m.log_time if t1 is None else max(t1, m.log_time)
    assert t0 is not None and t1 is not None
    span = (t1 - t0) / 1e9
    assert span > 4.0

    def rate(topic: str) -> float:
        return counts[topic] / span

    # rates from the simulators in the other process (a loaded machine may lose some: half at least)
    assert rate("/imu/imu") >= 0.5 * RATES["imu_hz"]
    assert 0.5 * 50 <= rate("/imu/raw") <= 1.2 * 50  # one raw frame per 20 ms read, 4 packets each
    assert rate("/position/fix") >= 0.5 * RATES["prism_hz"]
    assert rate("/slide/telemetry") >= 0.5 * RATES["roboteq_hz"]
    for n in ("spike_left", "spike_right", "tool"):  # the LA25s' feedback over SLCAN, from the other process
        assert rate(f"/{n}/state") >= 0.5 * RATES["actuator_hz"], n
    raw_can = [t for t in counts if t.endswith("/raw") and t.split("/")[1] in ("spike_left", "spike_right", "tool")]
    assert raw_can and sum(counts[t] for t in raw_can) / span >= 0.5 * 3 * RATES["actuator_hz"]


def test_the_grid_floor_wakes_once_per_grid_instant_and_closes_its_ports() -> None:
    """The floor's loop keeps a schedule: 0.1 s on a 20 ms grid is five wake-ups however late each
    one comes, and its pipes are closed after (the bench runs it in a child, but it must not leak)."""
    import asyncio
    import os

    from idrive.bench.wakefloor import _grid_loop

    before = len(os.listdir("/proc/self/fd"))
    ticks = asyncio.run(_grid_loop(0.1, 0.02, 3))
    assert ticks in (5, 6)  # t0 + k * 0.02 < t0 + 0.1 for k = 0..4, a sixth where the sum rounds under
    assert len(os.listdir("/proc/self/fd")) == before


def test_the_bench_line_puts_the_grid_floor_beside_the_goal() -> None:
    from idrive.bench.lean import line

    f = {"idle_pct": 7.1, "mission_pct": 7.5, "mb_per_field_hour": 80.0, "msg_per_s": 690.0,
         "loadavg_1m_at_start": 0.5, "grid_floor": {"pct": 1.12, "us_per_wake": 224.5, "grid_s": 0.02, "ports": 4}}
    text = line(f)
    assert "only wakes on the 20 ms grid and reads 4 ports takes 1.12 %" in text
    assert "224.5 us a wake-up" in text


def test_the_recorder_comparison_writes_both_files_whole_and_gives_the_cores_back(tmp_path: Path) -> None:
    import io
    import os

    from mcap.reader import make_reader
    from mcap.writer import MCAP0_MAGIC as MCAP_MAGIC  # a file's last 8 bytes once its writer finished

    from idrive.bench.recorder import _messages
    from idrive.bench.rectime import compare

    msgs = _messages(2000)
    cores = os.sched_getaffinity(0)
    res = compare(msgs, tmp_path, rounds=2, one_core=True)
    assert os.sched_getaffinity(0) == cores  # pinned for the measurement only
    assert res["rounds"] == 2 and res["dropped"] == 0
    # the printed ratio is the recorder's best time over the bare writer's, from the times as measured
    assert res["bare_writer_s"] > 0 and res["recorder_s"] > 0
    assert res["ratio"] == round(res["recorder_s"] / res["bare_writer_s"], 2)
    for name in ("bare.mcap", "rec.mcap"):
        data = (tmp_path / name).read_bytes()
        assert data.endswith(MCAP_MAGIC), f"{name}: no closing magic, the writer did not finish"
        reader = make_reader(io.BytesIO(data))
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{name}: no summary section"
        topics = [c.topic for _s, c, _m in reader.iter_messages()]
        assert topics.count("/imu/imu") == 1600 and topics.count("/slide/telemetry") == 400, name
        assert summary.statistics.message_count == len(topics), name  # the summary counts what is there


def test_the_grid_floor_is_measured_in_a_child_of_its_own() -> None:
    from idrive.bench.wakefloor import bench_grid_floor

    res = bench_grid_floor(seconds=0.2)
    assert "error" not in res, res
    assert res["grid_s"] == 0.02 and res["ports"] == 4
    assert 0 < res["wakes_per_s"] <= 50.5  # on schedule at best, later under load, never sooner
    assert res["pct"] > 0 and res["us_per_wake"] > 0
