"""``idrive bench``'s figures for the daemon on real drivers, as on the tablet: CPU, recording size, recorder cost.

The set-up is the tablet's, with the hardware replaced by its protocol simulators in a process of
their own (``python -m idrive.bench.serve``: the Roboteq, the VN-100 and the Trimble on ptys, as the
abuse bench has them, and the three LA25 actuators behind a simulated SLCAN USB-CAN adapter on a
pty, ``sim_backends.slcan_sim``). ``idrive run`` runs as its own process on the real drivers, at full
rates — IMU 200 Hz, prism 20 Hz, Roboteq telemetry 50 Hz, the three LA25s' feedback at 20 Hz — with
recording on (``daemon.log_dir``). The LA25 driver reaches its actuators as it would through a
CANable or a Lawicel CANUSB (``settings.interface = "lawicel"``, ``drivers.la25.slcan``): this
machine has no ``vcan`` for SocketCAN, and python-can's ``virtual`` bus cannot leave a process. So
the daemon's CPU is the daemon's alone; the simulated world and every simulator are in the other
process. (With SocketCAN on the tablet the kernel does the line work that the SLCAN parsing does
here, so the CAN part of the figure is, if anything, a little high.)

- ``bench_daemon``: the daemon's CPU in % of one core (every thread's run time from
  ``/proc/PID/task/*/schedstat``) while idle and while a mission drives; the recording's MB per
  field hour over the mission's part, and its messages per second by topic.
- ``bench_recorder_mix``: the recorder against a bare ``mcap.writer.Writer`` on the message mix of
  that recording (the daemon's own messages, read back into their types), in the same run.

Goals: ≤ 1 % of a core idle, ≤ 2 % in a mission — a tablet on battery in the field has the daemon beside
the operator page and the journal; ≤ 20 MB per field hour, so a season of recordings fits the tablet's
storage; recorder ≤ 1.3× the bare writer, so recording costs the control loop little more than the
file's own writing. Absolute CPU figures on a shared machine are noisy; the load is printed.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from idrive.bench.serve import ALL_DEVICES, device_sections
from idrive.bench.wakefloor import bench_grid_floor
from idrive.config import ROOT

RATES = {"imu_hz": 200.0, "prism_hz": 20.0, "roboteq_hz": 50.0, "actuator_hz": 20.0}
GOAL_IDLE_PCT = 1.0
GOAL_MISSION_PCT = 2.0
GOAL_MB_PER_H = 20.0
GOAL_RECORDER_RATIO = 1.3
GOAL_SLIM_MB_PER_H = 10.0  # the uplink's copy: a field day's worth over a mobile link
MISSION = [{"maneuver": "straight", "cycles": 3}]


def _sim_section() -> list[str]:
    return ["[sim]", "seed = 1", f"imu_rate_hz = {RATES['imu_hz']}", f"prism_rate_hz = {RATES['prism_hz']}",
            f"slide_rate_hz = {RATES['roboteq_hz']}", f"actuator_rate_hz = {RATES['actuator_hz']}", ""]


def _daemon_config(tmp: Path, endpoints: dict[str, Any], telemetry: str | None, encoding: str | None = None,
                   record: bool = True) -> Path:
    log_dir = str(tmp / "logs") if record else ""  # "": off (unset would record to the default directory)
    lines = ["[daemon]", f"log_dir = {json.dumps(log_dir)}", "", *_sim_section()]
    if encoding:
        lines += ["[recorder]", f"encoding = {json.dumps(encoding)}", ""]
    extra: dict[str, dict[str, Any]] = {
        "slide": {"telemetry_hz": RATES["roboteq_hz"], **({"telemetry": telemetry} if telemetry else {})},
        "imu": {"rate_hz": RATES["imu_hz"], "baud": 921600},
        "position": {"rate_hz": RATES["prism_hz"]},
    }
    lines += device_sections(endpoints, extra)  # the IMU at 921600 baud: 200 Hz needs the line
    p = tmp / "daemon.toml"
    p.write_text("\n".join(lines), encoding="utf-8")
    return p


def _cpu_s(pid: int) -> float:
    """Run time of every thread of ``pid`` so far, in seconds (schedstat: ns, finer than utime's ticks)."""
    total = 0
    for task in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError, ValueError, IndexError), \
                open(f"/proc/{pid}/task/{task}/schedstat", encoding="ascii") as f:
            total += int(f.read().split()[0])
    return total / 1e9


