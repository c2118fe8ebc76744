"""Sans-IO Trimcomm framing + GSOF (GENOUT 0x40) decoder and encoder.

Bytes in, typed events out; no I/O, no asyncio (h11 style), so TCP/UDP/serial
transports and the simulators all share it and hypothesis can fuzz it.

Wire format (protocols.md §3.2–3.4, all multi-byte numbers big-endian)::

    STX 0x02 | STATUS | TYPE | LENGTH | DATA[LENGTH] | CHECKSUM | ETX 0x03
    CHECKSUM = (STATUS + TYPE + LENGTH + sum(DATA)) mod 256

A GENOUT packet's DATA starts with transmission number, page index and max page
index, followed by records ``type | length | body``.  A record may straddle two
pages, so the record bytes of pages 0..N of one transmission are concatenated
and only then walked — the single-page shortcut of some open-source parsers is
the pitfall protocols.md warns about.

Rules the decoder enforces, and why:

* resync on STX and verify checksum *and* ETX before a byte of the frame is used
  (one lost byte must not desynchronise forever, nor a corrupt frame steer);
* pages of different transmission numbers are never mixed. A new page 0 discards
  (and reports) an incomplete transmission: the receiver has moved on and the
  missing page will not come. A stray page of another transmission (its page 0
  was lost, or it is a late duplicate) is rejected alone and does not discard the
  epoch in progress, nor does a repeated page of the transmission in progress;
  a skipped page does, since the epoch can no longer complete;
* counts are unsigned where Trimble defines them so (type 12's number of epochs
  is a count, "Short count": 40000 is 40000, not -25536);
* unknown records are skipped by their length (:class:`UnknownRecord`), a record
  that overruns the reassembled buffer is :class:`Rejected` and ends the walk;
* nothing raises on input; only encoders raise :class:`TrimbleError`.

The type-5 local zone record's north/east order is UNCONFIRMED (the Trimble page
contradicts itself); it is a constructor setting, default north first.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .errors import Rejected, TrimbleError

__all__ = [
    "ETX",
    "GENOUT",
    "LOCAL_ZONE_NORTH_FIRST_DEFAULT",
    "STX",
    "Attitude",
    "CurrentTime",
    "Dop",
    "Ecef",
    "Event",
    "GsofDecoder",
    "GsofRecord",
    "LatLonHeight",
    "LocalZone",
    "PositionTime",
    "Rejected",
    "Sigma",
    "TransmissionEnd",
    "TrimcommPacket",
    "UnknownRecord",
    "Velocity",
    "encode_frame",
    "encode_genout",
    "encode_record",
]

STX = 0x02
ETX = 0x03
GENOUT = 0x40
MAX_DATA = 0xFA
"""Largest GENOUT LENGTH (protocols.md §3.2: 0x00–0xFA)."""

LOCAL_ZONE_NORTH_FIRST_DEFAULT = True
"""UNCONFIRMED: type-5 coordinate order; north first matches the overview's "north, east, height"."""

_T1 = struct.Struct(">IHBBBB")
_3D = struct.Struct(">3d")
_T5 = struct.Struct(">8s8s3d")
_T8 = struct.Struct(">B3f")
_T8L = struct.Struct(">B4f")
_4F = struct.Struct(">4f")
_T12 = struct.Struct(">9fH")  # number of epochs: a count, unsigned
_T16 = struct.Struct(">IHhB")  # GPS ms of week, GPS week, GPS-UTC offset s (signed), flags
_T27 = struct.Struct(">IBBBB4dH")
_7F = struct.Struct(">7f")


@dataclass(frozen=True, slots=True)
class PositionTime:
    """Type 1: GPS time of the position, SV count and position flags (bit meanings in protocols.md §3.4)."""

    gps_ms: int
    gps_week: int
    num_svs: int
    flags1: int
    flags2: int
    init_counter: int


@dataclass(frozen=True, slots=True)
class LatLonHeight:
    """Type 2: WGS-84 latitude/longitude in radians, ellipsoidal height in metres."""

    lat_rad: float
    lon_rad: float
    height_m: float

    @property
    def lat_deg(self) -> float:
        """Latitude in degrees (full-precision π, unlike a known gsofParser copy)."""
        return math.degrees(self.lat_rad)

    @property
    def lon_deg(self) -> float:
        """Longitude in degrees."""
        return math.degrees(self.lon_rad)


@dataclass(frozen=True, slots=True)
class Ecef:
    """Type 3: ECEF position, metres."""

    x_m: float
    y_m: float
    z_m: float


@dataclass(frozen=True, slots=True)
class LocalZone:
    """Type 5: local zone (grid) position — the GSOF path for a total-station/grid position.

    The order of the two coordinates on the wire is UNCONFIRMED; see
    :class:`GsofDecoder`'s ``local_zone_north_first``.
    """

    datum_id: str
    zone_id: str
    north_m: float
    east_m: float
    height_m: float


