"""The bus's dataclasses as protobuf: one compiled encoder per type, its schema, and the way back.

The recorder's default message encoding (``[recorder] encoding = "protobuf"``): a JSON
recording at full rates was 120 MB per field hour, mostly 17-digit text of noisy floats, base64
of raw frames and the same key names in every message. Here each message is the protobuf
encoding of its dataclass, written by one Python function per type (generated like
``idrive.recording.fastjson``'s: attribute reads, then a ``struct.pack`` of the fixed-size fields
with their tags as constants, strings from a cache), no protobuf runtime on the hot path. The
schema is the proto3 message ``idrive.<Type>`` (field numbers in the dataclass's order, from 1),
a self-contained ``FileDescriptorSet`` (``idrive.recording.pbwire``), which Foxglove reads
(schema encoding and message encoding ``protobuf``).

What each Python type becomes: ``float`` a ``double``, except where the source is a float32 (the
VN-100 sends float32: ``ImuSample``'s angles, rates and accelerations are ``float``, exactly the
values the sensor sent); ``int`` ``sint64``; ``bool``; ``str`` and str enums ``string``;
``bytes`` (raw frames: the bytes as read, untouched); ``X | None`` a proto3 ``optional`` (absent
is None); tuples of str or float ``repeated``; ``dict[str, float]`` and ``dict[str, str]`` a
``map<string, double>`` / ``map<string, string>`` (a fault's measured values, a log event's fields: the
values exact, in the dict's order). NaN and infinities are doubles like any other.

Doubles are kept at the precision the JSON encoding keeps (``codec.PRECISION``: 1 µs for times,
0.1 mm for lengths...), on a binary grid no coarser than that decimal step (``(x + C) - C`` with
C = 1.5·2^k rounds to a multiple of 2^(k-52) in two float operations): the low mantissa bits of a
derived value are noise, and as zeros they compress. A float no rule names is written exactly,
and so is every value too large for its grid. Never the raw bytes.

A type with any other field (a dict of anything else, a nested model) has no protobuf codec here
(None) and stays JSON; so do the pydantic models (RPC records). The recorder writes none of those.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import typing
from collections.abc import Callable
from enum import Enum
from typing import Any

from idrive.recording import pbwire as pw
from idrive.recording.codec import precision_for
from idrive.recording.fastjson import _optional

# float32 where the source sends float32 (the value is then exact): "Class.field" or "Class.*"
# float32 where the source sends float32 (the value is then exact), and for the estimator's covariances and
# bias, which no rule rounds and whose seventh digit means nothing: "Class.field"
FLOAT32: frozenset[str] = frozenset({
    "ImuSample.yaw_deg", "ImuSample.pitch_deg", "ImuSample.roll_deg", "ImuSample.rate_x", "ImuSample.rate_y",
    "ImuSample.rate_z", "ImuSample.accel_x", "ImuSample.accel_y", "ImuSample.accel_z",
    "EstimateRecord.k", "EstimateRecord.var_x", "EstimateRecord.cov_xy", "EstimateRecord.var_y",
    "EstimateRecord.cov_x_heading", "EstimateRecord.cov_y_heading", "EstimateRecord.var_heading",
    "EstimateRecord.gyro_bias_dps", "EstimateRecord.gyro_bias_sigma_dps",
})
PACKAGE = "idrive"
MAP_VALUES = {float: pw.DOUBLE, str: pw.STRING}  # dict[str, X] -> map<string, ...>


def grid(ndigits: int) -> tuple[float, float]:
    """(C, limit) for rounding to the binary step 2^-k no coarser than 10^-ndigits: ``(x + C) - C``
    for ``-limit < x < limit``."""
    k = math.ceil(ndigits * math.log2(10))
    c = 1.5 * 2.0 ** (52 - k)
    return c, c / 4


def quantize(x: float, ndigits: int) -> float:
    """``x`` on the grid the encoder writes (for tests and the bench; the encoder inlines it)."""
    c, lim = grid(ndigits)
    return (x + c) - c if -lim < x < lim else x


@dataclasses.dataclass(frozen=True)
class ProtoCodec:
    """How one type goes to protobuf and back, and its schema as the file carries it."""

    cls: type
    schema_name: str  # "idrive.ImuSample"
    schema: bytes  # FileDescriptorSet
    dump: Callable[[Any], bytes]
    proto: pw.ProtoFile

    @property
    def type_path(self) -> str:
        return f"{self.cls.__module__}:{self.cls.__qualname__}"


def _tag_bytes(number: int, wtype: int) -> bytes:
    return pw.tag(number, wtype)


class _Gen:
    """Source of one encoder: fixed-size fields are gathered into runs packed by one struct call."""

    def __init__(self) -> None:
        self.parts: list[str] = []  # expressions, each bytes
        self.fmt = "<"
        self.args: list[str] = []
        self.consts: dict[str, Any] = {}

    def const(self, value: Any) -> str:
        name = f"_k{len(self.consts)}"
        self.consts[name] = value
        return name

    def fixed(self, tag_b: bytes, code: str, expr: str) -> None:
        self.fmt += f"{len(tag_b)}s{code}"
        self.args += [self.const(tag_b), expr]

    def flush(self) -> None:
        if self.args:
            st = self.const(struct.Struct(self.fmt))
            self.parts.append(f"{st}.pack({', '.join(self.args)})")
        self.fmt, self.args = "<", []

    def var(self, expr: str) -> None:
        self.flush()
        self.parts.append(expr)


def _float_expr(var: str, ndigits: int | None) -> str:
    if ndigits is None:
        return var
    c, lim = grid(ndigits)
    return f"(({var} + {c!r}) - {c!r} if {-lim!r} < {var} < {lim!r} else {var})"


def _plan(cls: type) -> list[tuple[str, Any, pw.Field, int | None]] | None:
    """(name, hint, proto field, decimals) per dataclass field; None if a field has no protobuf form here."""
    hints = typing.get_type_hints(cls)
    out = []
    for i, f in enumerate(dataclasses.fields(cls)):
        hint = hints[f.name]
        number = i + 1
        inner = _optional(hint)
        base = inner if inner is not None else hint
        presence = inner is not None
        key = f"{cls.__name__}.{f.name}"
        nd = None
        if base is float:
            ftype = pw.FLOAT if key in FLOAT32 else pw.DOUBLE
            nd = None if ftype == pw.FLOAT else precision_for(cls.__name__, f.name)
            pf = pw.Field(f.name, number, ftype, presence=presence)
        elif base is bool:
            pf = pw.Field(f.name, number, pw.BOOL, presence=presence)
        elif base is int:
            pf = pw.Field(f.name, number, pw.SINT64, presence=presence)
        elif base is str or (isinstance(base, type) and issubclass(base, str) and issubclass(base, Enum)):
            pf = pw.Field(f.name, number, pw.STRING, presence=presence)
        elif base is bytes:
            pf = pw.Field(f.name, number, pw.BYTES, presence=presence)
        elif typing.get_origin(base) is dict and not presence:
            args = typing.get_args(base)
            if len(args) != 2 or args[0] is not str or args[1] not in MAP_VALUES:
                return None
            entry = pw.map_entry(f.name, pw.STRING, MAP_VALUES[args[1]])
            pf = pw.Field(f.name, number, pw.MESSAGE, f".{PACKAGE}.{cls.__name__}.{entry.name}", repeated=True)
        elif typing.get_origin(base) is tuple and not presence:
            args = typing.get_args(base)
            if len(args) != 2 or args[1] is not Ellipsis or args[0] not in (str, float):
                return None
            if args[0] is str:
                pf = pw.Field(f.name, number, pw.STRING, repeated=True)
            else:
                pf = pw.Field(f.name, number, pw.DOUBLE, repeated=True, packed=True)
        else:
            return None
        out.append((f.name, hint, pf, nd))
    return out


def _string(number: int, s: str, cache: dict[str, bytes]) -> bytes:
    """A string field (tag, length, UTF-8), kept in the field's cache (up to 256 distinct values)."""
    if not isinstance(s, str):
        raise TypeError(f"a string field given {type(s).__name__}")
    raw = s.encode("utf-8")
    b = pw.tag(number, 2) + pw.varint(len(raw)) + raw
    if len(cache) < 256:
        cache[s] = b
    return b


