"""``idrive decode nmea|gsof FILE``: a Trimble byte capture to one dict per message.

Runs the same sans-IO codecs as the driver over the whole capture, so what the tool prints is
what the daemon saw. Each message is a dict with a ``type`` key, its *kind* (``GGA``,
``PTNL,PJK``, ``position_time``, ``sigma``, ``unknown_record``...), always a name, never a number:
a GSOF record's number is ``record_type`` (an unknown record's too), a Trimcomm packet's
``packet_type``. Then the event's fields (dates as ISO strings, bytes as hex). Each rejected
sentence/frame is ``{"error": reason, "raw": hex}``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from collections.abc import Iterator
from typing import Any

from .errors import Rejected
from .gsof import (
    LOCAL_ZONE_NORTH_FIRST_DEFAULT,
    Attitude,
    CurrentTime,
    Dop,
    Ecef,
    GsofDecoder,
    LatLonHeight,
    LocalZone,
    PositionTime,
    Sigma,
    TransmissionEnd,
    TrimcommPacket,
    UnknownRecord,
    Velocity,
)
from .nmea import Gga, Gst, NmeaDecoder, Pjk, Sentence

__all__ = ["decode_gsof_capture", "decode_nmea_capture", "event_dict"]

_CHUNK = 65536  # feed in pieces, as a port would deliver them (and to bound the decoder's buffer)

_GSOF_TYPES: dict[type, str] = {
    PositionTime: "position_time",
    LatLonHeight: "llh",
    Ecef: "ecef",
    LocalZone: "local_zone",
    Velocity: "velocity",
    Dop: "dop",
    Sigma: "sigma",
    CurrentTime: "current_time",
    Attitude: "attitude",
    UnknownRecord: "unknown_record",
    TransmissionEnd: "transmission_end",
    TrimcommPacket: "trimcomm_packet",
}
# The GSOF record number of each record kind (an unknown record carries its own).
_RECORD_NUMBERS: dict[type, int] = {PositionTime: 1, LatLonHeight: 2, Ecef: 3, LocalZone: 5, Velocity: 8, Dop: 9,
                                    Sigma: 12, CurrentTime: 16, Attitude: 27}


def _plain(v: Any) -> Any:
    if isinstance(v, bytes | bytearray):
        return bytes(v).hex()
    if isinstance(v, _dt.date):
        return v.isoformat()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def event_dict(ev: object) -> dict[str, Any]:
    """One codec event as a JSON-ready dict (``type`` first)."""
    if isinstance(ev, Rejected):
        return {"error": ev.reason, "raw": ev.raw.hex()}
    if isinstance(ev, Gga):
        kind = "GGA"
    elif isinstance(ev, Gst):
        kind = "GST"
    elif isinstance(ev, Pjk):
        kind = "PTNL,PJK"
    elif isinstance(ev, Sentence):
        kind = f"{ev.talker},{ev.name}" if ev.talker.startswith("P") else f"{ev.talker}{ev.name}"
    else:
        kind = _GSOF_TYPES.get(type(ev), _snake(type(ev).__name__))
    assert dataclasses.is_dataclass(ev) and not isinstance(ev, type)
    fields = {f.name: getattr(ev, f.name) for f in dataclasses.fields(ev)}
    out: dict[str, Any] = {"type": kind}
    if isinstance(ev, UnknownRecord):
        out["record_type"] = fields.pop("type")  # the number goes beside the kind, never over it
    elif type(ev) in _RECORD_NUMBERS:
        out["record_type"] = _RECORD_NUMBERS[type(ev)]
    if isinstance(ev, Pjk) and not ev.unreadable:
        del fields["unreadable"]  # said only when a field could not be read
    out.update((k, _plain(v)) for k, v in fields.items())
    if isinstance(ev, CurrentTime):
        out.update(time_valid=ev.time_valid, utc_offset_valid=ev.utc_offset_valid)
    return out


def _snake(name: str) -> str:
    return "".join(f"_{c.lower()}" if c.isupper() and i else c.lower() for i, c in enumerate(name))


def decode_nmea_capture(data: bytes) -> Iterator[dict[str, Any]]:
    """NMEA 0183 capture (GGA, GST, PTNL,PJK and any other sentence) → dicts."""
    dec = NmeaDecoder()
    for i in range(0, len(data), _CHUNK):
        for ev in dec.feed(data[i : i + _CHUNK]):
            yield event_dict(ev)
    for ev in dec.feed(b"\r\n"):  # a last sentence without its terminator
        yield event_dict(ev)


def decode_gsof_capture(data: bytes, local_zone_north_first: bool = LOCAL_ZONE_NORTH_FIRST_DEFAULT
                        ) -> Iterator[dict[str, Any]]:
    """Trimcomm/GSOF capture → one dict per record, per transmission end and per rejected frame."""
    dec = GsofDecoder(local_zone_north_first)
    for i in range(0, len(data), _CHUNK):
        for ev in dec.feed(data[i : i + _CHUNK]):
            yield event_dict(ev)
