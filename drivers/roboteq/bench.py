"""Throughput benchmark for the Roboteq decoder.

Why: at 115200 bps the link carries at most ~11.5 kB/s, so the decoder must stay orders of magnitude
faster than that to leave the asyncio loop free; this gives a number to watch for regressions.
"""

from __future__ import annotations

import time

from drivers.roboteq.protocol import Decoder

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


if __name__ == "__main__":
    print(bench_decode())
