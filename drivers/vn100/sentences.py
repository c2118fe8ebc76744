"""VN-100 ASCII sentences: ``$VN...*hh`` parsing, the register/async commands the host sends, and the
ASCII async output (registers 6/7) a sensor sends on its own, with its sentence sizes for the baud check.

Why a module of its own: the command side of the sensor is line-oriented text with its own checksum
and error codes, independent of the binary packet format; the driver's set-up, the simulator's
register emulation and the capture decoder all speak it through these functions.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import reduce
from operator import xor
from typing import TypeAlias

from .binary import crc16
from .fields import ERROR_NAMES, Vn100Error

__all__ = [
    "ASCII_OUTPUT_BYTES",
    "ASCII_OUTPUT_NAMES",
    "ASCII_OUTPUT_RATES_HZ",
    "ASCII_OUTPUT_RATE_REGISTER",
    "ASCII_OUTPUT_TYPE_REGISTER",
    "FACTORY_ASCII_OUTPUT",
    "FACTORY_ASCII_RATE_HZ",
    "MAX_ASCII",
    "AsciiSentence",
    "RegisterReply",
    "SentenceEvent",
    "VnError",
    "Ymr",
    "ascii_output_code",
    "ascii_output_sentence",
    "async_output_pause",
    "async_output_resume",
    "checksum8",
    "parse_sentence",
    "read_register",
    "write_register",
]

MAX_ASCII = 256  # longest accepted sentence incl. "$" and CR LF (VectorNav library buffer size)
_NAME_RE = re.compile(r"[A-Z0-9]{1,16}")
_INT_RE = re.compile(r"\d{1,3}")
_HEX_RE = re.compile(rb"[0-9A-Fa-f]+")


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


SentenceEvent: TypeAlias = AsciiSentence | RegisterReply | VnError | Ymr


def checksum8(data: bytes | bytearray) -> int:
    """8-bit XOR of the sentence body (bytes between ``$`` and ``*``)."""
    return reduce(xor, data, 0)


def parse_sentence(line: bytes) -> SentenceEvent | str:
    """One ``$...*hh\\r\\n`` line (checked for no inner ``$``/0xFA by the caller) -> event, or the
    reason it is rejected (the stream decoder wraps that in ``Rejected`` with the line)."""
    text = line[1:].rstrip(b"\r\n")
    star = text.rfind(b"*")
    if star < 0:
        return "ASCII sentence without checksum"
    body, cs = text[:star], text[star + 1:]
    if cs not in (b"XX", b"xx"):  # "*XX" = sender asks for no check (VectorNav library)
        if not _HEX_RE.fullmatch(cs) or len(cs) not in (2, 4):
            return "malformed ASCII checksum"
        want = int(cs, 16)
        got = checksum8(body) if len(cs) == 2 else crc16(body)
        if got != want:
            return "bad ASCII checksum"
    try:
        parts = body.decode("ascii").split(",")
    except UnicodeDecodeError:
        return "non-ASCII sentence"
    name, args = parts[0], parts[1:]
    if not _NAME_RE.fullmatch(name):
        return "bad sentence header"
    if name in ("VNRRG", "VNWRG"):
        if not args or not _INT_RE.fullmatch(args[0]):
            return "bad register number"
        return RegisterReply(int(args[0]), tuple(args[1:]), name == "VNWRG")
    if name == "VNERR":
        code = _parse_error_code(args[0]) if len(args) == 1 else None
        if code is None:
            return "bad VNERR code"
        return VnError(code, ERROR_NAMES.get(code, "unknown error"))
    if name == "VNYMR":
        try:
            f = [float(a) for a in args]
        except ValueError:
            return "bad VNYMR number"
        if len(f) != 12:
            return "VNYMR needs 12 fields"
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


# ------------------------------------------------------------------ ASCII asynchronous output

#: Register 6, Async Data Output Type (ADOR): which ``$VN...`` sentence the sensor sends by itself,
#: and register 7, Async Data Output Frequency (ADOF), how often (protocols.md §2.2 register table).
ASCII_OUTPUT_TYPE_REGISTER = 6
ASCII_OUTPUT_RATE_REGISTER = 7
#: A factory VN-100 sends VNYMR at 40 Hz on its own until register 6 is written.
FACTORY_ASCII_OUTPUT = 14
FACTORY_ASCII_RATE_HZ = 40
#: The rates register 7 accepts (VN-100 firmware; the same list in several public drivers).
ASCII_OUTPUT_RATES_HZ = (1, 2, 4, 5, 10, 20, 25, 40, 50, 100, 200)
#: Register 6 codes (VectorNav library VNASYNC_* enum); 0 = off.
ASCII_OUTPUT_NAMES: dict[int, str] = {
    0: "off", 1: "VNYPR", 2: "VNQTN", 3: "VNQTM", 4: "VNQTA", 5: "VNQTR", 6: "VNQMA", 7: "VNQAR",
    8: "VNQMR", 9: "VNDCM", 10: "VNMAG", 11: "VNACC", 12: "VNGYR", 13: "VNMAR", 14: "VNYMR",
    15: "VNYCM", 16: "VNYBA", 17: "VNYIA", 18: "VNICM", 19: "VNIMU", 20: "VNGPS", 22: "VNINS",
    252: "VNRAW", 253: "VNCMV", 254: "VNSTV", 255: "VNCOV",
}

# Fixed-width field formats, read off the VNYMR example of protocols.md §2.3 (``+100.949`` yaw,
# ``-00.0049`` Gauss, ``-01.258`` m/s², ``-00.000018`` rad/s); the sentences below are built only
# from those four kinds of field, so their length is known without a capture of each.
_YPR, _MAG, _ACC, _GYR = "{:+08.3f}", "{:+08.4f}", "{:+07.3f}", "{:+010.6f}"
_ASCII_LAYOUT: dict[int, tuple[str, ...]] = {
    1: ("ypr",), 10: ("mag",), 11: ("accel",), 12: ("gyro",),
    13: ("mag", "accel", "gyro"), 14: ("ypr", "mag", "accel", "gyro"),
}
_FORMATS = {"ypr": _YPR, "mag": _MAG, "accel": _ACC, "gyro": _GYR}
Vec3: TypeAlias = tuple[float, float, float]


def ascii_output_sentence(code: int, *, ypr: Vec3 = (0.0, 0.0, 0.0), mag: Vec3 = (0.0, 0.0, 0.0),
                          accel: Vec3 = (0.0, 0.0, 0.0), gyro: Vec3 = (0.0, 0.0, 0.0)) -> bytes:
    """The sentence a sensor with register 6 = ``code`` sends, e.g. ``$VNYMR,...*hh\r\n``.

    Only the types made of yaw/pitch/roll, magnetic, acceleration and angular-rate fields
    (:data:`ASCII_OUTPUT_BYTES`) can be built; other codes raise :class:`Vn100Error`.
    """
    layout = _ASCII_LAYOUT.get(code)
    if layout is None:
        raise Vn100Error(f"no sentence layout for ASCII output type {code!r}")
    vecs = {"ypr": ypr, "mag": mag, "accel": accel, "gyro": gyro}
    fields = [_FORMATS[k].format(v) for k in layout for v in vecs[k]]
    return _ascii_frame(",".join([ASCII_OUTPUT_NAMES[code], *fields]))


#: Bytes of one sentence (``$`` to CR LF) per register-6 code whose layout is known; 0 for off.
#: A value past a field's width (e.g. 100 m/s²) would be longer: these are the nominal sizes.
ASCII_OUTPUT_BYTES: dict[int, int] = {0: 0, **{c: len(ascii_output_sentence(c)) for c in _ASCII_LAYOUT}}


def ascii_output_code(name: str) -> int:
    """Register-6 code of a sentence name (``"VNYMR"`` -> 14, ``"off"`` -> 0)."""
    for code, n in ASCII_OUTPUT_NAMES.items():
        if n == name:
            return code
    raise Vn100Error(f"unknown ASCII output type {name!r}")
