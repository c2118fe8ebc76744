"""Throughput micro-benchmarks for the Trimble codecs (run by hand, not in CI).

``python -m drivers.trimble.bench`` prints both results.  ``pynmea2`` and
``pynmeagps`` are measured only if importable; they are *not* dependencies.

Fairness: our decoder verifies the checksum and converts every GGA field to
numbers.  ``pynmea2.parse`` is lazy (fields are converted on attribute access),
so its headline figure (``pynmea2``) parses *and* reads the same fields
(time, lat, lon, quality, sats, HDOP, altitude); ``pynmea2_lazy`` is the bare
``parse`` call, reported for completeness.  ``pynmeagps`` converts eagerly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from .gsof import (
    Dop,
    GsofDecoder,
    LatLonHeight,
    PositionTime,
    Sigma,
    Velocity,
    encode_genout,
    encode_record,
)
from .nmea import NmeaDecoder, encode_sentence

__all__ = ["bench_gga", "bench_gsof", "gga_sentences"]


def gga_sentences(count: int = 64) -> list[bytes]:
    """Distinct, realistic Trimble GGA sentences (CRLF terminated) for benchmarking."""
    out = []
    for k in range(count):
        body = (
            f"GPGGA,1728{k % 60:02d}.0,3723.{46587704 + k * 1117:08d},N,12202.{26957864 + k * 733:08d},W,"
            f"4,{6 + k % 8},1.{k % 10},{18.893 + k / 1000:.3f},M,-25.669,M,2.0,0031"
        )
        out.append(encode_sentence(body))
    return out


def _rate(fn: Callable[[bytes], Any], items: list[bytes], seconds: float, slices: int = 5) -> float:
    """Best items/s of ``fn`` over ``slices`` slices of ``seconds / slices`` each.

    Best-of-N (as ``timeit`` recommends) because the machine is shared: the
    minimum time is the one least disturbed by other processes.
    """
    best = 0.0
    for _ in range(slices):
        done = 0
        start = time.perf_counter()
        deadline = start + seconds / slices
        while True:
            for it in items:
                fn(it)
            done += len(items)
            now = time.perf_counter()
            if now >= deadline:
                break
        best = max(best, done / (now - start))
    return best


def bench_gga(seconds: float = 1.0) -> dict[str, float]:
    """GGA sentences/s for ours and, when importable, pynmea2 / pynmeagps; ``ratio`` = ours / best other."""
    sentences = gga_sentences()
    dec = NmeaDecoder()
    probe = dec.feed(sentences[0])
    if len(probe) != 1 or type(probe[0]).__name__ != "Gga":
        raise RuntimeError(f"bench sentence did not decode: {probe!r}")
    result: dict[str, float] = {"ours": _rate(dec.feed, sentences, seconds)}
    others: list[float] = []
    try:
        import pynmea2
    except ImportError:
        pass
    else:
        texts = [s.decode().strip() for s in sentences]

        def p2(s: str) -> object:
            m = pynmea2.parse(s, check=True)
            return (m.timestamp, m.latitude, m.longitude, m.gps_qual, m.num_sats,
                    m.horizontal_dil, m.altitude)

        result["pynmea2"] = _rate(p2, texts, seconds)  # type: ignore[arg-type]
        result["pynmea2_lazy"] = _rate(lambda s: pynmea2.parse(s, check=True), texts, seconds)  # type: ignore[arg-type]
        others.append(result["pynmea2"])
    try:
        from pynmeagps import NMEAReader
    except ImportError:
        pass
    else:
        result["pynmeagps"] = _rate(NMEAReader.parse, sentences, seconds)
        others.append(result["pynmeagps"])
    if others:
        result["ratio"] = result["ours"] / max(others)
        if "pynmea2_lazy" in result:
            result["ratio_vs_pynmea2_lazy"] = result["ours"] / result["pynmea2_lazy"]
    return result


def _gsof_stream(epochs: int = 200) -> bytes:
    """A byte stream of ``epochs`` transmissions (types 1, 2, 8, 9, 12; small pages force multi-page)."""
    out = bytearray()
    for k in range(epochs):
        recs = [
            encode_record(PositionTime(123456000 + 100 * k, 2200, 12, 0x7F, 0x05, 3)),
            encode_record(LatLonHeight(math.radians(52 + k * 1e-7), math.radians(-1.5), 100.25)),
            encode_record(Velocity(5, 1.25, 0.5, 0.01)),
            encode_record(Dop(1.5, 0.9, 1.2, 0.8)),
            encode_record(Sigma(0.01, 0.02, 0.02, 0.0, 0.03, 0.025, 0.015, 12.0, 1.0, 1)),
        ]
        for pkt in encode_genout(recs, k & 0xFF, max_page_bytes=100 if k % 2 else 248):
            out += pkt
    return bytes(out)


def bench_gsof(seconds: float = 1.0) -> dict[str, float]:
    """Decoder throughput in MB/s on a realistic stream fed in 4 KiB chunks."""
    stream = _gsof_stream()
    chunks = [stream[k : k + 4096] for k in range(0, len(stream), 4096)]
    dec = GsofDecoder()
    total = 0
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        for c in chunks:
            dec.feed(c)
        total += len(stream)
        now = time.perf_counter()
        if now >= deadline:
            return {"mb_per_s": total / (now - start) / 1e6}


if __name__ == "__main__":
    print(bench_gga())
    print(bench_gsof())
