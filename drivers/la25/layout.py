"""Payload layouts for LINAK TECHLINE actuator commands and feedback (pydantic v2).

The LA25-on-CAN byte tables are NOT public (protocols.md §4.1, §5). Every byte offset, width, scale and
special code therefore lives in these models; the defaults are the closest *confirmed* LINAK layouts
(protocols.md §4.3/§4.4) and must be verified on hardware:

Command (J1939 Proprietary A data field / CANopen RPDO1), from the public LA36 CANopen node (§4.3a):

==========  =====================================================================================
bytes 0-1   position word, uint16 LE: 0..0xFAFF = target, 0.1 mm/bit (scale UNCONFIRMED for CAN);
            0xFB00 clear error, 0xFB01 run out (UNCONFIRMED, by analogy), 0xFB02 run in, 0xFB03 stop
byte 2      current limit, 0.25 A/bit (scale from LA25 IO-Link, UNCONFIRMED on CAN), 0xFB = default
byte 3      speed, 0.5 %/bit (LA25 IO-Link; Ewellix uses 1 %/bit — UNCONFIRMED), 0xFB = default
byte 4      soft start, 0xFB = default; 50 ms/bit is an UNCONFIRMED placeholder scale
byte 5      soft stop,  0xFB = default; 50 ms/bit is an UNCONFIRMED placeholder scale
bytes 6-7   padding 0x00 (as in the LA36 CANopen and Ewellix J1939 frames)
==========  =====================================================================================

Feedback (J1939 Proprietary B / CANopen TPDO): no LINAK CAN table is public; the defaults are the LA25
IO-Link process-data input (§4.3b), the only LINAK feedback layout on record — UNCONFIRMED on CAN:

==========  =====================================================================================
bytes 0-1   actual position uint16 LE, 0.1 mm/bit, 0xFFFF = position lost (> 0xFAFF = not valid)
byte 2      current, 0.25 A/bit
byte 3      status: B0 end-stop out, B1 end-stop in, B2 over-current, B3 running out, B4 running in
byte 4      error code: 0 none, 1 Hall, 2 over-voltage, 3 under-voltage, ... (see DEFAULT_ERROR_NAMES)
==========  =====================================================================================

Bad layouts raise :class:`La25Error` (a ValueError) naming the offending field when a model is built
with ``CommandLayout(...)`` / ``CommandLayout.model_validate(...)``; nested inside another pydantic model
the same message surfaces in that model's ValidationError.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from itertools import pairwise
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .j1939 import La25Error

__all__ = [
    "DEFAULT_ERROR_NAMES",
    "ByteOrder",
    "CommandLayout",
    "FeedbackLayout",
    "FieldSpec",
    "La25Error",
    "Profile",
    "get_field",
    "put_field",
]

Profile = Literal["j1939", "canopen"]
ByteOrder = Literal["little", "big"]

# LA25 IO-Link error codes (protocols.md §4.3b). UNCONFIRMED for the CAN profiles.
DEFAULT_ERROR_NAMES: dict[int, str] = {
    0: "none",
    1: "hall",
    2: "over_voltage",
    3: "under_voltage",
    4: "communication_sync",
    5: "end_stop_signal",
    6: "need_stop_command",
    7: "temperature",
    8: "heartbeat_internal",
    9: "smps_internal",
    10: "current_measurement",
}


class _LayoutBase(BaseModel):
    """Turns pydantic's ValidationError into La25Error for direct construction / model_validate."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise _as_la25(type(self).__name__, exc) from exc

    @classmethod
    def model_validate(cls, obj: Any, *args: Any, **kwargs: Any) -> Self:
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as exc:
            raise _as_la25(cls.__name__, exc) from exc

    @classmethod
    def model_validate_json(cls, json_data: str | bytes | bytearray, *args: Any, **kwargs: Any) -> Self:
        try:
            return super().model_validate_json(json_data, *args, **kwargs)
        except ValidationError as exc:
            raise _as_la25(cls.__name__, exc) from exc