@dataclass(frozen=True, slots=True)
class Velocity:
    """Type 8: flags (bit0 valid, bit1 from positions, bit2 heading valid), speed m/s, heading rad."""

    flags: int
    horizontal_speed_mps: float
    heading_rad: float
    vertical_mps: float
    local_heading_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Dop:
    """Type 9: dilutions of precision."""

    pdop: float
    hdop: float
    vdop: float
    tdop: float


@dataclass(frozen=True, slots=True)
class Sigma:
    """Type 12: position sigmas (m), error ellipse and its orientation (deg from true north)."""

    position_rms: float
    sigma_east_m: float
    sigma_north_m: float
    cov_east_north: float
    sigma_up_m: float
    semi_major_m: float
    semi_minor_m: float
    orientation_deg: float
    unit_variance: float
    num_epochs: int


@dataclass(frozen=True, slots=True)
class CurrentTime:
    """Type 16: the receiver's current time (when the packet was sent), and the GPS-to-UTC offset.

    Flags (Trimble "Current Time flags"): bit 0 time information valid, bit 1 UTC offset valid.
    """

    gps_ms: int
    gps_week: int
    utc_offset_s: int
    flags: int

    @property
    def time_valid(self) -> bool:
        return bool(self.flags & 0x01)

    @property
    def utc_offset_valid(self) -> bool:
        return bool(self.flags & 0x02)


