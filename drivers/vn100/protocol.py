"""Sans-IO codec for the VectorNav VN-100 (ASCII sentences and binary packets on one stream).

h11 style: :class:`Decoder` turns bytes into typed events and never touches a port or a loop,
so the daemon, the simulator and the tests share exactly the same framing code.  Malformed input
never raises; it becomes a :class:`Rejected` event so the caller can count link errors.  The only
exception raised here is :class:`Vn100Error`, for bad arguments to the encoders.

Formats: `/work/shared/reference/protocols.md` §2.
"""

from __future__ import annotations

import re
import struct
from binascii import crc_hqx
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import reduce
from operator import xor
from typing import Any, TypeAlias

from .fields import (
    ERROR_NAMES,
    FIELDS,
    FIELDS_BY_KEY,
    MAX_PACKET_SIZE,
    FieldDef,
    GroupSpec,
    Vn100Error,
    field_defs,
    field_masks,
    packet_size,
)

SYNC = 0xFA
IMU_RATE_HZ = 800  # VN-100 binary output base rate; output rate = 800 / RateDivisor
MAX_ASCII = 256  # longest accepted sentence incl. "$" and CR LF (VectorNav library buffer size)
BINARY_OUTPUT_REGISTERS = (75, 76, 77)


# --------------------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Rejected:
    """Bytes that could not form a valid frame (bad CRC/checksum, unknown field size, ...)."""

    reason: str
    raw: bytes


@dataclass(frozen=True, slots=True)
class AsciiSentence:
    """A checksum-valid sentence with no more specific event type; ``name`` e.g. ``"VNASY"``."""

    name: str
    fields: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class RegisterReply:
    """``$VNRRG``/``$VNWRG`` echo (or, seen by a simulator, the host's request)."""

    register: int
    values: tuple[str, ...]
    write: bool


@dataclass(frozen=True, slots=True)
class VnError:
    """``$VNERR,nn``: the sensor refused the previous command."""

    code: int
    name: str


@dataclass(frozen=True, slots=True)
class Ymr:
    """``$VNYMR``: attitude (deg), magnetometer (Gauss), accel (m/s²), gyro (rad/s)."""

    yaw: float
    pitch: float
    roll: float
    mag: tuple[float, float, float]
    accel: tuple[float, float, float]
    gyro: tuple[float, float, float]


class _Plan:
    """Precomputed parse plan for one header (group byte + masks): length, Struct, value slots."""

    __slots__ = ("accel", "groups", "keys", "length", "masks", "quat", "rate", "tstart", "unpack_from",
                 "ypr")

    def __init__(self, groups: int, masks: dict[int, int], defs: list[FieldDef]) -> None:
        self.groups = groups
        self.masks = masks
        fmt = "<" + "".join(d.fmt if d.fmt is not None else f"{d.size}x" for d in defs)
        st = struct.Struct(fmt)
        self.length = 2 + 2 * len(masks) + st.size + 2
        self.unpack_from = st.unpack_from
        keys: list[tuple[str, int, int]] = []
        idx = 0
        for d in defs:
            if d.fmt is not None:
                keys.append((d.key, idx, d.count))
                idx += d.count
        self.keys = tuple(keys)
        where = {k: i for k, i, _ in keys}

        def first(*names: str) -> int:
            return next((where[n] for n in names if n in where), -1)

        self.ypr = first("common.YawPitchRoll", "attitude.YawPitchRoll")
        self.quat = first("common.Quaternion", "attitude.Quaternion")
        self.rate = first("common.AngularRate", "imu.AngularRate")
        self.accel = first("common.Accel", "imu.Accel")
        self.tstart = first("common.TimeStartup", "time.TimeStartup")


Value: TypeAlias = int | float | tuple[Any, ...]


