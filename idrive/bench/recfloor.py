"""How far a recording's size can go down: the raw bytes of one device alone, compressed as hard as can be.

A recording at full rates on real drivers holds the VN-100's packets as read (``/imu/raw``), 50 bytes of
float32 noise at 200 Hz, 36 MB per field hour before compression. Whatever the message encoding, the
file cannot be smaller than those bytes compressed: this is that floor, for zstd at the recorder's
chunking and as one stream at level 19, and for xz (-9e) as a bound, in MB per field hour over the
recording's span. Printed by ``idrive bench`` beside the recording's size, to tell what an encoding
can still win from what the noise itself costs.
"""

from __future__ import annotations

import lzma
from pathlib import Path
from typing import Any

from hal.messages import RawFrame


def raw_floor(path: Path, topic: str = "/imu/raw", chunk_s: float = 1.0) -> dict[str, Any]:
    import zstandard

    from idrive.review.logs import read_messages

    _rec, messages = read_messages(path, {topic})
    frames = [(t, m.data) for tp, t, m in messages if isinstance(m, RawFrame) and m.direction == "rx"]
    if len(frames) < 2:
        return {"topic": topic, "error": "no received raw frames"}
    span_h = (frames[-1][0] - frames[0][0]) / 3600.0
    stream = b"".join(d for _t, d in frames)
    chunks: list[bytes] = []
    start, cur = frames[0][0], bytearray()
    for t, d in frames:
        if t - start >= chunk_s:
            chunks.append(bytes(cur))
            start, cur = t, bytearray()
        cur += d
    chunks.append(bytes(cur))

    def mb(n: int) -> float:
        return round(n / 1e6 / span_h, 1)

    z3, z19 = zstandard.ZstdCompressor(level=3), zstandard.ZstdCompressor(level=19)
    return {"topic": topic, "raw_mb_per_field_hour": mb(len(stream)),
            f"zstd3_{chunk_s:g}s_chunks": mb(sum(len(z3.compress(c)) for c in chunks)),
            f"zstd19_{chunk_s:g}s_chunks": mb(sum(len(z19.compress(c)) for c in chunks)),
            "zstd19_one_stream": mb(len(z19.compress(stream))),
            "xz9e_one_stream": mb(len(lzma.compress(stream, preset=9 | lzma.PRESET_EXTREME)))}
