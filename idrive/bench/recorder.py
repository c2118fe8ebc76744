"""Recorder figures for ``idrive bench`` (printed, never asserted).

- ``bench_throughput``: the recorder (listener + queue + writer thread) against the bare mcap
  ``Writer`` fed the same messages, serialized the same way, in the same run; the ratio is the
  recorder's overhead (aim ≤ 1.5×).
- ``bench_mb_per_hour``: a simulated mission recorded to a temporary file, at the simulator's
  default rates and at full sensor rates; MB per simulated field hour (aim ≤ 20 MB at full rates).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from hal.messages import ImuSample, SlideTelemetry
from idrive.bench.rectime import compare


def _messages(n: int) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for i in range(n):
        t = i * 0.02
        if i % 5 == 0:
            out.append(("/slide/telemetry", SlideTelemetry(t, "slide", i, 0.5 + i * 1e-5, 0.04, 2.1 + (i % 13) * 0.01,
                                                           2.3, 24.9, command=0.8)))
        else:
            out.append(("/imu/imu", ImuSample(t, "imu", 10.0 + i * 1e-4, 0.3, -0.2, rate_z=0.001 * (i % 7))))
    return out


def bench_throughput(n: int = 100_000, encoding: str = "protobuf") -> dict[str, Any]:
    msgs = _messages(n)
    with tempfile.TemporaryDirectory() as d:
        res = compare(msgs, Path(d), encoding)  # the baseline: the same encoders, written on one thread
    return {"messages": n, "encoding": encoding, **res, "aim_ratio": 1.5}


def bench_mb_per_hour(mission: str = "demo", encoding: str | None = None) -> dict[str, Any]:
    """MB per simulated field hour of the demo mission: at the simulator's default rates (the
    headline, comparable with earlier figures) and at full sensor rates (IMU 400 Hz, prism 20 Hz:
    the aim), as recorded (chunk indexes, no message indexes), and with message indexes beside.
    ``encoding``: ``[recorder] encoding`` (default: the config's, protobuf)."""
    from idrive.bench.figures import FULL_RATES
    from idrive.bench.simulate import simulate
    from idrive.config import ROOT, load_config
    from idrive.control.mission import load_mission
    from idrive.review.logs import info

    out: dict[str, Any] = {"mission": mission, "aim_mb_per_hour": 20}
    enc = {"recorder.encoding": encoding} if encoding else {}
    with tempfile.TemporaryDirectory() as d:
        for label, overrides in (("", {}), ("_full_rates", FULL_RATES)):
            cfg = load_config(None, {**overrides, **enc})
            out["encoding"] = cfg.recorder.encoding
            m = load_mission(ROOT / "configs" / "missions" / f"{mission}.toml", cfg.robot.stroke_m)
            path = Path(d) / f"run{label}.mcap"
            result = simulate(cfg, m, log_path=str(path))  # on virtual time the recorder never drops
            hours = result["duration_s"] / 3600.0
            rec = info(path)
            n = rec["messages"]
            out[f"mb_per_field_hour{label}"] = round(path.stat().st_size / 1e6 / hours, 1)
            out[f"messages{label}"] = n
            out[f"msg_per_s{label}"] = round(n / result["duration_s"], 1)
            out[f"dropped{label}"] = rec["dropped"]
            out[f"rates_hz{label}"] = {"imu": cfg.sim.imu_rate_hz, "slide": cfg.sim.slide_rate_hz,
                                       "actuators": cfg.sim.actuator_rate_hz, "prism": cfg.sim.prism_rate_hz}
            if label:  # the uplink's copy of the full-rate run (`idrive log slim`), per simulated field hour
                from idrive.bench.recsize import slim_mb_per_hour

                slimmed = slim_mb_per_hour(path)
                out["slim_mb_per_field_hour_full_rates"] = slimmed["slim_mb_per_field_hour"]
                out["slim_full_rates"] = slimmed
            if not label:
                out["simulated_s"] = result["duration_s"]
                indexed = Path(d) / "indexed.mcap"  # the same messages with message indexes
                copy_recording(path, indexed, message_index=True)
                out["mb_per_field_hour_with_message_index"] = round(indexed.stat().st_size / 1e6 / hours, 1)
    return out


def copy_recording(src: Path, dst: Path, message_index: bool = False) -> None:
    """Copy a recording's messages, with or without message indexes (the size they cost)."""
    from mcap.reader import make_reader
    from mcap.writer import IndexType

    with open(src, "rb") as f, open(dst, "wb") as out:
        r = make_reader(f)
        w = Writer(out, compression=CompressionType.ZSTD,
                   index_types=IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE)
        w.start()
        ids: dict[int, int] = {}
        sids: dict[int, int] = {}
        for schema, channel, msg in r.iter_messages(log_time_order=False):
            cid = ids.get(channel.id)
            if cid is None:
                sid = 0
                if schema is not None:
                    sid = sids.get(schema.id) or sids.setdefault(
                        schema.id, w.register_schema(schema.name, schema.encoding, schema.data))
                cid = ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid,
                                                           dict(channel.metadata))
            w.add_message(cid, msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