def _wakeups(pid: int) -> int:
    """Voluntary context switches of every thread of ``pid`` so far: how often the daemon went to
    sleep and was woken (each loop wait that blocked, each lock handed over)."""
    total = 0
    for task in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError, ValueError), open(f"/proc/{pid}/task/{task}/status", encoding="ascii") as f:
            for row in f:
                if row.startswith("voluntary_ctxt_switches:"):
                    total += int(row.split()[1])
    return total


async def _measure(pid: int, seconds: float, client: Any) -> tuple[float, float]:
    """% of one core over ``seconds``, and wake-ups per second, calling ``status`` twice a second (an
    operator panel; keeps a lease)."""
    c0, k0, w0 = _cpu_s(pid), _wakeups(pid), time.monotonic()
    end = w0 + seconds
    while time.monotonic() < end:
        await client.call("status")
        await asyncio.sleep(0.5)
    wall = time.monotonic() - w0
    return 100.0 * (_cpu_s(pid) - c0) / wall, (_wakeups(pid) - k0) / wall


def _recording_bytes(log_dir: Path) -> int:
    return sum(p.stat().st_size for p in log_dir.glob("*.mcap"))


async def _drive(sock: Path, pid: int, log_dir: Path, idle_s: float, mission_s: float,
                 warmup_s: float) -> dict[str, Any]:
    from idrive.daemon.ctl import Client

    client = await Client.connect(sock)
    try:
        await asyncio.sleep(warmup_s)
        idle, idle_wakeups = await _measure(pid, idle_s, client)
        st = await client.call("status")
        if st.get("state") != "IDLE":
            raise RuntimeError(f"the daemon is {st.get('state')} before the mission: {st.get('reasons')}")
        await client.call("mission.start", {"name": "bench", "steps": MISSION})
        await asyncio.sleep(1.0)
        b0, t0 = _recording_bytes(log_dir), time.monotonic()
        mission, mission_wakeups = await _measure(pid, mission_s, client)
        b1, t1 = _recording_bytes(log_dir), time.monotonic()
        st = await client.call("status")
        with contextlib.suppress(Exception):
            await client.call("mission.abort")
    finally:
        await client.close()
    return {"idle_pct": round(idle, 2), "mission_pct": round(mission, 2), "state_in_mission": st.get("state"),
            "idle_wakeups_per_s": round(idle_wakeups, 1), "mission_wakeups_per_s": round(mission_wakeups, 1),
            "mission_bytes": b1 - b0, "mission_wall_s": round(t1 - t0, 3)}


