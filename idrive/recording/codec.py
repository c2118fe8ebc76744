"""JSON for every bus message, and its JSON Schema: the recorder's (and the log reader's) codec.

The bus carries frozen stdlib dataclasses (``hal.messages``, ``idrive.control.records``) and, later,
pydantic models (RPC). Each type gets one pydantic serializer, built on first sight and cached:
about 2–3 µs per message (4 µs for an IMU sample with its ten rounded floats), which is what
the recorder may spend on the control path. Bytes go out as base64 (``contentEncoding: base64``,
as Foxglove expects) and NaN as null (read back as NaN), which the schemas say: every number is
``"type": ["number", "null"]``.

The dataclasses cannot carry a pydantic config (they live in ``hal``, which knows nothing of
pydantic), so each gets a *mirror*: a pydantic dataclass with the same fields and our config,
whose serializer reads the original instance by attribute.

Floats are written at the precision of their quantity, not at float64's 17 digits: noise digits
are most of a recording's bytes and do not compress. The unit is in the field's name (the house
convention: ``position_m``, ``yaw_deg``, ``motor_amps``...), so the rule goes by name
(``precision_for``, table ``PRECISION``): times 1 µs; lengths 0.1 mm (``_m`` 4 decimals, ``_mm``
1); speeds 0.1 mm/s; angles 0.001° (and rates 1e-5 rad/s, about 0.0006 °/s); currents 1 mA;
volts 1 mV; power 1 mW; energy 0.01 mWh; charge 1 µAh; state of charge 1e-6; temperatures
0.01 °C; setpoints (-1..1) 1e-4; accelerations 1e-4 m/s². Each is finer than what the sensor
reports (Roboteq currents in 0.1 A, LA25 positions in 0.1 mm) and than any decision the daemon
takes.
A float field no rule names is written exactly. The JSON Schema says the precision of each
rounded field (``description``).
"""

from __future__ import annotations

import base64
import dataclasses
import importlib
import json
import math
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any

import pydantic
from pydantic import BaseModel, BeforeValidator, ConfigDict, PlainSerializer, TypeAdapter

from idrive.recording.fastjson import compile_dump, with_fallback

JSON_CONFIG = ConfigDict(ser_json_bytes="base64", val_json_bytes="base64", ser_json_inf_nan="null")

# Decimals kept, by field name: "Class.field" first, then the exact name, then the longest suffix.
PRECISION: dict[str, int] = {
    # exact names
    "t": 6, "t_start": 6, "wall_unix": 6,  # s
    "amps": 3, "volts": 3,  # A, V
    "soc": 6,  # fraction
    "line_ox": 4, "line_oy": 4,  # m
    "rate_x": 5, "rate_y": 5, "rate_z": 5,  # rad/s
    "accel_x": 4, "accel_y": 4, "accel_z": 4,  # m/s²
    "SlideTelemetry.command": 4, "SlideCommand.value": 4,  # setpoint -1..1
    # suffixes
    "_s": 6, "_m": 4, "_mm": 1, "_mps": 4, "_deg": 3, "_rad": 5,
    "_a": 3, "_amps": 3, "_v": 3, "_volts": 3, "_w": 3, "_wh": 5, "_ah": 6,
    "_c": 2, "_pct": 2, "_h": 4, "_cycles": 2,
}
_SUFFIXES = sorted((k for k in PRECISION if k.startswith("_")), key=len, reverse=True)


def precision_for(cls_name: str, field: str) -> int | None:
    """Decimals to keep for a float field, or None: written exactly."""
    for key in (f"{cls_name}.{field}", field):
        if key in PRECISION:
            return PRECISION[key]
    for suffix in _SUFFIXES:
        if field.endswith(suffix):
            return PRECISION[suffix]
    return None


def _rounded(hint: Any, ndigits: int) -> Any:
    """``hint`` (float or float | None) serialized to JSON rounded to ``ndigits`` decimals."""
    if hint is float:
        return Annotated[float, PlainSerializer(lambda v: round(v, ndigits), return_type=float, when_used="json")]
    return Annotated[hint, PlainSerializer(lambda v: v if v is None else round(v, ndigits),
                                           return_type=float | None, when_used="json")]


def _null_is_nan(v: Any) -> Any:
    return math.nan if v is None else v


def _float_hint(hint: Any) -> bool:
    return hint is float or (typing.get_origin(hint) in (typing.Union, types.UnionType)
                             and set(typing.get_args(hint)) == {float, type(None)})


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


def _nan_is_null(schema: dict[str, Any]) -> dict[str, Any]:
    """Every number in ``schema`` may also be null: that is how NaN and infinity are written
    (``ser_json_inf_nan="null"``: JSON has no NaN), e.g. a state of charge not yet known. The schema
    says so, so a reader that checks payloads against it (Foxglove, ``jsonschema``) accepts the file."""

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if node.get("type") == "number":
                node["type"] = ["number", "null"]
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(schema)
    return schema


def _dataclass_codec(cls: type) -> TypeCodec:
    hints = typing.get_type_hints(cls)
    fields = []
    kept: dict[str, int] = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            spec = dataclasses.field(default=f.default)
        elif f.default_factory is not dataclasses.MISSING:
            spec = dataclasses.field(default_factory=f.default_factory)
        else:
            spec = dataclasses.field()
        hint = hints[f.name]
        plain_float = hint is float
        ndigits = precision_for(cls.__name__, f.name) if _float_hint(hint) else None
        if ndigits is not None:
            kept[f.name] = ndigits
            hint = _rounded(hint, ndigits)
        if plain_float:  # NaN (and inf) went out as null: they come back as NaN, not as a failed load
            hint = Annotated[hint, BeforeValidator(_null_is_nan)]
        fields.append((f.name, hint, spec))
    mirror = pydantic.dataclasses.dataclass(dataclasses.make_dataclass(cls.__name__, fields), config=JSON_CONFIG)
    ta: TypeAdapter[Any] = TypeAdapter(mirror)
    names = [f.name for f in dataclasses.fields(cls)]
    schema = _nan_is_null(_fix_bytes(ta.json_schema(mode="serialization")))
    for name, ndigits in kept.items():
        schema["properties"][name]["description"] = f"rounded to {10.0 ** -ndigits:.{ndigits}f}"
    schema["title"] = f"idrive.{cls.__name__}"
    schema["description"] = (cls.__doc__ or "").strip().split("\n\n")[0]

    def load(data: bytes) -> Any:
        m = ta.validate_json(data)
        return cls(**{n: getattr(m, n) for n in names})

    fast = compile_dump(cls, kept)  # the same JSON without pydantic on the hot path (idrive.recording.fastjson)
    dump = ta.dump_json if fast is None else with_fallback(fast, ta.dump_json)
    return TypeCodec(cls, f"idrive.{cls.__name__}", json.dumps(schema, separators=(",", ":")).encode(),
                     dump, load)


def _model_codec(cls: type[BaseModel]) -> TypeCodec:
    schema = cls.model_json_schema(mode="serialization")
    if cls.model_config.get("allow_inf_nan", True) and cls.model_config.get("ser_json_inf_nan", "null") == "null":
        schema = _nan_is_null(schema)  # a model that may hold NaN writes it as null too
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
