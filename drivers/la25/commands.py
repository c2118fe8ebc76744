"""The actuator command word and its parameters, shared by both profiles.

Why a module of its own: J1939 (Proprietary A data field) and CANopen (RPDO1) carry exactly the same
payload, described by one :class:`~drivers.la25.layout.CommandLayout`, so the command types and their
byte encoding belong to neither profile. :func:`decode_command` sits beside :func:`encode_command`
because the simulator and the capture decoder must read the layout back exactly as it was written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .j1939 import La25Error
from .layout import CommandLayout, FieldSpec, get_field, put_field

__all__ = [
    "ClearError",
    "Command",
    "MoveTo",
    "RunIn",
    "RunOut",
    "Stop",
    "decode_command",
    "encode_command",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class _Params:
    """Optional movement parameters every command frame carries; None sends the layout's default code."""

    current_limit_a: float | None = None
    speed_pct: float | None = None
    soft_start_ms: float | None = None
    soft_stop_ms: float | None = None


@dataclass(frozen=True, slots=True)
class MoveTo(_Params):
    """Run to an absolute position (mm)."""

    position_mm: float


@dataclass(frozen=True, slots=True)
class RunIn(_Params):
    """Retract until stopped or at the inner end stop."""


@dataclass(frozen=True, slots=True)
class RunOut(_Params):
    """Extend until stopped or at the outer end stop (code UNCONFIRMED, see layout.code_run_out)."""


@dataclass(frozen=True, slots=True)
class Stop(_Params):
    """Stop movement."""


@dataclass(frozen=True, slots=True)
class ClearError(_Params):
    """Clear latched errors."""


Command = MoveTo | RunIn | RunOut | Stop | ClearError


def _raw_from_value(name: str, value: object, spec: FieldSpec, upper: float | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise La25Error(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise La25Error(f"{name} must be finite, got {value!r}")
    if v < 0:
        raise La25Error(f"{name} must be >= 0, got {value!r}")
    if upper is not None and v > upper + 1e-9:
        raise La25Error(f"{name}={value!r} exceeds {upper:g}")
    scaled = v / spec.scale
    if not scaled < spec.data_max_raw + 0.5:
        raise La25Error(
            f"{name}={value!r} exceeds the largest encodable value {spec.data_max_raw * spec.scale:g}"
        )
    return round(scaled)


_PARAM_ATTRS: tuple[tuple[str, str, float | None], ...] = (
    ("current_limit", "current_limit_a", None),
    ("speed", "speed_pct", 100.0),
    ("soft_start", "soft_start_ms", None),
    ("soft_stop", "soft_stop_ms", None),
)


def encode_command(layout: CommandLayout, cmd: Command) -> bytes:
    """Encode ``cmd`` into a ``layout.frame_length``-byte data field. Raises La25Error on bad arguments.

    With the default layout: ``MoveTo(180.0)`` -> ``08 07 FB FB FB FB 00 00``; ``Stop()`` ->
    ``03 FB FB FB FB FB 00 00`` (the LA36 CANopen frames of protocols.md §4.3a).
    """
    if not isinstance(layout, CommandLayout):
        raise La25Error(f"layout must be a CommandLayout, got {type(layout).__name__}")
    if isinstance(cmd, MoveTo):
        word = _raw_from_value("position_mm", cmd.position_mm, layout.position, layout.stroke_mm)
    elif isinstance(cmd, RunIn):
        word = layout.code_run_in
    elif isinstance(cmd, RunOut):
        word = layout.code_run_out
    elif isinstance(cmd, Stop):
        word = layout.code_stop
    elif isinstance(cmd, ClearError):
        word = layout.code_clear_error
    else:
        raise La25Error(f"not a LA25 command: {cmd!r}")
    buf = bytearray([layout.pad_byte]) * layout.frame_length
    put_field(buf, layout.position, word, layout.byteorder)
    specs = layout.parameter_fields()
    for field_name, attr, upper in _PARAM_ATTRS:
        spec = specs[field_name]
        value = getattr(cmd, attr)
        if spec is None:
            if value is not None:
                raise La25Error(f"{attr} given but the layout has no '{field_name}' field")
            continue
        if value is None:
            assert spec.default_raw is not None  # enforced by CommandLayout
            raw = spec.default_raw
        else:
            raw = _raw_from_value(attr, value, spec, upper)
        put_field(buf, spec, raw, layout.byteorder)
    return bytes(buf)


def decode_command(layout: CommandLayout, data: bytes) -> Command:
    """Inverse of :func:`encode_command`: what an actuator (or a capture decoder) reads from a command.

    Parameter fields holding their ``default_raw`` (or above ``max_raw``) decode as None. Raises
    La25Error for a short frame or an unknown special code in the position word.
    """
    data = bytes(data)
    if len(data) < layout.frame_length:
        raise La25Error(f"command needs {layout.frame_length} bytes, got {len(data)}")
    bo = layout.byteorder
    word = get_field(data, layout.position, bo)
    params: dict[str, float | None] = {}
    for field_name, attr, _upper in _PARAM_ATTRS:
        spec = layout.parameter_fields()[field_name]
        if spec is None:
            continue
        raw = get_field(data, spec, bo)
        params[attr] = None if raw == spec.default_raw or raw > spec.data_max_raw else raw * spec.scale
    if word <= layout.position.data_max_raw:
        return MoveTo(word * layout.position.scale, **params)
    codes: dict[int, type[RunIn] | type[RunOut] | type[Stop] | type[ClearError]] = {
        layout.code_run_in: RunIn,
        layout.code_run_out: RunOut,
        layout.code_stop: Stop,
        layout.code_clear_error: ClearError,
    }
    cls = codes.get(word)
    if cls is None:
        raise La25Error(f"unknown command code 0x{word:X}")
    return cls(**params)