def _as_la25(model: str, exc: ValidationError) -> La25Error:
    """A short La25Error from a ValidationError (re-using an inner La25Error if there is exactly one)."""
    errors = exc.errors()
    if len(errors) == 1:
        inner = errors[0].get("ctx", {}).get("error")
        if isinstance(inner, La25Error):
            loc = ".".join(str(x) for x in errors[0]["loc"])
            return La25Error(f"bad {model}: {loc}: {inner}") if loc else inner
    parts = []
    for err in errors:
        loc = ".".join(str(x) for x in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return La25Error(f"bad {model}: " + "; ".join(parts))


class FieldSpec(_LayoutBase):
    """One unsigned integer field: ``value = raw * scale``; raw values above ``max_raw`` are special."""

    offset: int = Field(ge=0, le=63, description="first byte of the field")
    width: Literal[1, 2, 4] = Field(default=1, description="bytes")
    scale: float = Field(default=1.0, description="engineering units per bit")
    max_raw: int | None = Field(default=None, description="largest raw value that is data; None = all")
    default_raw: int | None = Field(default=None, description="raw value sent when a command leaves it unset")

    @field_validator("scale")
    @classmethod
    def _scale_positive(cls, v: float) -> float:
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"scale must be a positive finite number, got {v!r}")
        return v

    @model_validator(mode="after")
    def _check_raw(self) -> Self:
        self._check("spec")
        return self

    @property
    def end(self) -> int:
        return self.offset + self.width

    @property
    def full_scale_raw(self) -> int:
        return (1 << (8 * self.width)) - 1

    @property
    def data_max_raw(self) -> int:
        return self.full_scale_raw if self.max_raw is None else self.max_raw

    def _check(self, name: str) -> None:
        for attr in ("max_raw", "default_raw"):
            v = getattr(self, attr)
            if v is not None and not 0 <= v <= self.full_scale_raw:
                raise ValueError(f"field '{name}': {attr}={v} does not fit in {self.width} byte(s)")


def get_field(data: bytes, spec: FieldSpec, byteorder: ByteOrder) -> int:
    """The raw unsigned value of ``spec`` in ``data`` (shared by the command and feedback codecs)."""
    return int.from_bytes(data[spec.offset : spec.end], byteorder)


def put_field(buf: bytearray, spec: FieldSpec, raw: int, byteorder: ByteOrder) -> None:
    """Write ``raw`` into ``spec``'s bytes of ``buf``."""
    buf[spec.offset : spec.end] = raw.to_bytes(spec.width, byteorder)


def _check_frame(frame_length: int, fields: Iterable[tuple[str, int, int]]) -> None:
    """Reject fields outside ``frame_length`` and any two fields sharing a byte; messages name the field."""
    spans = list(fields)
    for name, offset, width in spans:
        if offset + width > frame_length:
            raise ValueError(
                f"field '{name}' (bytes {offset}..{offset + width - 1}) lies outside the "
                f"{frame_length}-byte frame"
            )
    spans.sort(key=lambda s: s[1])
    for (n1, o1, w1), (n2, o2, w2) in pairwise(spans):
        if o2 < o1 + w1:
            raise ValueError(
                f"field '{n2}' (bytes {o2}..{o2 + w2 - 1}) overlaps field '{n1}' (bytes {o1}..{o1 + w1 - 1})"
            )


class CommandLayout(_LayoutBase):
    """Where each command field sits in the 8-byte command frame (defaults: protocols.md §4.3a/§4.4)."""

    profile: Profile = "j1939"
    frame_length: int = Field(default=8, ge=1, le=8)
    byteorder: ByteOrder = "little"
    pad_byte: int = Field(default=0x00, ge=0, le=0xFF)

    position: FieldSpec = FieldSpec(offset=0, width=2, scale=0.1, max_raw=0xFAFF)  # mm/bit
    current_limit: FieldSpec | None = FieldSpec(offset=2, width=1, scale=0.25, max_raw=0xFA, default_raw=0xFB)
    speed: FieldSpec | None = FieldSpec(offset=3, width=1, scale=0.5, max_raw=200, default_raw=0xFB)
    soft_start: FieldSpec | None = FieldSpec(offset=4, width=1, scale=50.0, max_raw=0xFA, default_raw=0xFB)
    soft_stop: FieldSpec | None = FieldSpec(offset=5, width=1, scale=50.0, max_raw=0xFA, default_raw=0xFB)

    # Special values of the position word.
    code_clear_error: int = 0xFB00
    code_run_out: int = 0xFB01  # UNCONFIRMED (by analogy with 0xFB02 run in / 0xFB03 stop)
    code_run_in: int = 0xFB02
    code_stop: int = 0xFB03

    stroke_mm: float | None = Field(default=None, description="reject targets beyond the stroke")

    @classmethod
    def for_profile(cls, profile: Profile, **overrides: Any) -> CommandLayout:
        return cls(profile=profile, **overrides)

    def parameter_fields(self) -> dict[str, FieldSpec | None]:
        return {
            "current_limit": self.current_limit,
            "speed": self.speed,
            "soft_start": self.soft_start,
            "soft_stop": self.soft_stop,
        }

    @model_validator(mode="after")
    def _check_layout(self) -> Self:
        if self.stroke_mm is not None and (not math.isfinite(self.stroke_mm) or self.stroke_mm <= 0):
            raise ValueError(f"field 'stroke_mm' must be a positive finite number, got {self.stroke_mm!r}")
        spans = [("position", self.position.offset, self.position.width)]
        self.position._check("position")
        for name, spec in self.parameter_fields().items():
            if spec is None:
                continue
            spec._check(name)
            if spec.default_raw is None:
                raise ValueError(f"field '{name}' needs default_raw (sent when a command leaves it unset)")
            spans.append((name, spec.offset, spec.width))
        _check_frame(self.frame_length, spans)
        codes = {
            "code_clear_error": self.code_clear_error,
            "code_run_out": self.code_run_out,
            "code_run_in": self.code_run_in,
            "code_stop": self.code_stop,
        }
        seen: dict[int, str] = {}
        for name, code in codes.items():
            if not self.position.data_max_raw < code <= self.position.full_scale_raw:
                raise ValueError(
                    f"field '{name}'=0x{code:X} must be above position max_raw "
                    f"0x{self.position.data_max_raw:X} and fit the {self.position.width}-byte position word"
                )
            if code in seen:
                raise ValueError(f"field '{name}'=0x{code:X} duplicates '{seen[code]}'")
            seen[code] = name
        return self


