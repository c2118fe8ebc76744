"""Sans-IO NMEA 0183 decoder for Trimble receivers / total-station outputs.

Bytes go in (in any chunking, straight from a serial port or a socket), typed
events come out; nothing here does I/O or knows about asyncio, so the same code
runs in the daemon, in simulators and under hypothesis.

Framing (protocols.md §3.6): ``$`` ADDRESS ``,`` fields ``*`` HH CR LF, where HH is
the XOR of every byte between ``$`` and ``*``.  The decoder

* resynchronises on ``$``: a ``$`` before the end of a line ends the previous
  sentence, which is reported as truncated;
* bounds the sentence length (``max_line``, default 256 because Trimble's GGA and
  PJK exceed NMEA's 82 characters), so a noisy line can never grow memory;
* treats CR and LF alike as terminators;
* verifies the checksum (sentences without one are rejected: Trimble always
  sends it and an unchecked position is not worth steering on);
* never raises on input: bad input becomes :class:`Rejected`.

GGA, GST and ``PTNL,PJK`` become :class:`Gga`, :class:`Gst` and :class:`Pjk`; any
other valid sentence becomes :class:`Sentence`.  Times are seconds since UTC
midnight (a float keeps the fractional seconds exactly as sent and is cheap to
difference); angles are decimal degrees, south/west negative.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Callable
from dataclasses import dataclass
from string import hexdigits

from .errors import Rejected, TrimbleError

__all__ = [
    "DEFAULT_MAX_LINE",
    "Event",
    "Gga",
    "Gst",
    "NmeaDecoder",
    "Pjk",
    "Rejected",
    "Sentence",
    "encode_sentence",
    "nmea_checksum",
]

DEFAULT_MAX_LINE = 256
"""Longest sentence accepted, ``$`` to checksum inclusive (terminator excluded)."""

_HEX: dict[bytes, int] = {(a + b).encode(): int(a + b, 16) for a in hexdigits for b in hexdigits}
_ALPHA = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz")
_isfinite = math.isfinite
_TERMINATORS = (0x0A, 0x0D)


def nmea_checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the text between ``$`` and ``*``).

    Treats the bytes as one little-endian integer and folds it onto itself
    (``x ^= x >> 8k`` for k = 64, 32, ... 1): byte 0 then holds the XOR of every
    byte.  Seven C-level big-int operations beat a per-byte Python loop or
    ``functools.reduce`` by ~40 % (measured), and the checksum is a large share of
    the cost of decoding a GGA.
    """
    n = len(body)
    x = int.from_bytes(body, "little")
    if n > 128:
        k = 128
        while k < n:
            k <<= 1
        while k > 128:
            k >>= 1
            x ^= x >> (k << 3)
    x ^= x >> 512
    x ^= x >> 256
    x ^= x >> 128
    x ^= x >> 64
    x ^= x >> 32
    x ^= x >> 16
    x ^= x >> 8
    return x & 0xFF


@dataclass(frozen=True)
class Gga:
    """GGA fix: position above the geoid (fields 1–14 of protocols.md §3.6).

    ``quality`` uses the GGA table (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK
    float); empty fields (no fix yet) are ``None``.  Not slotted: the decoder's hot
    path fills ``__dict__`` directly (see ``_gga``).
    """

    talker: str
    utc_time: float | None
    lat_deg: float | None
    lon_deg: float | None
    quality: int | None
    num_sats: int | None
    hdop: float | None
    altitude_m: float | None
    geoid_sep_m: float | None
    dgps_age_s: float | None
    station_id: int | None


@dataclass(frozen=True, slots=True)
class Gst:
    """GST pseudorange error statistics; all sigmas in metres, orientation in degrees from true north."""

    talker: str
    utc_time: float | None
    rms: float | None
    semi_major_m: float | None
    semi_minor_m: float | None
    orientation_deg: float | None
    lat_sigma_m: float | None
    lon_sigma_m: float | None
    height_sigma_m: float | None


@dataclass(frozen=True, slots=True)
class Pjk:
    """``PTNL,PJK`` local grid position (the NMEA path for a grid/prism position).

    ``quality`` uses the PJK table, which differs from GGA's: 0 invalid,
    1 autonomous, 2 RTK float, 3 RTK fixed, 4 DGPS (values such as 10 seen in newer
    output are passed through; their meaning is UNCONFIRMED).  ``height_kind`` is
    the prefix of the height field (``EHT`` ellipsoidal, ``GHT`` seen in newer
    examples).  Northing/easting/height are ``None`` when no coordinate system is
    loaded on the receiver.  A date field that cannot be read (``mmddyy`` with a month
    13, letters, a wrong length) does not cost the position: ``date`` is ``None`` and
    ``unreadable`` names it; a position field that cannot be read still rejects the
    sentence (a position is never guessed).
    """

    utc_time: float | None
    date: _dt.date | None
    northing_m: float | None
    easting_m: float | None
    quality: int | None
    num_sats: int | None
    dop: float | None
    height_m: float | None
    height_kind: str
    unreadable: tuple[str, ...] = ()  # fields kept as None because they could not be read