class BinaryPacket:
    """A CRC-valid binary output packet.

    Decoding is lazy on purpose: the hot path only runs one precompiled ``struct`` unpack, and
    the dict / named views are built on access.  ``fields`` keys are ``"group.Field"``
    (e.g. ``"common.YawPitchRoll"``); the named properties prefer the common group and fall back
    to the attitude/IMU/time group copy of the same quantity.  Equality is on the raw bytes.
    """

    __slots__ = ("_plan", "raw", "values")

    def __init__(self, plan: _Plan, values: tuple[Any, ...], raw: bytes) -> None:
        self._plan = plan
        self.values = values
        self.raw = raw

    @property
    def groups(self) -> int:
        return self._plan.groups

    @property
    def masks(self) -> dict[int, int]:
        """Group bit -> field mask, in group order."""
        return dict(self._plan.masks)

    @property
    def fields(self) -> dict[str, Value]:
        v = self.values
        return {k: (v[i] if n == 1 else v[i:i + n]) for k, i, n in self._plan.keys}

    def _vec(self, i: int, n: int) -> tuple[float, ...] | None:
        return None if i < 0 else self.values[i:i + n]

    @property
    def ypr(self) -> tuple[float, ...] | None:
        """(yaw, pitch, roll) in degrees."""
        return self._vec(self._plan.ypr, 3)

    @property
    def quaternion(self) -> tuple[float, ...] | None:
        """(x, y, z, w): VectorNav sends the scalar LAST."""
        return self._vec(self._plan.quat, 4)

    @property
    def angular_rate(self) -> tuple[float, ...] | None:
        """Body angular rate, rad/s."""
        return self._vec(self._plan.rate, 3)

    @property
    def accel(self) -> tuple[float, ...] | None:
        """Body acceleration including gravity, m/s²."""
        return self._vec(self._plan.accel, 3)

    @property
    def time_startup_ns(self) -> int | None:
        i = self._plan.tstart
        return None if i < 0 else int(self.values[i])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, BinaryPacket) and other.raw == self.raw

    def __hash__(self) -> int:
        return hash(self.raw)

    def __repr__(self) -> str:
        return f"BinaryPacket(groups=0x{self.groups:02X}, fields={self.fields!r})"


Event: TypeAlias = BinaryPacket | AsciiSentence | RegisterReply | VnError | Ymr | Rejected

# ------------------------------------------------------------------------------------ checksums


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0): VectorNav's binary CRC and ASCII 16-bit CRC."""
    return crc_hqx(data, 0)


def checksum8(data: bytes | bytearray) -> int:
    """8-bit XOR of the sentence body (bytes between ``$`` and ``*``)."""
    return reduce(xor, data, 0)


# ------------------------------------------------------------------------------------- decoding

_SYNC_RE = re.compile(rb"[\xfa$]")
_NAME_RE = re.compile(r"[A-Z0-9]{1,16}")
_INT_RE = re.compile(r"\d{1,3}")
_HEX_RE = re.compile(rb"[0-9A-Fa-f]+")
# group byte -> number of masks that follow, -1 for invalid group bytes (0, or bit 7 set)
_NGROUPS = tuple(-1 if g == 0 or g & 0x80 else bin(g).count("1") for g in range(256))
_PLAN_CACHE_MAX = 256


def _build_plan(header: bytes) -> _Plan | str:
    """Plan for ``header`` (group byte + LE masks), or the reason it cannot be parsed."""
    groups = header[0]
    masks: dict[int, int] = {}
    defs: list[FieldDef] = []
    off = 1
    for gbit in (1 << b for b in range(7)):
        if not groups & gbit:
            continue
        mask = header[off] | header[off + 1] << 8
        off += 2
        if mask == 0:
            return f"empty field mask for group 0x{gbit:02X}"
        masks[gbit] = mask
        table = FIELDS[gbit]
        for bit in range(16):
            if mask >> bit & 1:
                d = table.get(bit)
                if d is None:
                    return f"unknown field size: group 0x{gbit:02X} bit {bit}"
                defs.append(d)
    return _Plan(groups, masks, defs)


