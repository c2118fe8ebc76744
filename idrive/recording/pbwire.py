"""Protocol Buffers on the wire, without the protobuf runtime: varints, schemas, and a decoder driven by a schema.

A recording's protobuf channels (``idrive.recording.pbcodec``) carry their schema as MCAP wants
it for Foxglove: a serialized ``google.protobuf.FileDescriptorSet`` (schema encoding
``protobuf``), self-contained (every file a message refers to is in the set). That set is itself
protobuf, so this module writes it from a small description (``Msg``, ``Field``) with the same
few wire rules it uses for the messages, and reads it back (``parse_descriptor_set``) to decode a
file's messages by the schema the file carries, not by today's classes: a recording made by an
older version decodes by its own field numbers and names. ``tests/test_pbwire.py`` checks the sets
against the ``protobuf`` package's own parser and these decoders against its messages.

Only what the recorder writes is covered: proto2/proto3 scalars, strings, bytes, enums, nested
messages, repeated (packed or not), maps (a repeated ``XEntry`` message marked ``map_entry``, as protoc
writes them; decoded to a dict). Groups are not; unknown fields are skipped.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

# FieldDescriptorProto.Type
DOUBLE, FLOAT, INT64, UINT64, INT32, FIXED64, FIXED32, BOOL, STRING = 1, 2, 3, 4, 5, 6, 7, 8, 9
MESSAGE, BYTES, UINT32, ENUM, SFIXED32, SFIXED64, SINT32, SINT64 = 11, 12, 13, 14, 15, 16, 17, 18
OPTIONAL, REPEATED = 1, 3  # labels

VARINT_TYPES = frozenset({INT64, UINT64, INT32, BOOL, UINT32, ENUM, SINT32, SINT64})
FIXED64_TYPES = frozenset({DOUBLE, FIXED64, SFIXED64})
FIXED32_TYPES = frozenset({FLOAT, FIXED32, SFIXED32})
LEN_TYPES = frozenset({STRING, BYTES, MESSAGE})


class WireError(ValueError):
    """Bytes that are not a protobuf message of the schema given (truncated, a bad tag...)."""


def wire_type(ftype: int, packed: bool = False) -> int:
    if packed or ftype in LEN_TYPES:
        return 2
    if ftype in VARINT_TYPES:
        return 0
    if ftype in FIXED64_TYPES:
        return 1
    if ftype in FIXED32_TYPES:
        return 5
    raise ValueError(f"unsupported field type {ftype}")


def varint(n: int) -> bytes:
    """``n`` (>= 0, < 2**64) as a base-128 varint."""
    if n < 0x80:
        return bytes((n,))
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def zigzag(n: int) -> int:
    return (n << 1) ^ (n >> 63) if n < 0 else n << 1


def unzigzag(n: int) -> int:
    return (n >> 1) ^ -(n & 1)


def tag(number: int, wtype: int) -> bytes:
    return varint((number << 3) | wtype)


def length_delimited(number: int, payload: bytes) -> bytes:
    return tag(number, 2) + varint(len(payload)) + payload


def read_varint(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    n = len(buf)
    while True:
        if pos >= n:
            raise WireError("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift >= 70:
            raise WireError("varint longer than 10 bytes")


def iter_fields(buf: bytes | memoryview) -> Iterable[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of each field: an int for varints and fixed, bytes for length-delimited."""
    pos, n = 0, len(buf)
    while pos < n:
        key, pos = read_varint(buf, pos)
        number, wt = key >> 3, key & 7
        value: Any
        if number == 0:
            raise WireError("field number 0")
        if wt == 0:
            value, pos = read_varint(buf, pos)
        elif wt == 1:
            if pos + 8 > n:
                raise WireError("truncated 64-bit field")
            value = bytes(buf[pos:pos + 8])
            pos += 8
        elif wt == 2:
            size, pos = read_varint(buf, pos)
            if pos + size > n:
                raise WireError("truncated length-delimited field")
            value = bytes(buf[pos:pos + size])
            pos += size
        elif wt == 5:
            if pos + 4 > n:
                raise WireError("truncated 32-bit field")
            value = bytes(buf[pos:pos + 4])
            pos += 4
        else:
            raise WireError(f"unsupported wire type {wt}")
        yield number, wt, value


# ---- schemas -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Field:
    name: str
    number: int
    type: int
    type_name: str = ""  # ".pkg.Message" or ".pkg.Enum" for MESSAGE and ENUM
    repeated: bool = False
    packed: bool = False
    presence: bool = False  # proto3 ``optional``: absent means unset (None), not zero


