"""JSON for every bus message, and its JSON Schema: the recorder's (and the log reader's) codec.

The bus carries frozen stdlib dataclasses (``hal.messages``, ``idrive.records``) and, later,
pydantic models (RPC). Each type gets one pydantic serializer, built on first sight and cached:
about 2–3 µs per message, which is what the recorder may spend on the control path. Bytes go out
as base64 (``contentEncoding: base64``, as Foxglove expects) and NaN as null.

The dataclasses cannot carry a pydantic config (they live in ``hal``, which knows nothing of
pydantic), so each gets a *mirror*: a pydantic dataclass with the same fields and our config,
whose serializer reads the original instance by attribute.
"""

from __future__ import annotations

import base64
import dataclasses
import importlib
import json
import typing
from collections.abc import Callable
from typing import Any

import pydantic
from pydantic import BaseModel, ConfigDict, TypeAdapter

JSON_CONFIG = ConfigDict(ser_json_bytes="base64", val_json_bytes="base64", ser_json_inf_nan="null")


@dataclasses.dataclass(frozen=True)
class TypeCodec:
    """How one message type goes to JSON and back, and its schema as registered in the file."""

    cls: type
    schema_name: str
    schema: bytes
    dump: Callable[[Any], bytes]
    load: Callable[[bytes], Any]

    @property
    def type_path(self) -> str:
        return f"{self.cls.__module__}:{self.cls.__qualname__}"


def _fix_bytes(schema: dict[str, Any]) -> dict[str, Any]:
    """pydantic says ``format: base64url``; Foxglove and the data say standard base64."""
    for prop in schema.get("properties", {}).values():
        if prop.get("format") in ("base64url", "base64"):
            prop.pop("format")
            prop["contentEncoding"] = "base64"
    return schema


def _dataclass_codec(cls: type) -> TypeCodec:
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            spec = dataclasses.field(default=f.default)
        elif f.default_factory is not dataclasses.MISSING:
            spec = dataclasses.field(default_factory=f.default_factory)
        else:
            spec = dataclasses.field()
        fields.append((f.name, hints[f.name], spec))
    mirror = pydantic.dataclasses.dataclass(dataclasses.make_dataclass(cls.__name__, fields), config=JSON_CONFIG)
    ta: TypeAdapter[Any] = TypeAdapter(mirror)
    names = [f.name for f in dataclasses.fields(cls)]
    schema = _fix_bytes(ta.json_schema(mode="serialization"))
    schema["title"] = f"idrive.{cls.__name__}"
    schema["description"] = (cls.__doc__ or "").strip().split("\n\n")[0]

    def load(data: bytes) -> Any:
        m = ta.validate_json(data)
        return cls(**{n: getattr(m, n) for n in names})

    return TypeCodec(cls, f"idrive.{cls.__name__}", json.dumps(schema, separators=(",", ":")).encode(),
                     ta.dump_json, load)


def _model_codec(cls: type[BaseModel]) -> TypeCodec:
    schema = cls.model_json_schema(mode="serialization")
    name = schema.get("title", cls.__name__)
    if "." not in name:
        name = f"idrive.{cls.__name__}"
    ser = cls.__pydantic_serializer__
    return TypeCodec(cls, name, json.dumps(schema, separators=(",", ":")).encode(),
                     lambda m: ser.to_json(m), cls.model_validate_json)


def _fallback_dump(obj: Any) -> bytes:
    def default(o: Any) -> Any:
        if isinstance(o, bytes | bytearray):
            return base64.b64encode(o).decode()
        if dataclasses.is_dataclass(o) and not isinstance(o, type):
            return dataclasses.asdict(o)
        return str(o)

    return json.dumps(obj, default=default).encode()


def _fallback_codec(cls: type) -> TypeCodec:
    schema: dict[str, Any] = {"title": f"idrive.{cls.__name__}"}
    return TypeCodec(cls, f"idrive.{cls.__name__}", json.dumps(schema).encode(), _fallback_dump, json.loads)


_CACHE: dict[type, TypeCodec] = {}


def codec_for(cls: type) -> TypeCodec:
    """The cached codec of a message type (dataclass, pydantic model, or anything JSON-able)."""
    c = _CACHE.get(cls)
    if c is None:
        if dataclasses.is_dataclass(cls):
            c = _dataclass_codec(cls)
        elif isinstance(cls, type) and issubclass(cls, BaseModel):
            c = _model_codec(cls)
        else:
            c = _fallback_codec(cls)
        _CACHE[cls] = c
    return c


def codec_from_path(type_path: str) -> TypeCodec | None:
    """The codec of a type named ``module:qualname`` in a channel's metadata (None if unknown here)."""
    module, _, name = type_path.partition(":")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError):
        return None
    return codec_for(cls)