@dataclass(frozen=True, slots=True)
class Attitude:
    """Type 27: dual-antenna attitude (rad), range (m), PDOP; ``variances`` when the record is extended.

    ``variances`` = pitch, yaw, roll variance, pitch-yaw, pitch-roll, yaw-roll
    covariance (rad²), range variance (m²).
    """

    gps_ms: int
    flags: int
    num_svs: int
    calc_mode: int
    pitch_rad: float
    yaw_rad: float
    roll_rad: float
    range_m: float
    pdop: float
    variances: tuple[float, float, float, float, float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class UnknownRecord:
    """A record type this decoder does not interpret; skipped by its length."""

    type: int
    length: int


@dataclass(frozen=True, slots=True)
class TransmissionEnd:
    """Emitted after the records of one complete transmission (one epoch), so callers can batch them."""

    transmission: int
    status: int
    pages: int


@dataclass(frozen=True, slots=True)
class TrimcommPacket:
    """A valid Trimcomm frame that is not GENOUT, passed through undecoded."""

    status: int
    packet_type: int
    data: bytes


GsofRecord = PositionTime | LatLonHeight | Ecef | LocalZone | Velocity | Dop | Sigma | CurrentTime | Attitude
Event = GsofRecord | UnknownRecord | TransmissionEnd | TrimcommPacket | Rejected


def _ident(b: bytes) -> str:
    return b.rstrip(b"\x00 ").decode("ascii", errors="replace")


def _t1(b: bytes) -> PositionTime:
    return PositionTime(*_T1.unpack_from(b))


def _t2(b: bytes) -> LatLonHeight:
    return LatLonHeight(*_3D.unpack_from(b))


def _t3(b: bytes) -> Ecef:
    return Ecef(*_3D.unpack_from(b))


def _t8(b: bytes) -> Velocity:
    if len(b) >= _T8L.size:
        return Velocity(*_T8L.unpack_from(b))
    return Velocity(*_T8.unpack_from(b))


def _t9(b: bytes) -> Dop:
    return Dop(*_4F.unpack_from(b))


def _t12(b: bytes) -> Sigma:
    return Sigma(*_T12.unpack_from(b))


def _t16(b: bytes) -> CurrentTime:
    return CurrentTime(*_T16.unpack_from(b))


def _t27(b: bytes) -> Attitude:
    ms, flags, svs, mode, _res, pitch, yaw, roll, rng, pdop = _T27.unpack_from(b)
    var = _7F.unpack_from(b, _T27.size) if len(b) >= _T27.size + _7F.size else None
    return Attitude(ms, flags, svs, mode, pitch, yaw, roll, rng, pdop / 10.0, var)


class GsofDecoder:
    """Incremental Trimcomm/GSOF decoder: call :meth:`feed` with whatever bytes arrived.

    ``local_zone_north_first`` selects the type-5 coordinate order (UNCONFIRMED on
    hardware, hence a setting).  ``discarded_bytes`` counts bytes skipped while
    hunting for STX; every candidate frame that fails checksum/ETX is reported.
    """

    def __init__(self, local_zone_north_first: bool = LOCAL_ZONE_NORTH_FIRST_DEFAULT) -> None:
        self.local_zone_north_first = local_zone_north_first
        self.discarded_bytes = 0
        self._buf = bytearray()
        self._tx: int | None = None
        self._next_page = 0
        self._max_page = 0
        self._pages = bytearray()
        self._parsers: dict[int, tuple[int, Callable[[bytes], GsofRecord]]] = {
            1: (_T1.size, _t1),
            2: (_3D.size, _t2),
            3: (_3D.size, _t3),
            5: (_T5.size, self._t5),
            8: (_T8.size, _t8),
            9: (_4F.size, _t9),
            12: (_T12.size, _t12),
            16: (_T16.size, _t16),
            27: (_T27.size, _t27),
        }

    def _t5(self, b: bytes) -> LocalZone:
        datum, zone, a, c, h = _T5.unpack_from(b)
        north, east = (a, c) if self.local_zone_north_first else (c, a)
        return LocalZone(_ident(datum), _ident(zone), north, east, h)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Consume ``data``; return events for every frame it completed (at most 260 bytes stay buffered)."""
        events: list[Event] = []
        buf = self._buf
        buf += data
        n = len(buf)
        i = 0
        while True:
            s = buf.find(STX, i)
            if s < 0:
                self.discarded_bytes += n - i
                i = n
                break
            self.discarded_bytes += s - i
            if n - s < 4:
                i = s
                break
            end = s + 6 + buf[s + 3]
            if end > n:
                i = s
                break
            frame = bytes(buf[s:end])
            if frame[-1] != ETX:
                events.append(Rejected("Trimcomm frame without ETX", frame))
                i = s + 1
                continue
            if sum(frame[1:-2]) & 0xFF != frame[-2]:
                events.append(Rejected("Trimcomm checksum mismatch", frame))
                i = s + 1
                continue
            self._frame(frame, events)
            i = end
        del buf[:i]
        return events

    def _reset(self, events: list[Event], why: str) -> None:
        if self._tx is not None:
            reason = f"incomplete transmission {self._tx} discarded: {why}"
            events.append(Rejected(reason, bytes(self._pages)))
        self._tx = None
        self._pages = bytearray()

    def _frame(self, frame: bytes, events: list[Event]) -> None:
        status, ptype, length = frame[1], frame[2], frame[3]
        if ptype != GENOUT:
            events.append(TrimcommPacket(status, ptype, frame[4:-2]))
            return
        if length < 3:
            events.append(Rejected("GENOUT packet shorter than its page header", frame))
            return
        tx, page, max_page = frame[4], frame[5], frame[6]
        if page > max_page:
            events.append(Rejected(f"page index {page} > max page index {max_page}", frame))
            return
        if page == 0:
            self._reset(events, f"new transmission {tx} started")
            self._tx, self._max_page, self._next_page = tx, max_page, 1
        elif self._tx is None:
            events.append(Rejected(f"page {page} of transmission {tx} without its page 0", frame))
            return
        elif tx != self._tx:
            # a stray: its own page 0 was lost (or it is late); the epoch in progress may still complete
            events.append(Rejected(f"page {page} of transmission {tx} without its page 0 "
                                   f"(transmission {self._tx} goes on)", frame))
            return
        elif page < self._next_page and max_page == self._max_page:
            events.append(Rejected(f"page {page}/{max_page} of transmission {tx} repeated", frame))
            return
        elif page != self._next_page or max_page != self._max_page:
            self._reset(events, f"page {page}/{max_page} out of sequence")
            events.append(Rejected(f"page {page}/{max_page} of transmission {tx} out of sequence", frame))
            return
        else:
            self._next_page += 1
        self._pages += frame[7:-2]
        if self._next_page > self._max_page:
            records = bytes(self._pages)
            self._tx = None
            self._pages = bytearray()
            self._records(records, events)
            events.append(TransmissionEnd(tx, status, max_page + 1))

    def _records(self, buf: bytes, events: list[Event]) -> None:
        i, n = 0, len(buf)
        parsers = self._parsers
        while i < n:
            if n - i < 2:
                events.append(Rejected("truncated GSOF record header", buf[i:]))
                return
            rtype, rlen = buf[i], buf[i + 1]
            j = i + 2 + rlen
            if j > n:
                events.append(Rejected(f"GSOF record type {rtype} length {rlen} overruns the data", buf[i:]))
                return
            entry = parsers.get(rtype)
            if entry is None:
                events.append(UnknownRecord(rtype, rlen))
            elif rlen < entry[0]:
                events.append(Rejected(f"GSOF record type {rtype} length {rlen} < {entry[0]}", buf[i:j]))
            else:
                events.append(entry[1](buf[i + 2 : j]))
            i = j


# --------------------------------------------------------------------------- encoders


def _ascii8(s: str, what: str) -> bytes:
    try:
        b = s.encode("ascii")
    except UnicodeEncodeError as e:
        raise TrimbleError(f"{what} must be ASCII: {s!r}") from e
    if len(b) > 8:
        raise TrimbleError(f"{what} longer than 8 bytes: {s!r}")
    return b.ljust(8, b"\x00")


def encode_record(
    record: GsofRecord, *, local_zone_north_first: bool = LOCAL_ZONE_NORTH_FIRST_DEFAULT
) -> tuple[int, bytes]:
    """Record event → ``(type, body)`` for :func:`encode_genout` (simulators, tests).

    Inverse of the decoder for every field it carries (float32 fields round to
    float32, attitude PDOP to 0.1).  Values that do not fit their wire field raise
    :class:`TrimbleError`.
    """
    try:
        match record:
            case PositionTime():
                return 1, _T1.pack(record.gps_ms, record.gps_week, record.num_svs,
                                   record.flags1, record.flags2, record.init_counter)
            case LatLonHeight():
                return 2, _3D.pack(record.lat_rad, record.lon_rad, record.height_m)
            case Ecef():
                return 3, _3D.pack(record.x_m, record.y_m, record.z_m)
            case LocalZone():
                a, c = ((record.north_m, record.east_m) if local_zone_north_first
                        else (record.east_m, record.north_m))
                return 5, _T5.pack(_ascii8(record.datum_id, "datum_id"), _ascii8(record.zone_id, "zone_id"),
                                   a, c, record.height_m)
            case Velocity():
                head = (record.flags, record.horizontal_speed_mps, record.heading_rad, record.vertical_mps)
                if record.local_heading_rad is None:
                    return 8, _T8.pack(*head)
                return 8, _T8L.pack(*head, record.local_heading_rad)
            case Dop():
                return 9, _4F.pack(record.pdop, record.hdop, record.vdop, record.tdop)
            case Sigma():
                return 12, _T12.pack(record.position_rms, record.sigma_east_m, record.sigma_north_m,
                                     record.cov_east_north, record.sigma_up_m, record.semi_major_m,
                                     record.semi_minor_m, record.orientation_deg, record.unit_variance,
                                     record.num_epochs)
            case CurrentTime():
                return 16, _T16.pack(record.gps_ms, record.gps_week, record.utc_offset_s, record.flags)
            case Attitude():
                body = _T27.pack(record.gps_ms, record.flags, record.num_svs, record.calc_mode, 0,
                                 record.pitch_rad, record.yaw_rad, record.roll_rad, record.range_m,
                                 round(record.pdop * 10.0))
                if record.variances is not None:
                    body += _7F.pack(*record.variances)
                return 27, body
    except (struct.error, OverflowError, ValueError, TypeError) as e:
        raise TrimbleError(f"cannot encode {record!r}: {e}") from e
    raise TrimbleError(f"not a GSOF record: {record!r}")


def encode_frame(data: bytes, packet_type: int = GENOUT, status: int = 0) -> bytes:
    """Wrap ``data`` in a Trimcomm frame (STX, status, type, length, data, checksum, ETX)."""
    if not (0 <= status <= 255 and 0 <= packet_type <= 255):
        raise TrimbleError("status and packet_type must be bytes (0..255)")
    if len(data) > 255:
        raise TrimbleError(f"Trimcomm data longer than 255 bytes ({len(data)})")
    head = bytes((status, packet_type, len(data)))
    return b"\x02" + head + bytes(data) + bytes(((sum(head) + sum(data)) & 0xFF, ETX))


def encode_genout(
    records: Sequence[tuple[int, bytes]],
    transmission: int,
    max_page_bytes: int = 248,
    *,
    status: int = 0,
) -> list[bytes]:
    """Build the GENOUT packet(s) carrying ``records`` as one transmission.

    ``max_page_bytes`` caps each packet's LENGTH (3-byte page header + record
    bytes, at most 250 = 0xFA), so the default leaves 245 record bytes per page.
    Records are cut at page boundaries wherever they fall — exactly what a
    receiver may do and what the decoder must reassemble.
    """
    if not 0 <= transmission <= 255:
        raise TrimbleError(f"transmission number must be 0..255, got {transmission}")
    if not 4 <= max_page_bytes <= MAX_DATA:
        raise TrimbleError(f"max_page_bytes must be 4..{MAX_DATA}, got {max_page_bytes}")
    stream = bytearray()
    for rtype, body in records:
        if not 0 <= rtype <= 255 or len(body) > 255:
            raise TrimbleError(f"record type {rtype} / length {len(body)} do not fit a byte")
        stream += bytes((rtype, len(body)))
        stream += body
    per = max_page_bytes - 3
    chunks = [bytes(stream[k : k + per]) for k in range(0, len(stream), per)] or [b""]
    if len(chunks) > 256:
        raise TrimbleError(f"{len(chunks)} pages exceed the 256-page limit")
    last = len(chunks) - 1
    return [encode_frame(bytes((transmission, p, last)) + c, GENOUT, status) for p, c in enumerate(chunks)]