_SMALL = tuple(pw.varint(n) for n in range(256))


def _sint(n: int) -> bytes:
    z = (n << 1) ^ (n >> 63) if n < 0 else n << 1
    if z >= 1 << 64:
        raise OverflowError(f"{n} does not fit a sint64")
    return _SMALL[z] if z < 256 else pw.varint(z)


def _bytes(number_tag: bytes, b: bytes) -> bytes:
    n = len(b)
    return number_tag + (_SMALL[n] if n < 128 else pw.varint(n)) + b


def _packed_doubles(number_tag: bytes, v: Any) -> bytes:
    return number_tag + pw.varint(8 * len(v)) + struct.pack(f"<{len(v)}d", *v) if v else b""


_DOUBLE = struct.Struct("<Bd")


def _map_double(number_tag: bytes, d: dict[str, float]) -> bytes:
    """``map<string, double>``: one entry message (key 1, value 2) per item, in the dict's order."""
    out = []
    for k, v in d.items():
        kb = k.encode("utf-8")
        body = b"\x0a" + pw.varint(len(kb)) + kb + _DOUBLE.pack(0x11, v)
        out.append(number_tag + pw.varint(len(body)) + body)
    return b"".join(out)


def _map_string(number_tag: bytes, d: dict[str, str]) -> bytes:
    """``map<string, string>``, likewise."""
    out = []
    for k, v in d.items():
        kb, vb = k.encode("utf-8"), v.encode("utf-8")
        body = b"\x0a" + pw.varint(len(kb)) + kb + b"\x12" + pw.varint(len(vb)) + vb
        out.append(number_tag + pw.varint(len(body)) + body)
    return b"".join(out)


