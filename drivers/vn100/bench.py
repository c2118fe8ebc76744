"""Decode-throughput benchmark for the VN-100 codec.

Why: the daemon decodes IMU traffic on the asyncio loop, so the codec must cost a tiny fraction
of a core at the fastest line rate (921600 baud = 92160 B/s).  ``bench_decode`` reports
throughput as a multiple of that line rate.
"""

from __future__ import annotations

import math
import time

from .binary import encode_binary_packet
from .stream import Decoder

LINE_RATE_921600 = 921600 / 10  # bytes/s at 10 bits per byte


def _stream(n_packets: int = 2000) -> bytes:
    """Realistic output: TimeStartup + YawPitchRoll + AngularRate + Accel at 800 Hz."""
    out = []
    for i in range(n_packets):
        t = i / 800.0
        out.append(encode_binary_packet({
            "common.TimeStartup": 1_000_000_000 + i * 1_250_000,
            "common.YawPitchRoll": (180.0 * math.sin(t), 10.0 * math.cos(t), 5.0 * math.sin(2 * t)),
            "common.AngularRate": (0.01 * i % 1.0, -0.02, 0.5 * math.cos(t)),
            "common.Accel": (0.1 * math.sin(t), 0.2, -9.81),
        }))
    return b"".join(out)


def bench_decode(seconds: float = 1.0, chunk: int = 4096) -> dict[str, float]:
    """Feed the stream in ``chunk``-byte pieces for ~``seconds``; return MB/s and line multiple."""
    data = _stream()
    chunks = [data[i:i + chunk] for i in range(0, len(data), chunk)]
    dec = Decoder()
    total = 0
    packets = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for c in chunks:
            packets += len(dec.feed(c))
        total += len(data)
        now = time.perf_counter()
        if now >= deadline:
            break
    rate = total / (now - t0)
    return {
        "mb_per_s": rate / 1e6,
        "line_rate_multiple_921600": rate / LINE_RATE_921600,
        "packets_per_s": packets / (now - t0),
        "packet_bytes": float(len(data) // 2000),
    }
