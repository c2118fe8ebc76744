"""Micro-benchmark of the J1939 :class:`~drivers.la25.j1939_profile.Decoder` (no I/O, no printing at import)."""

from __future__ import annotations

import time

from . import j1939
from .j1939_profile import Decoder


def _frames() -> list[tuple[int, bytes, bool]]:
    name = j1939.J1939Name(identity_number=0x1234, manufacturer_code=0x7FF, function=0x80)
    return [
        (j1939.proprietary_b_id(0x20), bytes([0x5C, 0x10, 0x19, 0x08, 0x00, 0xFF, 0xFF, 0xFF]), False),
        (j1939.proprietary_b_id(0x21), bytes([0x08, 0x07, 0x00, 0x02, 0x00, 0xFF, 0xFF, 0xFF]), False),
        (*j1939.address_claim_frame(0x20, name), False),
        (*j1939.request_address_claim_frame(), False),
        (j1939.proprietary_a_id(0x20, 0xF9), bytes(8), False),  # our own command echo: ignored
        (j1939.proprietary_b_id(0x55), bytes(8), False),  # unknown source
        (0x40, bytes(8), True),  # bus-off error frame
    ]


def bench_decode(seconds: float = 1.0) -> dict[str, float]:
    """Decode a representative frame mix for about ``seconds``; returns frames/s and totals."""
    decoder = Decoder(own_address=0xF9, devices={0x20: "spike_left", 0x21: "spike_right"})
    frames = _frames()
    decode = decoder.decode
    count = 0
    start = time.perf_counter()
    deadline = start + max(0.0, seconds)
    while True:
        for arbitration_id, data, is_error in frames:
            decode(arbitration_id, data, is_error)
        count += len(frames)
        now = time.perf_counter()
        if now >= deadline:
            break
    elapsed = now - start
    rate = count / elapsed if elapsed > 0 else float("inf")
    return {"frames_per_s": rate, "frames": float(count), "seconds": elapsed}
