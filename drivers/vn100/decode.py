"""``idrive decode vn100 FILE``: a VN-100 byte capture to one dict per message.

Runs the same :class:`~drivers.vn100.stream.Decoder` as the driver, so a capture (or the rx
``RawFrame`` bytes of a recording, concatenated) decodes exactly as the daemon saw it.  Binary
packets also carry ``"hal"``: the sample the driver would publish with ``yaw_offset_deg = 0``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from .binary import BinaryPacket
from .convert import attitude_to_hal, body_to_hal
from .sentences import AsciiSentence, RegisterReply, VnError, Ymr
from .stream import Decoder, Event, Rejected

CHUNK = 1 << 16


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, bytes | bytearray):
        return v.hex()
    return v


def event_dict(ev: Event) -> dict[str, Any]:
    """One decoder event as a JSON-friendly dict."""
    if isinstance(ev, Rejected):
        return {"error": ev.reason, "raw": ev.raw.hex()}
    if isinstance(ev, BinaryPacket):
        out: dict[str, Any] = {"type": "binary", "groups": f"0x{ev.groups:02X}",
                               "fields": {k: _plain(v) for k, v in ev.fields.items()}}
        if ev.ypr is not None:
            yaw, pitch, roll = attitude_to_hal(*ev.ypr[:3])
            hal: dict[str, Any] = {"yaw_deg": yaw, "pitch_deg": pitch, "roll_deg": roll}
            if ev.angular_rate is not None:
                hal["rate"] = list(body_to_hal(ev.angular_rate))
            if ev.accel is not None:
                hal["accel"] = list(body_to_hal(ev.accel))
            out["hal"] = hal
        return out
    if isinstance(ev, RegisterReply):
        return {"type": "register", "register": ev.register, "write": ev.write, "values": list(ev.values)}
    if isinstance(ev, VnError):
        return {"type": "vnerr", "code": ev.code, "name": ev.name}
    if isinstance(ev, Ymr):
        return {"type": "ymr", "yaw": ev.yaw, "pitch": ev.pitch, "roll": ev.roll, "mag": list(ev.mag),
                "accel": list(ev.accel), "gyro": list(ev.gyro)}
    assert isinstance(ev, AsciiSentence)
    return {"type": "ascii", "name": ev.name, "fields": list(ev.fields)}


def decode_capture(data: bytes) -> Iterator[dict[str, Any]]:
    """Every frame in ``data``, in order; a trailing partial frame is reported as an error."""
    dec = Decoder()
    for i in range(0, len(data), CHUNK):
        for ev in dec.feed(data[i:i + CHUNK]):
            yield event_dict(ev)
    if dec.buffered:
        yield {"error": f"truncated frame at end of capture ({dec.buffered} bytes)",
               "raw": data[len(data) - dec.buffered:].hex()}