@dataclass(frozen=True, slots=True)
class Sentence:
    """Any other checksum-valid sentence, split but not interpreted.

    ``talker`` is the two-letter talker (``GP``, ``GN``...) and ``name`` the
    formatter (``RMC``).  Trimble proprietary sentences get ``talker="PTNL"`` and
    the sub-type as ``name`` (``PJT``); other proprietary sentences get
    ``talker="P"`` and the rest of the address as ``name``.
    """

    talker: str
    name: str
    fields: tuple[str, ...]


Event = Gga | Gst | Pjk | Sentence | Rejected


def _float(b: bytes) -> float | None:
    """Optional finite float; NaN/inf are rejected because they would poison a position filter."""
    if not b:
        return None
    v = float(b)
    if not _isfinite(v):
        raise ValueError(f"non-finite number {b!r}")
    return v


def _int(b: bytes) -> int | None:
    if not b:
        return None
    if not b.isdigit():
        raise ValueError(f"bad integer {b!r}")
    return int(b)


def _time(b: bytes) -> float | None:
    """``hhmmss[.ss]`` → seconds since UTC midnight (hours/minutes as one int, seconds exact)."""
    if not b:
        return None
    if len(b) < 6 or not b[:6].isdigit():
        raise ValueError(f"bad time {b!r}")
    hm = int(b[:4])
    s = float(b[4:])
    h = hm // 100
    m = hm - h * 100
    if h > 23 or m > 59 or not s < 61.0:
        raise ValueError(f"bad time {b!r}")
    return h * 3600 + m * 60 + s


_new = object.__new__


def _gga(talker: str, f: list[bytes]) -> Gga:
    """GGA from the split body (``f[0]`` is the address, so field k of the spec is ``f[k]``).

    This is the hot path (10–20 Hz per receiver, and the bench target), so the
    time and ``(d)ddmm.mmmm`` conversions are inlined.  Lat/lon use one ``float()``
    then a split at 100: the rounding costs < 1e-14° (nanometres) and halves the
    cost of splitting the text.  The time keeps hh/mm as ints so seconds stay exact.
    """
    n = len(f)
    if n < 10:
        raise ValueError("too few fields")
    t, la, ns, lo, ew, q, sv, hd, alt = f[1:10]
    sep = f[11] if n > 11 else b""
    age = f[13] if n > 13 else b""
    sid = f[14] if n > 14 else b""
    if not ((not q or q.isdigit()) and (not sv or sv.isdigit()) and (not sid or sid.isdigit())):
        raise ValueError("bad integer field")
    utc: float | None = None
    if t:
        if len(t) < 6 or not t[:6].isdigit():
            raise ValueError(f"bad time {t!r}")
        hm = int(t[:4])
        sec = float(t[4:])
        hh = hm // 100
        mm = hm - hh * 100
        if hh > 23 or mm > 59 or not sec < 61.0:
            raise ValueError(f"bad time {t!r}")
        utc = hh * 3600 + mm * 60 + sec
    lat: float | None = None
    if la:
        v = float(la)
        if not 0.0 <= v < 9060.0:
            raise ValueError(f"bad latitude {la!r}")
        deg = v // 100.0
        v -= deg * 100.0
        lat = deg + v / 60.0
        if v >= 60.0 or lat > 90.0:
            raise ValueError(f"bad latitude {la!r}")
        if ns == b"S":
            lat = -lat
        elif ns != b"N":
            raise ValueError(f"bad hemisphere {ns!r}")
    lon: float | None = None
    if lo:
        v = float(lo)
        if not 0.0 <= v < 18060.0:
            raise ValueError(f"bad longitude {lo!r}")
        deg = v // 100.0
        v -= deg * 100.0
        lon = deg + v / 60.0
        if v >= 60.0 or lon > 180.0:
            raise ValueError(f"bad longitude {lo!r}")
        if ew == b"W":
            lon = -lon
        elif ew != b"E":
            raise ValueError(f"bad hemisphere {ew!r}")
    hdop: float | None
    altitude: float | None
    geoid: float | None
    dgps_age: float | None
    if hd and alt and sep and age:  # the usual case: one C-level map instead of four calls
        hdop, altitude, geoid, dgps_age = map(float, (hd, alt, sep, age))
    else:
        hdop = float(hd) if hd else None
        altitude = float(alt) if alt else None
        geoid = float(sep) if sep else None
        dgps_age = float(age) if age else None
    if not _isfinite((hdop or 0.0) + (altitude or 0.0) + (geoid or 0.0) + (dgps_age or 0.0)):
        raise ValueError("non-finite number")
    # Fill the frozen instance's __dict__ in one call instead of 11
    # object.__setattr__ calls in the generated __init__ (≈0.6 µs per sentence).
    ev = _new(Gga)
    ev.__dict__.update(
        talker=talker,
        utc_time=utc,
        lat_deg=lat,
        lon_deg=lon,
        quality=int(q) if q else None,
        num_sats=int(sv) if sv else None,
        hdop=hdop,
        altitude_m=altitude,
        geoid_sep_m=geoid,
        dgps_age_s=dgps_age,
        station_id=int(sid) if sid else None,
    )
    return ev


