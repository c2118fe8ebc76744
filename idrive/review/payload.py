"""A recorded message's payload back to a value, whatever its encoding: JSON (every recording made
before the protobuf encoding, and ``[recorder] encoding = "json"``) or protobuf (``idrive.recording.pbcodec``).

A protobuf payload is decoded by the schema the file carries (``pbwire``), not by today's classes,
so an older recording reads by its own field numbers; a channel that names its Python type
(``python_type``) comes back as that dataclass, by field name (``pbcodec.to_dataclass``), else as
the dict. Foxglove's ``google.protobuf.Timestamp`` reads as ``{"sec", "nsec"}``, as Foxglove shows
it and as the JSON recordings have it, so one reader serves both (``pose_from_foxglove``...).

``as_json`` is the payload as the JSON recordings have it (``log export``): bytes as base64, NaN
and infinities as null, float32 fields at their shortest float32 digits.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import struct
from typing import Any

from mcap.records import Channel, Schema

from idrive.recording import pbwire
from idrive.recording.codec import TypeCodec, codec_from_path
from idrive.recording.pbcodec import to_dataclass

PROTOBUF = "protobuf"


class _Proto:
    """One protobuf channel: its schema parsed once, its root message and the float32 fields of it."""

    def __init__(self, schema: Schema) -> None:
        self.schemas = pbwire.parse_descriptor_set(schema.data)
        self.name = schema.name
        self.timestamps = {n for n, ms in self.schemas.items() for f in ms.fields.values()
                           if f.type_name == ".google.protobuf.Timestamp"}

    def decode(self, data: bytes) -> dict[str, Any]:
        d = pbwire.decode(self.schemas, self.name, data)
        return _times(d)


def _times(d: Any) -> Any:
    if isinstance(d, dict):
        if set(d) <= {"seconds", "nanos"} and d:
            return {"sec": d.get("seconds", 0), "nsec": d.get("nanos", 0)}
        return {k: _times(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_times(v) for v in d]
    return d


class Decoder:
    """Payloads back to the daemon's types where the channel names one, else plain dicts (either encoding)."""

    def __init__(self) -> None:
        self._codecs: dict[int, TypeCodec | None] = {}
        self._protos: dict[int, _Proto | None] = {}

    def _codec(self, ch: Channel) -> TypeCodec | None:
        if ch.id in self._codecs:
            return self._codecs[ch.id]
        path = ch.metadata.get("python_type")
        codec = self._codecs[ch.id] = codec_from_path(path) if path else None
        return codec

    def _proto(self, ch: Channel, schema: Schema | None) -> _Proto | None:
        if ch.id not in self._protos:
            try:
                self._protos[ch.id] = _Proto(schema) if schema is not None else None
            except pbwire.WireError:
                self._protos[ch.id] = None
        return self._protos[ch.id]

    def _decoded(self, ch: Channel, data: bytes, schema: Schema | None) -> tuple[_Proto | None, dict[str, Any]]:
        """A protobuf payload as a dict by its schema; (None, why) where it cannot be read: a bad message
        is reported where it sits, never the end of the read."""
        proto = self._proto(ch, schema)
        if proto is None:
            return None, {"undecodable": f"protobuf channel {ch.topic} without a readable schema", "bytes": len(data)}
        try:
            return proto, proto.decode(data)
        except (pbwire.WireError, UnicodeDecodeError) as exc:
            return None, {"undecodable": str(exc), "bytes": len(data)}

    def __call__(self, ch: Channel, data: bytes, schema: Schema | None = None) -> Any:
        codec = self._codec(ch)
        if ch.message_encoding == PROTOBUF:
            proto, d = self._decoded(ch, data, schema)
            if proto is None:
                return d
            if codec is not None and dataclasses.is_dataclass(codec.cls):
                try:
                    return to_dataclass(codec.cls, d)
                except (TypeError, ValueError):
                    return d
            return d
        if codec is not None:
            try:
                return codec.load(data)
            except Exception:
                return json.loads(data)
        return json.loads(data)

    def as_json(self, ch: Channel, data: bytes, schema: Schema | None = None) -> Any:
        """The payload as a JSON recording has it (a dict; nothing the JSON encoder would refuse)."""
        if ch.message_encoding != PROTOBUF:
            return json.loads(data)
        proto, d = self._decoded(ch, data, schema)
        if proto is None:
            return d
        root = proto.schemas.get(proto.name)
        f32 = {f.name for f in root.fields.values() if f.type == pbwire.FLOAT} if root is not None else set()
        return {k: _jsonable(v, k in f32) for k, v in _ordered(d, root).items()}


def _ordered(d: dict[str, Any], root: pbwire.MsgSchema | None) -> dict[str, Any]:
    """The fields in the schema's order (the dataclass's), as the JSON has them."""
    if root is None:
        return d
    names = [f.name for _n, f in sorted(root.fields.items())]
    return {n: d[n] for n in names if n in d} | {k: v for k, v in d.items() if k not in names}


_F32 = struct.Struct("<f")


def f32_short(v: float) -> float:
    """The shortest decimal that is the same float32 as ``v`` (a float32 value widened to a double)."""
    for digits in range(6, 10):
        x = float(f"{v:.{digits}g}")
        if _F32.unpack(_F32.pack(x))[0] == v:
            return x
    return v


def _jsonable(v: Any, f32: bool = False) -> Any:
    if isinstance(v, float):
        if not math.isfinite(v):
            return None
        return f32_short(v) if f32 else v
    if isinstance(v, bytes):
        return base64.b64encode(v).decode("ascii")
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_jsonable(x, f32) for x in v]
    return v