@dataclass(frozen=True)
class Enum:
    name: str
    values: tuple[tuple[str, int], ...]


@dataclass(frozen=True)
class Msg:
    """One message type of a .proto file: its fields, and the enums and messages nested in it (a map's
    ``XEntry``, with ``map_entry``: what protoc writes for ``map<K, V> x``, and what protobuf's own
    parser and Foxglove then read as a map)."""

    name: str
    fields: tuple[Field, ...]
    enums: tuple[Enum, ...] = ()
    description: str = ""
    nested: tuple[Msg, ...] = ()
    map_entry: bool = False


def map_entry(field_name: str, key_type: int, value_type: int) -> Msg:
    """The nested ``XEntry`` message of ``map<K, V> field_name`` (``values`` -> ``ValuesEntry``)."""
    name = "".join(part[:1].upper() + part[1:] for part in field_name.split("_")) + "Entry"
    return Msg(name, (Field("key", 1, key_type), Field("value", 2, value_type)), map_entry=True)


@dataclass(frozen=True)
class ProtoFile:
    name: str  # "idrive/ImuSample.proto"
    package: str
    messages: tuple[Msg, ...]
    dependencies: tuple[ProtoFile, ...] = ()
    syntax: str = "proto3"

    def all_files(self) -> list[ProtoFile]:
        """This file and everything it depends on, dependencies first, each once."""
        out: list[ProtoFile] = []
        seen: set[str] = set()

        def visit(f: ProtoFile) -> None:
            if f.name in seen:
                return
            seen.add(f.name)
            for d in f.dependencies:
                visit(d)
            out.append(f)

        visit(self)
        return out


def _field_proto(f: Field, oneof_index: int | None) -> bytes:
    out = length_delimited(1, f.name.encode()) + tag(3, 0) + varint(f.number)
    out += tag(4, 0) + varint(REPEATED if f.repeated else OPTIONAL) + tag(5, 0) + varint(f.type)
    if f.type_name:
        out += length_delimited(6, f.type_name.encode())
    if f.packed:
        out += length_delimited(8, tag(2, 0) + varint(1))  # FieldOptions.packed = true
    if oneof_index is not None:
        out += tag(9, 0) + varint(oneof_index)
    # No json_name: protobufjs (Foxglove's reader) names the fields by it when present, camelCase, and
    # Foxglove's panels and layouts want the .proto names (frame_id, yaw_deg), as the JSON recordings have them.
    if oneof_index is not None:
        out += tag(17, 0) + varint(1)  # proto3_optional
    return out


def _enum_proto(e: Enum) -> bytes:
    out = length_delimited(1, e.name.encode())
    for vname, number in e.values:
        out += length_delimited(2, length_delimited(1, vname.encode()) + tag(2, 0) + varint(number))
    return out


def _message_proto(m: Msg) -> bytes:
    out = length_delimited(1, m.name.encode())
    oneofs: list[str] = []
    for f in m.fields:
        idx = None
        if f.presence:
            idx = len(oneofs)
            oneofs.append(f"_{f.name}")  # the synthetic oneof protoc makes for a proto3 ``optional``
        out += length_delimited(2, _field_proto(f, idx))
    for nm in m.nested:
        out += length_delimited(3, _message_proto(nm))
    for e in m.enums:
        out += length_delimited(4, _enum_proto(e))
    if m.map_entry:
        out += length_delimited(7, tag(7, 0) + varint(1))  # MessageOptions.map_entry = true
    for name in oneofs:
        out += length_delimited(8, length_delimited(1, name.encode()))
    return out


def file_proto(f: ProtoFile) -> bytes:
    out = length_delimited(1, f.name.encode()) + length_delimited(2, f.package.encode())
    for d in f.dependencies:
        out += length_delimited(3, d.name.encode())
    for m in f.messages:
        out += length_delimited(4, _message_proto(m))
    return out + length_delimited(12, f.syntax.encode())


def descriptor_set(f: ProtoFile) -> bytes:
    """The serialized FileDescriptorSet of ``f`` and its dependencies (what Foxglove reads as the schema)."""
    return b"".join(length_delimited(1, file_proto(x)) for x in f.all_files())