class FeedbackLayout(_LayoutBase):
    """Where each feedback field sits.

    Defaults: LA25 IO-Link input, protocols.md §4.3b — UNCONFIRMED on CAN.
    """

    profile: Profile = "j1939"
    frame_length: int = Field(default=8, ge=1, le=8)
    byteorder: ByteOrder = "little"

    position: FieldSpec = FieldSpec(offset=0, width=2, scale=0.1, max_raw=0xFAFF)  # mm/bit
    position_lost_raw: int | None = 0xFFFF
    current: FieldSpec | None = FieldSpec(offset=2, width=1, scale=0.25, max_raw=0xFA)  # A/bit
    speed: FieldSpec | None = None  # %/bit; no LINAK feedback speed field on record

    status_offset: int | None = Field(default=3, ge=0)
    status_width: Literal[1, 2] = 1
    bit_at_end_out: int | None = 0
    bit_at_end_in: int | None = 1
    bit_overcurrent: int | None = 2
    bit_running_out: int | None = 3
    bit_running_in: int | None = 4
    bit_moving: int | None = None  # None: moving = running_in or running_out
    bit_error: int | None = None  # None: error = error_code not in (None, error_code_none)

    error_code_offset: int | None = Field(default=4, ge=0)
    error_code_none: int = 0
    error_names: dict[int, str] = Field(default_factory=lambda: dict(DEFAULT_ERROR_NAMES))

    @classmethod
    def for_profile(cls, profile: Profile, **overrides: Any) -> FeedbackLayout:
        return cls(profile=profile, **overrides)

    def status_bits(self) -> dict[str, int | None]:
        return {
            "bit_at_end_out": self.bit_at_end_out,
            "bit_at_end_in": self.bit_at_end_in,
            "bit_overcurrent": self.bit_overcurrent,
            "bit_running_out": self.bit_running_out,
            "bit_running_in": self.bit_running_in,
            "bit_moving": self.bit_moving,
            "bit_error": self.bit_error,
        }

    @property
    def min_length(self) -> int:
        """Shortest data field that carries every configured field."""
        ends = [self.position.end]
        for spec in (self.current, self.speed):
            if spec is not None:
                ends.append(spec.end)
        if self.status_offset is not None:
            ends.append(self.status_offset + self.status_width)
        if self.error_code_offset is not None:
            ends.append(self.error_code_offset + 1)
        return max(ends)

    @model_validator(mode="after")
    def _check_layout(self) -> Self:
        self.position._check("position")
        spans = [("position", self.position.offset, self.position.width)]
        lost = self.position_lost_raw
        if lost is not None and not 0 <= lost <= self.position.full_scale_raw:
            raise ValueError(f"field 'position_lost_raw'={lost} does not fit the position field")
        for name, spec in (("current", self.current), ("speed", self.speed)):
            if spec is not None:
                spec._check(name)
                spans.append((name, spec.offset, spec.width))
        if self.status_offset is not None:
            spans.append(("status", self.status_offset, self.status_width))
        if self.error_code_offset is not None:
            spans.append(("error_code", self.error_code_offset, 1))
        _check_frame(self.frame_length, spans)
        seen: dict[int, str] = {}
        for name, bit in self.status_bits().items():
            if bit is None:
                continue
            if self.status_offset is None:
                raise ValueError(f"field '{name}' is set but status_offset is None")
            if not 0 <= bit < 8 * self.status_width:
                raise ValueError(f"field '{name}'={bit} is outside the {self.status_width}-byte status field")
            if bit in seen:
                raise ValueError(f"field '{name}'={bit} uses the same status bit as '{seen[bit]}'")
            seen[bit] = name
        return self