def _gst(talker: str, f: list[bytes]) -> Gst:
    """GST; ``f[0]`` is the address."""
    if len(f) < 9:
        raise ValueError("too few fields")
    return Gst(talker, _time(f[1]), *(_float(x) for x in f[2:9]))


def _date(b: bytes) -> _dt.date | None:
    """``mmddyy`` → date; two-digit years below 80 are 20xx (GPS did not exist before 1980)."""
    if not b:
        return None
    if len(b) != 6 or not b.isdigit():
        raise ValueError(f"bad date {b!r}")
    yy = int(b[4:6])
    return _dt.date(2000 + yy if yy < 80 else 1900 + yy, int(b[0:2]), int(b[2:4]))


def _date_or_none(b: bytes) -> tuple[_dt.date | None, tuple[str, ...]]:
    """The PJK date, or None and ``("date",)`` when it cannot be read: the date never costs the position."""
    try:
        return _date(b), ()
    except ValueError:
        return None, ("date",)


def _pjk(f: list[bytes]) -> Pjk:
    """``PTNL,PJK``; ``f[0]`` = ``PTNL``, ``f[1]`` = ``PJK``, so spec field k is ``f[k + 1]``."""
    if len(f) < 11:
        raise ValueError("too few fields")
    h = f[11] if len(f) > 11 else b""
    i = 0
    while i < len(h) and h[i] in _ALPHA:
        i += 1
    date, unreadable = _date_or_none(f[3])
    return Pjk(
        _time(f[2]),
        date,
        _float(f[4]),
        _float(f[6]),
        _int(f[8]),
        _int(f[9]),
        _float(f[10]),
        _float(h[i:]),
        h[:i].decode("ascii"),
        unreadable,
    )


_Handler = Callable[[str, list[bytes]], Event]
_HANDLERS: dict[bytes, _Handler] = {b"GGA": _gga, b"GST": _gst}
_ADDR_CACHE_MAX = 64


def _classify(addr: bytes) -> tuple[str, str, _Handler | None] | None:
    """Address field → (talker, name, handler); ``None`` if it is not a plausible address."""
    if not addr.isalnum():
        return None
    if addr[:1] == b"P":
        if addr == b"PTNL":
            return "PTNL", "", None  # name is the next field
        return ("P", addr[1:].decode(), None) if len(addr) > 1 else None
    if len(addr) < 3:
        return None
    return addr[:-3].decode(), addr[-3:].decode(), _HANDLERS.get(addr[-3:])