# ---- reading a schema back ---------------------------------------------------------------------
@dataclass
class MsgSchema:
    """A message type as a file's schema has it: fields by number, and the enums it may refer to."""

    full_name: str
    fields: dict[int, Field] = field(default_factory=dict)
    map_entry: bool = False  # a map's key/value pair: decoded into a dict of the map field
    plan: dict[int, tuple[Field, int, Any]] | None = field(default=None, repr=False)  # decode's, built on first use


def _text(v: bytes) -> str:
    return v.decode("utf-8", "replace")


def parse_descriptor_set(data: bytes) -> dict[str, MsgSchema]:
    """Every message type in a serialized FileDescriptorSet, by full name (``foxglove.Pose``);
    ``WireError`` if it is not one."""
    out: dict[str, MsgSchema] = {}
    for number, _wt, fdp in iter_fields(data):
        if number != 1:
            continue
        package = ""
        messages: list[bytes] = []
        for n, _w, v in iter_fields(fdp):
            if n == 2:
                package = _text(v)
            elif n == 4:
                messages.append(v)
        for m in messages:
            _parse_message(m, package, out)
    return out


def _parse_message(data: bytes, scope: str, out: dict[str, MsgSchema]) -> None:
    name = ""
    entry = False
    fields: list[bytes] = []
    nested: list[bytes] = []
    for n, _w, v in iter_fields(data):
        if n == 1:
            name = _text(v)
        elif n == 2:
            fields.append(v)
        elif n == 3:
            nested.append(v)
        elif n == 7:  # MessageOptions
            entry = any(k == 7 and val for k, _ww, val in iter_fields(v))
    full = f"{scope}.{name}" if scope else name
    ms = out[full] = MsgSchema(full, map_entry=entry)
    for fp in fields:
        fname, number, label, ftype, tname, packed, opt = "", 0, OPTIONAL, 0, "", False, False
        for n, _w, v in iter_fields(fp):
            if n == 1:
                fname = _text(v)
            elif n == 3:
                number = v
            elif n == 4:
                label = v
            elif n == 5:
                ftype = v
            elif n == 6:
                tname = _text(v)
            elif n == 8:
                packed = any(k == 2 and val for k, _ww, val in iter_fields(v))
            elif n == 17:
                opt = bool(v)
        ms.fields[number] = Field(fname, number, ftype, tname, label == REPEATED, packed, opt)
    for nd in nested:
        _parse_message(nd, full, out)


# ---- decoding by a schema ------------------------------------------------------------------------
_F64 = struct.Struct("<d")
_F32 = struct.Struct("<f")
_I64 = struct.Struct("<q")
_U64 = struct.Struct("<Q")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_FIXED = {DOUBLE: _F64, FLOAT: _F32, FIXED64: _U64, SFIXED64: _I64, FIXED32: _U32, SFIXED32: _I32}
_SIZES = {DOUBLE: 8, FLOAT: 4, FIXED64: 8, SFIXED64: 8, FIXED32: 4, SFIXED32: 4}


def _scalar(ftype: int, raw: Any) -> Any:
    if ftype in _FIXED:
        return _FIXED[ftype].unpack(raw)[0]
    if ftype in (SINT64, SINT32):
        return unzigzag(raw)
    if ftype == BOOL:
        return bool(raw)
    if ftype in (INT64, INT32, ENUM):
        return raw - (1 << 64) if raw >= 1 << 63 else raw
    if ftype == STRING:
        return raw.decode("utf-8")
    return raw  # UINT64, UINT32, BYTES


def _packed(ftype: int, raw: bytes) -> list[Any]:
    if ftype in _FIXED:
        size = _SIZES[ftype]
        if len(raw) % size:
            raise WireError("packed field of a bad length")
        return [v[0] for v in _FIXED[ftype].iter_unpack(raw)]
    out, pos = [], 0
    while pos < len(raw):
        v, pos = read_varint(raw, pos)
        out.append(_scalar(ftype, v))
    return out


_UNPACK = {DOUBLE: _F64.unpack_from, FLOAT: _F32.unpack_from, FIXED64: _U64.unpack_from,
           SFIXED64: _I64.unpack_from, FIXED32: _U32.unpack_from, SFIXED32: _I32.unpack_from}


def zero(f: Field) -> Any:
    """The proto3 default of a scalar or message field (what an absent field means)."""
    if f.type in (DOUBLE, FLOAT):
        return 0.0
    if f.type == STRING:
        return ""
    if f.type == BYTES:
        return b""
    if f.type == BOOL:
        return False
    if f.type == MESSAGE:
        return {}
    return 0