def _parse_sentence(line: bytes) -> Event:
    """One ``$...*hh\\r\\n`` line (checked for no inner ``$``/0xFA by the caller) -> event."""
    text = line[1:].rstrip(b"\r\n")
    star = text.rfind(b"*")
    if star < 0:
        return Rejected("ASCII sentence without checksum", line)
    body, cs = text[:star], text[star + 1:]
    if cs not in (b"XX", b"xx"):  # "*XX" = sender asks for no check (VectorNav library)
        if not _HEX_RE.fullmatch(cs) or len(cs) not in (2, 4):
            return Rejected("malformed ASCII checksum", line)
        want = int(cs, 16)
        got = checksum8(body) if len(cs) == 2 else crc16(body)
        if got != want:
            return Rejected("bad ASCII checksum", line)
    try:
        parts = body.decode("ascii").split(",")
    except UnicodeDecodeError:
        return Rejected("non-ASCII sentence", line)
    name, args = parts[0], parts[1:]
    if not _NAME_RE.fullmatch(name):
        return Rejected("bad sentence header", line)
    if name in ("VNRRG", "VNWRG"):
        if not args or not _INT_RE.fullmatch(args[0]):
            return Rejected("bad register number", line)
        return RegisterReply(int(args[0]), tuple(args[1:]), name == "VNWRG")
    if name == "VNERR":
        code = _parse_error_code(args[0]) if len(args) == 1 else None
        if code is None:
            return Rejected("bad VNERR code", line)
        return VnError(code, ERROR_NAMES.get(code, "unknown error"))
    if name == "VNYMR":
        try:
            f = [float(a) for a in args]
        except ValueError:
            return Rejected("bad VNYMR number", line)
        if len(f) != 12:
            return Rejected("VNYMR needs 12 fields", line)
        return Ymr(f[0], f[1], f[2], (f[3], f[4], f[5]), (f[6], f[7], f[8]), (f[9], f[10], f[11]))
    return AsciiSentence(name, tuple(args))


def _parse_error_code(s: str) -> int | None:
    # Decimal per protocols.md ($VNERR,12 = insufficient baud rate).  Some VectorNav library
    # versions parse the code as hex; a code with hex letters ("FF", "0C") is read as hex.
    if re.fullmatch(r"\d{1,3}", s):
        v = int(s)
    elif re.fullmatch(r"[0-9A-Fa-f]{1,2}", s):
        v = int(s, 16)
    else:
        return None
    return v if v <= 255 else None