class NmeaDecoder:
    """Incremental NMEA decoder: call :meth:`feed` with whatever bytes arrived.

    The event sequence does not depend on how the input was chunked (tested with
    hypothesis).  ``discarded_bytes`` counts bytes that were outside any sentence
    (line noise before a ``$``), which is not worth an event each.
    """

    def __init__(self, max_line: int = DEFAULT_MAX_LINE) -> None:
        if max_line < 8:
            raise TrimbleError(f"max_line must be >= 8, got {max_line}")
        self._max = max_line
        self._buf = b""
        self._skipping = False
        self._addr: dict[bytes, tuple[str, str, _Handler | None]] = {}
        self.discarded_bytes = 0

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Consume ``data`` and return the events of every sentence it completed."""
        events: list[Event] = []
        buf = self._buf + data if self._buf else data if type(data) is bytes else bytes(data)
        if self._skipping:
            buf = self._skip(buf)
        if not buf:
            self._buf = b""
            return events
        lines = buf.splitlines()  # splits on CR, LF and CRLF alike
        rest = b"" if buf[-1] in _TERMINATORS else lines.pop()
        segment = self._segment
        for line in lines:
            if line:
                # Fast path: one clean sentence on the line.
                if line[0] == 0x24 and line.find(b"$", 1) < 0:
                    segment(line, False, events)
                else:
                    self._line(line, events)
        if rest and not (rest[0] == 0x24 and len(rest) <= self._max and rest.find(b"$", 1) < 0):
            rest = self._tail(rest, events)
        self._buf = rest
        return events

    def _skip(self, buf: bytes) -> bytes:
        """After an over-long sentence: drop bytes up to the next ``$`` (kept) or terminator (dropped)."""
        cands = [i for i in (buf.find(b"$"), buf.find(b"\n"), buf.find(b"\r")) if i >= 0]
        if not cands:
            self.discarded_bytes += len(buf)
            return b""
        e = min(cands)
        self._skipping = False
        if buf[e] == 0x24:
            self.discarded_bytes += e
            return buf[e:]
        self.discarded_bytes += e + 1
        return buf[e + 1 :]

    def _line(self, line: bytes, events: list[Event]) -> None:
        parts = line.split(b"$")
        self.discarded_bytes += len(parts[0])
        last = len(parts) - 1
        for k in range(1, last + 1):
            self._segment(b"$" + parts[k], k < last, events)

    def _tail(self, rest: bytes, events: list[Event]) -> bytes:
        """Unterminated tail: emit what is already decidable, keep at most one bounded sentence.

        Deciding eagerly (not only when the tail gets long) is what makes the event
        sequence independent of the chunking.
        """
        parts = rest.split(b"$")
        self.discarded_bytes += len(parts[0])
        if len(parts) == 1:
            return b""
        for p in parts[1:-1]:
            self._segment(b"$" + p, True, events)
        seg = b"$" + parts[-1]
        if len(seg) > self._max:
            events.append(Rejected("sentence longer than max_line", seg[: self._max]))
            self._skipping = True
            return b""
        return seg

    def _segment(self, seg: bytes, cut_by_dollar: bool, events: list[Event]) -> None:
        """One ``$``-started piece of a line, ended by a terminator or (if ``cut_by_dollar``) a new ``$``."""
        n = len(seg)
        if n > self._max or cut_by_dollar or n < 5 or seg[-3] != 0x2A:
            if n > self._max:
                events.append(Rejected("sentence longer than max_line", seg[: self._max]))
            elif cut_by_dollar:
                events.append(Rejected("truncated: new '$' before end of line", seg))
            else:
                events.append(Rejected("missing checksum", seg))
            return
        want = _HEX.get(seg[-2:])
        body = seg[1:-3]
        if want is None or b"*" in body:
            events.append(Rejected("malformed sentence", seg))
            return
        if nmea_checksum(body) != want:
            events.append(Rejected("checksum mismatch", seg))
            return
        f = body.split(b",")
        addr = f[0]
        info = self._addr.get(addr)
        if info is None:
            info = _classify(addr)
            if info is None:
                events.append(Rejected("bad address field", seg))
                return
            if len(self._addr) < _ADDR_CACHE_MAX:
                self._addr[addr] = info
        talker, name, handler = info
        try:
            if handler is not None:
                events.append(handler(talker, f))
                return
            rest = f[1:]
            if talker == "PTNL" and rest:
                if rest[0] == b"PJK":
                    events.append(_pjk(f))
                    return
                name = rest[0].decode()
                rest = rest[1:]
            # Non-ASCII bytes surface here as UnicodeDecodeError (a ValueError) or in float().
            events.append(Sentence(talker, name, tuple(x.decode("ascii") for x in rest)))
        except (ValueError, IndexError) as e:
            events.append(Rejected(f"malformed {addr.decode()}: {e}", seg))


def encode_sentence(body: str) -> bytes:
    """``GPGGA,...`` → ``b"$GPGGA,...*HH\\r\\n"`` (for simulators and tests).

    A leading ``$`` is tolerated; characters that would break framing (``$ * CR
    LF``) or non-ASCII text raise :class:`TrimbleError`.
    """
    if body.startswith("$"):
        body = body[1:]
    if not body or not body.isascii() or any(c in body for c in "$*\r\n"):
        raise TrimbleError(f"cannot frame NMEA body {body!r}")
    raw = body.encode("ascii")
    return b"$" + raw + b"*%02X\r\n" % nmea_checksum(raw)