def bench_daemon(idle_s: float = 20.0, mission_s: float = 20.0, warmup_s: float = 5.0,
                 telemetry: str | None = None, keep: Path | None = None, encoding: str | None = None,
                 record: bool = True) -> dict[str, Any]:
    """The daemon's CPU idle and in a mission, and its recording's size, on real drivers at full rates
    (``record`` False: the same without ``daemon.log_dir``, for what the recording costs)."""
    from idrive.bench.abuse import _wait_ready

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out: dict[str, Any] = {"rates": RATES, "set_up": (
        "idrive run (own process) on the Roboteq, VN-100, Trimble and LA25 drivers against their protocol "
        "simulators in another process (python -m idrive.bench.serve: the serial devices on ptys, the three "
        "LA25s behind a simulated SLCAN adapter on a pty, the driver on interface lawicel); the daemon's CPU is "
        "its own; recording on"),
        "goal_idle_pct": GOAL_IDLE_PCT, "goal_mission_pct": GOAL_MISSION_PCT, "goal_mb_per_field_hour": GOAL_MB_PER_H,
        "loadavg_1m_at_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="idrive-lean-") as tmp_s:
        tmp = Path(tmp_s)
        serve_cfg = tmp / "serve.toml"
        serve_cfg.write_text("\n".join(_sim_section()), encoding="utf-8")
        serve = subprocess.Popen([sys.executable, "-m", "idrive.bench.serve", "--config", str(serve_cfg),
                                  "--devices", ALL_DEVICES], stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True, env=env, cwd=ROOT)
        daemon: subprocess.Popen[bytes] | None = None
        log: Any = None
        try:
            assert serve.stdout is not None
            endpoints = json.loads(serve.stdout.readline())
            cfg = _daemon_config(tmp, endpoints, telemetry, encoding, record)
            sock = tmp / "idrive.sock"
            log = open(tmp / "daemon.log", "wb")  # noqa: SIM115 — closed after the process
            daemon = subprocess.Popen([sys.executable, "-m", "idrive.cli", "run", "--config", str(cfg),
                                       "--socket", str(sock)], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
            asyncio.run(_wait_ready(sock, daemon))
            out["daemon_pid"] = daemon.pid
            out.update(asyncio.run(_drive(sock, daemon.pid, tmp / "logs", idle_s, mission_s, warmup_s)))
        finally:
            for p in (daemon, serve):
                if p is not None and p.poll() is None:
                    p.terminate()
                    try:
                        p.wait(15)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
            if serve.stdout is not None:
                serve.stdout.close()
            if log is not None:
                log.close()
        files = sorted((tmp / "logs").glob("*.mcap"))
        out["mb_per_field_hour"] = round(out["mission_bytes"] / 1e6 / (out["mission_wall_s"] / 3600.0), 1)
        if files:
            out.update(_topics(files[-1]))
            from idrive.bench.recfloor import raw_floor

            out["imu_raw_floor"] = raw_floor(files[-1])  # what no encoding can go under
            if keep is not None:
                keep.write_bytes(files[-1].read_bytes())
    out["idle_ok"] = out["idle_pct"] <= GOAL_IDLE_PCT
    out["mission_ok"] = out["mission_pct"] <= GOAL_MISSION_PCT
    out["size_ok"] = out["mb_per_field_hour"] <= GOAL_MB_PER_H
    return out


def _topics(path: Path) -> dict[str, Any]:
    """Messages per second and compressed-share estimate by topic (uncompressed bytes), and the encodings."""
    from mcap.reader import make_reader

    counts: Counter[str] = Counter()
    raw_bytes: Counter[str] = Counter()
    encodings: dict[str, str] = {}
    t0 = t1 = None
    with open(path, "rb") as f:
        r = make_reader(f)
        for _schema, channel, msg in r.iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            raw_bytes[channel.topic] += len(msg.data)
            encodings[channel.topic] = channel.message_encoding
            t0 = msg.log_time if t0 is None else min(t0, msg.log_time)
            t1 = msg.log_time if t1 is None else max(t1, msg.log_time)
        summary = r.get_summary()
    span = max(1e-9, ((t1 or 0) - (t0 or 0)) / 1e9)
    top = sorted(counts, key=lambda k: -raw_bytes[k])[:8]
    alone = _mb_per_hour_alone(path, set(top), span)
    compression = sorted({ci.compression for ci in summary.chunk_indexes}) if summary is not None else []
    return {"recorded_s": round(span, 1), "msg_per_s": round(sum(counts.values()) / span, 1),
            "topics_msg_per_s": {k: round(counts[k] / span, 1) for k in top},
            "topics_kb_per_s_uncompressed": {k: round(raw_bytes[k] / span / 1e3, 2) for k in top},
            "topics_mb_per_field_hour_alone": alone,
            "message_encodings": sorted(set(encodings.values())), "chunk_compression": compression}


def _bus_messages(path: Path) -> list[tuple[str, Any]]:
    """A recording's messages as the bus carried them: each in its type again; ``/pose`` back to the
    ``PoseRecord`` it was written from; what the recorder writes itself (``/tf``, ``/recorder/*``) left out."""
    from idrive.control.records import PoseRecord
    from idrive.review.logs import read_messages

    _rec, messages = read_messages(path)
    out: list[tuple[str, Any]] = []
    for topic, t, msg in messages:
        if topic == "/tf" or topic.startswith("/recorder/") or topic == "/log":
            continue
        if topic == "/pose" and isinstance(msg, dict):
            q = msg["pose"]["orientation"]
            x, y, z, w = q["x"], q["y"], q["z"], q["w"]
            yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
            roll = math.degrees(math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
            pos = msg["pose"]["position"]
            msg = PoseRecord(t, pos["x"], pos["y"], pos["z"], yaw, roll, pitch)
        if dataclasses.is_dataclass(msg):
            out.append((topic, msg))
    return out


def bench_recorder_mix(path: Path, n: int = 100_000, encoding: str = "protobuf") -> dict[str, Any]:
    """The recorder (listener, queue, writer thread) against a bare ``Writer`` on the same ``n`` real bus messages.

    The mix is the recording's own (its messages repeated, times shifted, up to ``n``); the bare writer
    serializes them with the same encoders as the recorder in ``encoding`` (protobuf: ``pbcodec``,
    ``foxproto`` for ``/pose`` and ``/tf``; json: ``codec_for``, ``foxjson``) and writes them on one
    thread, as the recorder's file does (zstd chunks, no message indexes).
    """
    from idrive.bench.rectime import compare

    base = _bus_messages(path)
    if not base:
        return {"error": f"{path}: no bus messages in it"}
    span = max(1e-3, base[-1][1].t - base[0][1].t) + 0.01
    msgs: list[tuple[str, Any]] = []
    k = 0
    while len(msgs) < n:
        shift = k * span
        msgs += [(tp, dataclasses.replace(m, t=m.t + shift)) for tp, m in base[: n - len(msgs)]]
        k += 1
    mix = Counter(tp for tp, _ in msgs)
    with tempfile.TemporaryDirectory() as d:
        res = compare(msgs, Path(d), encoding, message_index=False)  # as the recorder's file: no message indexes
        one = compare(msgs, Path(d), encoding, message_index=False, one_core=True)
    res["ratio_one_core"] = one["ratio"]
    return {"messages": n, "encoding": encoding, "mix": {k: round(v / n, 3) for k, v in mix.most_common(8)},
            "from": "a recording of the daemon on real drivers", **res, "goal_ratio": GOAL_RECORDER_RATIO}


def bench_real_drivers(idle_s: float = 20.0, mission_s: float = 20.0, n: int = 100_000) -> dict[str, Any]:
    """``idrive bench``'s entry: the daemon's figures, then the recorder on that run's message mix."""
    with tempfile.TemporaryDirectory() as d:
        keep = Path(d) / "run.mcap"
        out = bench_daemon(idle_s, mission_s, keep=keep)
        out["recorder_mix"] = bench_recorder_mix(keep, n) if keep.exists() else {"error": "no recording kept"}
        out["slim"] = _slim_figure(keep)
        out["slim_mb_per_field_hour"] = out["slim"].get("slim_mb_per_field_hour")
    off = bench_daemon(idle_s / 2, mission_s / 2, record=False)  # the same daemon, recording off
    out["recording_off"] = {"idle_pct": off["idle_pct"], "mission_pct": off["mission_pct"]}
    out["grid_floor"] = bench_grid_floor()  # what the grid alone costs on this machine
    out["grid_floor_pct"] = out["grid_floor"].get("pct")
    mix = out["recorder_mix"]
    out["recorder_ratio"] = mix.get("ratio")
    out["recorder_ok"] = isinstance(mix.get("ratio"), float) and mix["ratio"] <= GOAL_RECORDER_RATIO
    return out


def _slim_figure(path: Path) -> dict[str, Any]:
    """The uplink's copy of that run's recording (``idrive log slim``): its size per field hour."""
    if not path.exists():
        return {"error": "no recording kept"}
    from idrive.bench.recsize import slim_mb_per_hour

    try:
        return slim_mb_per_hour(path)
    except Exception as exc:  # a broken figure is reported, not fatal
        return {"error": f"{type(exc).__name__}: {exc}"}


def slim_line(f: dict[str, Any]) -> str:
    """``slim recording, MB per field hour``, beside the full recording's (the same file, the same span)."""
    s = f.get("slim")
    if not isinstance(s, dict) or "slim_mb_per_field_hour" not in s:
        return ""
    return (f"; slim recording, MB per field hour: {s['slim_mb_per_field_hour']} (goal <= {GOAL_SLIM_MB_PER_H:g}; "
            f"`idrive log slim` of that run's file, {s['full_mb_per_field_hour']} MB/h whole over the same "
            f"{s['recorded_s']} s: high-rate topics at {s['rate_hz']:g} Hz, {len(s['dropped_topics'])} raw-frame "
            f"topics left out; {s['slim_cpu_s']} s CPU to write)")


def line(f: dict[str, Any]) -> str:
    """The human line ``idrive bench`` prints (figures beside their goals)."""
    text = _line("daemon_real_drivers", f) + slim_line(f)
    floor = f.get("imu_raw_floor")
    if isinstance(floor, dict) and "xz9e_one_stream" in floor:
        text += (f" (encodings {'+'.join(f.get('message_encodings', []))}; the raw VN-100 bytes alone compress to "
                 f"{floor['zstd3_1s_chunks']} MB/h in 1 s zstd chunks, {floor['xz9e_one_stream']} with xz -9e)")
    off = f.get("recording_off")
    if isinstance(off, dict) and "idle_pct" in off:
        text += f"; with recording off {off['idle_pct']} % idle, {off['mission_pct']} % in a mission"
    floor = f.get("grid_floor")
    if isinstance(floor, dict) and "pct" in floor:
        text += (f"; a process that only wakes on the {floor['grid_s'] * 1000:.0f} ms grid and reads {floor['ports']} "
                 f"ports takes {floor['pct']} % here ({floor['us_per_wake']} us a wake-up): the floor under the goal")
    mix = f.get("recorder_mix")
    if isinstance(mix, dict) and "ratio" in mix:
        text += (f"; recorder on that run's messages {mix['ratio']}x the bare mcap writer (goal <= "
                 f"{GOAL_RECORDER_RATIO}; {mix.get('ratio_one_core')}x with both on one core), "
                 f"{mix['publish_us_per_msg']} us per publish")
    return text


def _mb_per_hour_alone(path: Path, topics: set[str], span: float) -> dict[str, float]:
    """Each topic's MB per field hour if it were recorded alone, in the recorder's 1 s zstd chunks:
    where the size is (a high-rate topic of noisy floats barely compresses, whatever else is done)."""
    import struct

    import zstandard
    from mcap.reader import make_reader

    chunks: dict[str, list[bytes]] = {t: [] for t in topics}
    starts: dict[str, int] = {}
    sizes: Counter[str] = Counter()
    cctx = zstandard.ZstdCompressor(level=3)  # mcap's zstandard.compress default
    head = struct.Struct("<BQHIQQ")
    with open(path, "rb") as f:
        for _s, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            t = channel.topic
            if t not in chunks:
                continue
            chunks[t].append(head.pack(5, 22 + len(msg.data), channel.id, msg.sequence, msg.log_time,
                                       msg.publish_time) + msg.data)
            if msg.log_time - starts.setdefault(t, msg.log_time) >= 1_000_000_000:
                sizes[t] += len(cctx.compress(b"".join(chunks[t])))
                chunks[t], starts[t] = [], msg.log_time
    for t, rest in chunks.items():
        if rest:
            sizes[t] += len(cctx.compress(b"".join(rest)))
    return {t: round(sizes[t] / 1e6 / (span / 3600.0), 1) for t, _ in sizes.most_common()}


def _line(name: str, f: dict[str, Any]) -> str:
    if "error" in f:
        return f"{name}: FAILED {f['error']}"
    return (f"daemon on real drivers (IMU {RATES['imu_hz']:.0f} Hz, prism {RATES['prism_hz']:.0f} Hz, Roboteq "
            f"{RATES['roboteq_hz']:.0f} Hz, CAN 3 x {RATES['actuator_hz']:.0f} Hz, recording on): CPU idle "
            f"{f['idle_pct']} % of a core (goal <= {GOAL_IDLE_PCT}), in a mission {f['mission_pct']} % (goal <= "
            f"{GOAL_MISSION_PCT}); recording {f['mb_per_field_hour']} MB per field hour (goal <= {GOAL_MB_PER_H}), "
            f"{f.get('msg_per_s')} messages/s; load at start {f['loadavg_1m_at_start']:.2f}")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--idle", type=float, default=20.0)
    ap.add_argument("--mission", type=float, default=20.0)
    ap.add_argument("--telemetry", default=None)
    ap.add_argument("--keep", default=None)
    ap.add_argument("--mix", default=None, help="only the recorder on this recording's messages")
    a = ap.parse_args()
    if a.mix:
        print(json.dumps(bench_recorder_mix(Path(a.mix)), indent=1))
        sys.exit(0)
    res = bench_daemon(a.idle, a.mission, telemetry=a.telemetry, keep=Path(a.keep) if a.keep else None)
    print(_line("daemon_real_drivers", res), file=sys.stderr)
    print(json.dumps(res, indent=1, default=str))