def compile_dump(cls: type, plan: list[tuple[str, Any, pw.Field, int | None]]) -> Callable[[Any], bytes]:
    g = _Gen()
    reads = []
    scope: dict[str, Any] = {"_S": _string, "_sint": _sint, "_bytes": _bytes, "_pd": _packed_doubles,
                             "_md": _map_double, "_ms": _map_string}
    for i, (name, hint, pf, nd) in enumerate(plan):
        var = f"a{i}"
        reads.append(f"    {var} = m.{name}")
        n = pf.number
        if pf.repeated:
            if pf.type == pw.MESSAGE:  # a map: its values decide the entry's value type
                helper = "_md" if typing.get_args(hint)[1] is float else "_ms"
                g.var(f"{helper}({g.const(pw.tag(n, 2))}, {var})")
            elif pf.type == pw.STRING:
                g.var(f"b''.join([_S({n}, x, {{}}) for x in {var}])")
            else:
                g.var(f"_pd({g.const(pw.tag(n, 2))}, {var})")
            continue
        if pf.type in (pw.DOUBLE, pw.FLOAT):
            code = "d" if pf.type == pw.DOUBLE else "f"
            expr = _float_expr(var, nd)
            if pf.presence:
                st = g.const(struct.Struct(f"<{len(pw.tag(n, 1))}s{code}"))
                g.var(f"(b'' if {var} is None else {st}.pack({g.const(pw.tag(n, pw.wire_type(pf.type)))}, "
                      f"{expr}))")
            else:
                g.fixed(pw.tag(n, pw.wire_type(pf.type)), code, expr)
        elif pf.type == pw.BOOL:
            if pf.presence:
                g.var(f"(b'' if {var} is None else {g.const(pw.tag(n, 0))} + (b'\\x01' if {var} else b'\\x00'))")
            else:
                g.fixed(pw.tag(n, 0), "?", f"bool({var})")
        elif pf.type == pw.SINT64:  # 0..127 (flags, counts) from a table of tag + varint
            t = g.const(pw.tag(n, 0))
            small = g.const(tuple(pw.tag(n, 0) + pw.varint(2 * i) for i in range(128)))
            expr = f"({small}[{var}] if 0 <= {var} < 128 else {t} + _sint({var}))"
            g.var(f"(b'' if {var} is None else {expr})" if pf.presence else expr)
        elif pf.type == pw.STRING:  # device names, kinds: cached with their tag and length
            cache = g.const({})
            expr = f"({cache}.get({var}) or _S({n}, {var}, {cache}))"
            g.var(f"(b'' if {var} is None else {expr})" if pf.presence else expr)
        elif pf.type == pw.BYTES:
            t = g.const(pw.tag(n, 2))
            g.var(f"(b'' if {var} is None else _bytes({t}, {var}))" if pf.presence else f"_bytes({t}, {var})")
    g.flush()
    scope.update(g.consts)
    body = " + ".join(g.parts) if g.parts else "b''"
    src = "def dump(m):\n" + "\n".join(reads) + f"\n    return {body}\n"
    exec(compile(src, f"<pbcodec {cls.__qualname__}>", "exec"), scope)
    fn: Callable[[Any], bytes] = scope["dump"]
    return fn


