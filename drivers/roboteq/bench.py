"""Benchmarks for the Roboteq codec and link.

Why: at 115200 bps the link carries at most ~11.5 kB/s, so the decoder must stay orders of magnitude
faster than that to leave the asyncio loop free; and one telemetry round (10 queries) must fit well
inside the 50 ms period at 20 Hz. These give numbers to watch for regressions.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

from drivers.roboteq.backend import TELEMETRY_QUERIES
from drivers.roboteq.protocol import Ack, Decoder, Event, Reply, encode_query, encode_set_echo
from drivers.roboteq.transport import SerialLink

# A polled telemetry cycle with echo on (command echo, then reply) plus acks, as a driver would see it.
_CYCLE = (
    b"?A\rA=123:-45\r?BA\rBA=30:-12\r?V\rV=120:245:4980\r?C\rC=123456:-98765\r"
    b"?S\rS=1500:-1499\r?T\rT=35:40:41\r?FF\rFF=0\r?FS\rFS=1\r?FM\rFM=0:6\r"
    b"!G 1 500\r+\r!G 2 -500\r+\r"
)
_CHUNK = 64  # typical size of one serial read at this rate


def bench_decode(seconds: float = 1.0) -> dict[str, float]:
    """Feed the cycle in ``_CHUNK``-byte reads for about ``seconds``; return MB/s and lines/s decoded."""
    stream = _CYCLE * 64
    chunks = [stream[i : i + _CHUNK] for i in range(0, len(stream), _CHUNK)]
    decoder = Decoder()
    nbytes = nlines = 0
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        for chunk in chunks:
            nlines += len(decoder.feed(chunk))
        nbytes += len(stream)
        now = time.perf_counter()
        if now >= deadline:
            break
    elapsed = now - start
    return {"mb_per_s": nbytes / elapsed / 1e6, "lines_per_s": nlines / elapsed}


def _percentile(sorted_s: list[float], q: float) -> float:
    return sorted_s[max(0, math.ceil(q * len(sorted_s)) - 1)]


def bench_round_trip(n: int = 200) -> dict[str, float]:
    """Query -> reply round trip (``?C 1`` -> ``C=...``) over a pty to the protocol simulator, in ms.

    Real time on a normal asyncio loop (a benchmark, not a test). Also times ``n // 10`` full
    telemetry rounds (all ten queries in one write, until the last reply). The simulator is found
    through the registry, so ``drivers`` still imports nothing from ``sim_backends``.
    """
    return asyncio.run(_round_trip(n))


async def _round_trip(n: int) -> dict[str, float]:
    from hal.clock import Clock
    from hal.config import RobotGeometry, SimConfig
    from hal.interfaces import DeviceContext
    from hal.registry import simulator_class

    ctx = DeviceContext(Clock(), lambda _msg: None, RobotGeometry(), SimConfig())
    sim = simulator_class("roboteq")("slide", ctx)
    endpoint = await sim.start()
    link = await SerialLink.open(endpoint["port"], endpoint["baud"])
    decoder = Decoder()
    pending: list[Event] = []

    async def ask(data: bytes, done: Callable[[Event], bool]) -> float:
        t0 = time.perf_counter()
        link.write(data)
        while True:
            while pending:
                if done(pending.pop(0)):
                    return time.perf_counter() - t0
            async with asyncio.timeout(2.0):
                pending.extend(decoder.feed(await link.read()))

    try:
        await ask(encode_set_echo(False), lambda e: isinstance(e, Ack))
        query = encode_query("C", 1)
        singles = sorted([await ask(query, lambda e: isinstance(e, Reply) and e.name == "C") for _ in range(n)])
        batch = b"".join(encode_query(q, 1 if per_ch else None) for q, per_ch in TELEMETRY_QUERIES)
        last = TELEMETRY_QUERIES[-1][0]
        rounds = sorted([await ask(batch, lambda e: isinstance(e, Reply) and e.name == last)
                         for _ in range(max(1, n // 10))])
    finally:
        await link.close()
        await sim.close()
    ms = 1000.0
    return {
        "n": n,
        "p50_ms": round(_percentile(singles, 0.50) * ms, 4),
        "p99_ms": round(_percentile(singles, 0.99) * ms, 4),
        "max_ms": round(singles[-1] * ms, 4),
        "round_p50_ms": round(_percentile(rounds, 0.50) * ms, 4),
        "round_p99_ms": round(_percentile(rounds, 0.99) * ms, 4),
    }


if __name__ == "__main__":
    print(bench_decode())
    print(bench_round_trip())