class Decoder:
    """Incremental decoder for an interleaved ASCII + binary VN-100 byte stream.

    Every decision depends only on the bytes, never on how they were chunked, so any split of
    the same stream yields the same events.  Bytes outside any frame are dropped and counted in
    :attr:`discarded`.  The buffer never holds more than one frame's worth of bytes
    (:attr:`max_buffer`): binary lengths are bounded by the size table and ASCII by MAX_ASCII.
    """

    max_buffer = max(MAX_PACKET_SIZE, MAX_ASCII)

    def __init__(self) -> None:
        self._buf = b""
        self._plans: dict[bytes, _Plan | str] = {}
        self.discarded = 0  # bytes skipped while hunting for a sync ('$' or 0xFA)

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Consume ``data``; return the events for every frame completed so far."""
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        out: list[Event] = []
        append = out.append
        plans = self._plans
        n = len(buf)
        pos = 0
        mv = memoryview(buf)
        while pos < n:
            c = buf[pos]
            if c == SYNC:
                if pos + 1 >= n:
                    break
                ng = _NGROUPS[buf[pos + 1]]
                if ng < 0:
                    append(Rejected("invalid group byte", buf[pos:pos + 2]))
                    pos += 1
                    continue
                hend = pos + 2 + 2 * ng
                if hend > n:
                    break
                key = buf[pos + 1:hend]
                plan = plans.get(key)
                if plan is None:
                    plan = _build_plan(key)
                    if len(plans) >= _PLAN_CACHE_MAX:  # garbage headers must not grow memory
                        plans.clear()
                    plans[key] = plan
                if isinstance(plan, str):
                    append(Rejected(plan, buf[pos:hend]))
                    pos += 1
                    continue
                end = pos + plan.length
                if end > n:
                    break
                if crc_hqx(mv[pos + 1:end], 0):
                    # Drop only the sync: a real packet may start inside this candidate.
                    append(Rejected("bad CRC", buf[pos:end]))
                    pos += 1
                    continue
                append(BinaryPacket(plan, plan.unpack_from(buf, hend), buf[pos:end]))
                pos = end
            elif c == 0x24:  # '$'
                limit = pos + MAX_ASCII
                stop = n if n < limit else limit
                nl = buf.find(b"\n", pos + 1, stop)
                m = _SYNC_RE.search(buf, pos + 1, nl if nl >= 0 else stop)
                if m is not None:
                    start = m.start()
                    append(Rejected("truncated ASCII sentence", buf[pos:start]))
                    pos = start
                elif nl >= 0:
                    append(_parse_sentence(buf[pos:nl + 1]))
                    pos = nl + 1
                elif n >= limit:
                    append(Rejected("ASCII sentence too long", buf[pos:limit]))
                    pos = limit
                else:
                    break
            else:
                m = _SYNC_RE.search(buf, pos)
                nxt = n if m is None else m.start()
                self.discarded += nxt - pos
                pos = nxt
        mv.release()
        self._buf = buf[pos:]
        return out


# ------------------------------------------------------------------------------------- encoding

def _ascii_frame(body: str) -> bytes:
    raw = body.encode("ascii")
    return b"$" + raw + b"*%02X\r\n" % checksum8(raw)


def _check_register(n: int) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 255:
        raise Vn100Error(f"register must be an int 0..255, got {n!r}")


def _fmt_value(v: object) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            raise Vn100Error(f"non-finite value {v!r}")
        return f"{v:.6g}"
    if isinstance(v, str):
        if not v or not v.isascii() or any(ch in v for ch in ",*$\r\n") or not v.isprintable():
            raise Vn100Error(f"value {v!r} cannot be sent in a sentence")
        return v
    raise Vn100Error(f"unsupported value type {type(v).__name__}")


def read_register(n: int) -> bytes:
    """``$VNRRG,<nn>*hh\\r\\n`` (register zero-padded to two digits, as the sensor echoes it)."""
    _check_register(n)
    return _ascii_frame(f"VNRRG,{n:02d}")


def write_register(n: int, *values: int | float | str) -> bytes:
    """``$VNWRG,<nn>,<v1>,...*hh\\r\\n``; strings are sent verbatim (e.g. hex field masks)."""
    _check_register(n)
    if not values:
        raise Vn100Error("write_register needs at least one value")
    return _ascii_frame(",".join([f"VNWRG,{n:02d}", *map(_fmt_value, values)]))


def async_output_pause() -> bytes:
    """``$VNASY,0``: stop async output so command replies are not drowned while configuring."""
    return _ascii_frame("VNASY,0")


def async_output_resume() -> bytes:
    """``$VNASY,1``: resume async output."""
    return _ascii_frame("VNASY,1")


@dataclass(frozen=True, slots=True)
class BinaryOutputConfig:
    """Contents of binary output register 75/76/77."""

    register: int
    async_mode: int  # 0 off, 1 port 1, 2 port 2, 3 both
    rate_divisor: int  # output rate = 800 Hz / rate_divisor
    masks: dict[int, int]

    @property
    def rate_hz(self) -> float:
        return IMU_RATE_HZ / self.rate_divisor

    @property
    def packet_size(self) -> int:
        return packet_size(self.masks)

    def to_command(self, *, pad_fields: bool = False) -> bytes:
        """``$VNWRG,75,<mode>,<div>,<groups hex>,<mask hex>...``; ``pad_fields`` -> ``%04X``."""
        fmt = "{:04X}" if pad_fields else "{:X}"
        groups = sum(self.masks)
        return write_register(self.register, self.async_mode, self.rate_divisor, f"{groups:X}",
                              *(fmt.format(m) for m in self.masks.values()))

    @classmethod
    def from_reply(cls, reply: RegisterReply) -> BinaryOutputConfig:
        """Parse a ``$VNRRG,75,...`` reply (or a host's ``$VNWRG,75,...`` seen by a simulator)."""
        v = reply.values
        try:
            mode, div, groups = int(v[0]), int(v[1]), int(v[2], 16)
            gbits = [1 << b for b in range(8) if groups >> b & 1]
            masks = {g: int(m, 16) for g, m in zip(gbits, v[3:], strict=True)}
        except (ValueError, IndexError) as exc:
            raise Vn100Error(f"not a binary output register reply: {v!r}") from exc
        return binary_output(div, masks, register=reply.register, async_mode=mode)


def binary_output(rate_divisor: int, groups: GroupSpec, *, register: int = 75,
                  async_mode: int = 1) -> BinaryOutputConfig:
    """Validated register-75..77 configuration (``rate_divisor`` on the 800 Hz base)."""
    if register not in BINARY_OUTPUT_REGISTERS:
        raise Vn100Error(f"binary output registers are 75..77, got {register!r}")
    if async_mode not in (0, 1, 2, 3):
        raise Vn100Error(f"async mode must be 0..3, got {async_mode!r}")
    if isinstance(rate_divisor, bool) or not isinstance(rate_divisor, int) or not 0 < rate_divisor <= 0xFFFF:
        raise Vn100Error(f"rate divisor must be 1..65535, got {rate_divisor!r}")
    masks = field_masks(groups)
    field_defs(masks)  # sizes must be known, or the decoder could not frame the packets
    return BinaryOutputConfig(register, async_mode, rate_divisor, masks)


def binary_output_command(rate_divisor: int, groups: GroupSpec, *, register: int = 75,
                          async_mode: int = 1, pad_fields: bool = False) -> bytes:
    """Shortcut: the ``$VNWRG,75,...`` bytes for :func:`binary_output`."""
    cfg = binary_output(rate_divisor, groups, register=register, async_mode=async_mode)
    return cfg.to_command(pad_fields=pad_fields)


def encode_binary_packet(values: Mapping[str, Any]) -> bytes:
    """Build a binary packet (for simulators/tests) from ``{"group.Field": value}``.

    Vector fields take a sequence, scalar fields a number, size-only fields ``bytes`` of their
    size.  The result is what :class:`Decoder` accepts; ``encode_binary_packet(p.fields)``
    reproduces a decoded packet that has no size-only fields.
    """
    defs: list[FieldDef] = []
    for key in values:
        d = FIELDS_BY_KEY.get(key)
        if d is None:
            raise Vn100Error(f"unknown field {key!r}")
        defs.append(d)
    if not defs:
        raise Vn100Error("a packet needs at least one field")
    defs.sort(key=lambda d: (d.group, d.bit))
    masks: dict[int, int] = {}
    for d in defs:
        masks[d.group] = masks.get(d.group, 0) | d.mask
    parts = [bytes([sum(masks)]), *(struct.pack("<H", m) for m in masks.values())]
    for d in defs:
        v = values[d.key]
        try:
            if d.fmt is None:
                if not isinstance(v, bytes | bytearray) or len(v) != d.size:
                    raise Vn100Error(f"{d.key} needs {d.size} raw bytes")
                parts.append(bytes(v))
            elif d.count == 1:
                parts.append(struct.pack("<" + d.fmt, v))
            else:
                seq: Sequence[Any] = v
                parts.append(struct.pack("<" + d.fmt, *seq))
        except (struct.error, TypeError) as exc:
            raise Vn100Error(f"bad value for {d.key}: {v!r} ({exc})") from exc
    body = b"".join(parts)
    return b"\xfa" + body + crc16(body).to_bytes(2, "big")