def _message(cls: type, plan: list[tuple[str, Any, pw.Field, int | None]]) -> pw.Msg:
    entries = tuple(pw.map_entry(name, pw.STRING, MAP_VALUES[typing.get_args(hint)[1]])
                    for name, hint, pf, _d in plan if pf.type == pw.MESSAGE)
    return pw.Msg(cls.__name__, tuple(pf for _n, _h, pf, _d in plan),
                  description=(cls.__doc__ or "").strip().split("\n\n")[0], nested=entries)


_CACHE: dict[type, ProtoCodec | None] = {}


def proto_codec_for(cls: type) -> ProtoCodec | None:
    """The cached protobuf codec of a dataclass (None: a field with no protobuf form here; stays JSON)."""
    if cls in _CACHE:
        return _CACHE[cls]
    codec = None
    if dataclasses.is_dataclass(cls) and isinstance(cls, type):
        plan = _plan(cls)
        if plan is not None:
            pf = pw.ProtoFile(f"{PACKAGE}/{cls.__name__}.proto", PACKAGE, (_message(cls, plan),))
            codec = ProtoCodec(cls, f"{PACKAGE}.{cls.__name__}", pw.descriptor_set(pf), compile_dump(cls, plan), pf)
    _CACHE[cls] = codec
    return codec


# ---- the way back ------------------------------------------------------------------------------------
def _zero(hint: Any) -> Any:
    inner = _optional(hint)
    if inner is not None:
        return None
    if hint is float:
        return 0.0
    if hint is int:
        return 0
    if hint is bool:
        return False
    if hint is bytes:
        return b""
    if typing.get_origin(hint) is tuple:
        return ()
    if typing.get_origin(hint) is dict:
        return {}
    return ""


_BUILDERS: dict[type, list[tuple[str, Callable[[Any], Any] | None, bool, Any]]] = {}


def _builder(cls: type) -> list[tuple[str, Callable[[Any], Any] | None, bool, Any]]:
    """Per field of ``cls``: (name, conversion of a decoded value or None, has a default, the zero if not)."""
    b = _BUILDERS.get(cls)
    if b is None:
        hints = typing.get_type_hints(cls)
        b = []
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            base = _optional(hint) or hint
            conv: Callable[[Any], Any] | None = None
            if typing.get_origin(base) is tuple:
                conv = tuple
            elif typing.get_origin(base) is dict:
                conv = dict
            elif isinstance(base, type) and issubclass(base, Enum):
                conv = base
            has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            b.append((f.name, conv, has_default, _zero(hint)))
        _BUILDERS[cls] = b
    return b


def to_dataclass(cls: type, d: dict[str, Any]) -> Any:
    """A decoded message (``pbwire.decode``'s dict) as today's ``cls``, by field name: a field the file
    does not have takes the class's default (or the protobuf zero; None where optional), a field the
    class no longer has is dropped. ``TypeError``/``ValueError`` if the values do not fit."""
    kw: dict[str, Any] = {}
    for name, conv, has_default, zero in _builder(cls):
        if name in d:
            v = d[name]
            kw[name] = v if conv is None else conv(v)
        elif not has_default:
            kw[name] = zero
    return cls(**kw)


def is_float32(cls_name: str, field_name: str) -> bool:
    return f"{cls_name}.{field_name}" in FLOAT32


__all__ = ["FLOAT32", "ProtoCodec", "grid", "is_float32", "proto_codec_for", "quantize", "to_dataclass"]