def _map_zeros(schemas: dict[str, MsgSchema], type_name: str) -> tuple[Any, Any] | None:
    """(key's default, value's default) if ``type_name`` is a map's entry, else None."""
    entry = schemas.get(type_name.lstrip("."))
    if entry is None or not entry.map_entry:
        return None
    k, v = entry.fields.get(1), entry.fields.get(2)
    return (zero(k) if k is not None else "", zero(v) if v is not None else 0)


def _plan(schemas: dict[str, MsgSchema], name: str) -> dict[int, tuple[Field, int, Any]]:
    """key (number << 3 | wire type) -> (field, how: 0 varint 1 fixed 2 bytes/str 3 message 4 packed 5 a map's
    entry, unpacker (for 5: the key's and the value's defaults))."""
    ms = schemas.get(name)
    if ms is None:
        raise WireError(f"no message type {name!r} in the schema")
    plan = ms.plan
    if plan is None:
        plan = {}
        for f in ms.fields.values():
            wt = wire_type(f.type)
            if f.type == MESSAGE:
                zeros = _map_zeros(schemas, f.type_name) if f.repeated else None
                plan[(f.number << 3) | 2] = (f, 3, None) if zeros is None else (f, 5, zeros)
            elif wt == 2:
                plan[(f.number << 3) | 2] = (f, 2, None)
            else:
                plan[(f.number << 3) | wt] = (f, 0 if wt == 0 else 1, _UNPACK.get(f.type))
                if f.repeated:
                    plan[(f.number << 3) | 2] = (f, 4, None)
        ms.plan = plan
    return plan


def decode(schemas: dict[str, MsgSchema], name: str, data: bytes) -> dict[str, Any]:
    """A message of type ``name`` (full name, no leading dot) as a dict of the fields present
    (repeated fields as lists, maps as dicts, nested messages as dicts, enums as numbers); unknown fields
    skipped; ``WireError`` for bytes that are not such a message."""
    plan = _plan(schemas, name)
    out: dict[str, Any] = {}
    buf = data
    pos, n = 0, len(buf)
    try:
        while pos < n:
            key = buf[pos]
            if key < 0x80:
                pos += 1
            else:
                key, pos = read_varint(buf, pos)
            entry = plan.get(key)
            wt = key & 7
            if entry is None:  # unknown: skip it by its wire type
                if key >> 3 == 0:
                    raise WireError("field number 0")
                if wt == 0:
                    _v, pos = read_varint(buf, pos)
                elif wt == 1:
                    pos += 8
                elif wt == 5:
                    pos += 4
                elif wt == 2:
                    size, pos = read_varint(buf, pos)
                    pos += size
                else:
                    raise WireError(f"unsupported wire type {wt}")
                if pos > n:
                    raise WireError("truncated field")
                continue
            f, how, unpack = entry
            value: Any
            if how == 1:
                size = 8 if wt == 1 else 4
                if pos + size > n:
                    raise WireError("truncated fixed-size field")
                value = unpack(buf, pos)[0]
                pos += size
            elif how == 0:
                b = buf[pos] if pos < n else 0x80
                if b < 0x80:
                    raw, pos = b, pos + 1
                else:
                    raw, pos = read_varint(buf, pos)
                value = _scalar(f.type, raw)
            else:
                size = buf[pos] if pos < n else 0x80
                if size < 0x80:
                    pos += 1
                else:
                    size, pos = read_varint(buf, pos)
                end = pos + size
                if end > n:
                    raise WireError("truncated length-delimited field")
                chunk = buf[pos:end]
                pos = end
                if how == 3:
                    value = decode(schemas, f.type_name.lstrip("."), chunk)
                elif how == 4:
                    out.setdefault(f.name, []).extend(_packed(f.type, chunk))
                    continue
                elif how == 5:  # a map's entry: the last value of a key wins, as in protobuf
                    e = decode(schemas, f.type_name.lstrip("."), chunk)
                    out.setdefault(f.name, {})[e.get("key", unpack[0])] = e.get("value", unpack[1])
                    continue
                elif f.type == STRING:
                    value = chunk.decode("utf-8")
                elif f.type == BYTES:
                    value = bytes(chunk)
                else:
                    raise WireError(f"{name}.{f.name}: length-delimited, the schema says type {f.type}")
            if f.repeated:
                out.setdefault(f.name, []).append(value)
            else:
                out[f.name] = value
    except IndexError:
        raise WireError("truncated message") from None
    return out
