"""LINAK TECHLINE command encoding, feedback decoding and J1939 frame classification (pure, sans-IO).

* :func:`encode_command` turns a typed command (:class:`MoveTo`, :class:`RunIn`, :class:`RunOut`,
  :class:`Stop`, :class:`ClearError`; each with optional current limit / speed / soft start / soft stop)
  into the data field described by a :class:`~drivers.la25.layout.CommandLayout`.
* :func:`decode_feedback` turns a feedback data field into :class:`Feedback`.
* :class:`Decoder` classifies received J1939 frames ``(arbitration_id, data, is_error_frame)`` into
  events. It never raises for anything it receives.
* :func:`classify_error_frame` decodes a SocketCAN error frame (linux/can/error.h) into :class:`BusError`;
  shared with the CANopen decoder.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Literal

from . import j1939
from .j1939 import La25Error
from .layout import CommandLayout, FeedbackLayout, FieldSpec

__all__ = [
    "AddressClaimRequest",
    "AddressClaimed",
    "BusError",
    "BusErrorKind",
    "ClearError",
    "Command",
    "Decoder",
    "Event",
    "Feedback",
    "Ignored",
    "La25Error",
    "MoveTo",
    "Rejected",
    "RunIn",
    "RunOut",
    "Stop",
    "classify_error_frame",
    "coerce_data",
    "command_frame",
    "decode_command",
    "decode_feedback",
    "encode_command",
    "encode_feedback",
]


# ------------------------------------------------------------------------------------------- commands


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


def _put(buf: bytearray, spec: FieldSpec, raw: int, byteorder: Literal["little", "big"]) -> None:
    buf[spec.offset : spec.end] = raw.to_bytes(spec.width, byteorder)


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
    _put(buf, layout.position, word, layout.byteorder)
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
        _put(buf, spec, raw, layout.byteorder)
    return bytes(buf)


def command_frame(
    layout: CommandLayout,
    cmd: Command,
    destination: int,
    source: int,
    *,
    priority: int = j1939.DEFAULT_PRIORITY,
    pgn: int = j1939.PGN_PROPRIETARY_A,
) -> tuple[int, bytes]:
    """J1939 command frame ``(arbitration_id, data)``; default Proprietary A, e.g. id 0x18EF20F9."""
    return j1939.pack_id(priority, pgn, source, destination), encode_command(layout, cmd)


# --------------------------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Feedback:
    """Decoded actuator feedback. ``device``/``source`` are filled in by the decoders."""

    position_mm: float | None
    current_a: float | None
    error_code: int | None
    raw: bytes
    speed_pct: float | None = None
    moving: bool = False
    running_in: bool = False
    running_out: bool = False
    at_end_in: bool = False
    at_end_out: bool = False
    overcurrent: bool = False
    error: bool = False
    position_lost: bool = False
    status_raw: int | None = None
    error_name: str | None = None
    device: str | None = None
    source: int | None = None


@dataclass(frozen=True, slots=True)
class AddressClaimed:
    """An Address Claimed frame (PGN 0xEE00). address 0xFE means "cannot claim"."""

    address: int
    name: int
    device: str | None = None
    conflicts_with_own: bool = False

    @property
    def name_fields(self) -> j1939.J1939Name:
        return j1939.J1939Name.from_int(self.name)

    @property
    def cannot_claim(self) -> bool:
        return self.address == j1939.NULL_ADDRESS


@dataclass(frozen=True, slots=True)
class AddressClaimRequest:
    """Someone requested Address Claimed (to us or to global): answer with our own claim."""

    requester: int
    destination: int


BusErrorKind = Literal[
    "bus_off",
    "restarted",
    "controller",
    "no_ack",
    "protocol",
    "bus_error",
    "transceiver",
    "lost_arbitration",
    "tx_timeout",
    "error_counters",
    "unknown",
]


@dataclass(frozen=True, slots=True)
class BusError:
    """A SocketCAN error frame. ``kind`` is the most severe class present; ``classes`` lists all."""

    kind: BusErrorKind
    error_class: int
    classes: tuple[BusErrorKind, ...] = ()
    controller: tuple[str, ...] = ()
    tx_errors: int | None = None
    rx_errors: int | None = None
    raw: bytes = b""

    @property
    def bus_off(self) -> bool:
        return "bus_off" in self.classes

    @property
    def error_passive(self) -> bool:
        return "rx_passive" in self.controller or "tx_passive" in self.controller

    @property
    def error_warning(self) -> bool:
        return "rx_warning" in self.controller or "tx_warning" in self.controller


@dataclass(frozen=True, slots=True)
class Ignored:
    """A well-formed frame that is not for us (other PGN, unknown source, other destination...)."""

    reason: str


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame we should be able to use but cannot (too short, bad id, not bytes...)."""

    reason: str


Event = Feedback | AddressClaimed | AddressClaimRequest | BusError | Ignored | Rejected


# ------------------------------------------------------------------------------------------- feedback


def _get(data: bytes, spec: FieldSpec, byteorder: Literal["little", "big"]) -> int:
    return int.from_bytes(data[spec.offset : spec.end], byteorder)


def _scaled(data: bytes, spec: FieldSpec | None, byteorder: Literal["little", "big"]) -> float | None:
    if spec is None:
        return None
    raw = _get(data, spec, byteorder)
    if raw > spec.data_max_raw:
        return None
    return raw * spec.scale


def _error_name(layout: FeedbackLayout, code: int) -> str:
    return layout.error_names.get(code, f"unknown_{code}")


def decode_feedback(layout: FeedbackLayout, data: bytes) -> Feedback:
    """Decode a feedback data field. Raises La25Error if ``data`` is shorter than ``layout.min_length``.

    Values above a field's ``max_raw`` (J1939 "error"/"not available" ranges, or 0xFFFF = position lost)
    decode as None. With the default layout ``5C 10 19 08 00 ..`` -> 418.8 mm, 6.25 A, running out.
    """
    data = bytes(data)
    if len(data) < layout.min_length:
        raise La25Error(f"feedback needs {layout.min_length} bytes, got {len(data)}")
    bo = layout.byteorder
    pos_raw = _get(data, layout.position, bo)
    position_lost = layout.position_lost_raw is not None and pos_raw == layout.position_lost_raw
    position = None if pos_raw > layout.position.data_max_raw else pos_raw * layout.position.scale
    status: int | None = None
    if layout.status_offset is not None:
        status = int.from_bytes(data[layout.status_offset : layout.status_offset + layout.status_width], bo)

    def bit(n: int | None) -> bool:
        return status is not None and n is not None and bool((status >> n) & 1)

    error_code = None if layout.error_code_offset is None else data[layout.error_code_offset]
    running_in = bit(layout.bit_running_in)
    running_out = bit(layout.bit_running_out)
    moving = bit(layout.bit_moving) if layout.bit_moving is not None else (running_in or running_out)
    if layout.bit_error is not None:
        error = bit(layout.bit_error)
    else:
        error = error_code is not None and error_code != layout.error_code_none
    return Feedback(
        position_mm=position,
        current_a=_scaled(data, layout.current, bo),
        error_code=error_code,
        raw=data,
        speed_pct=_scaled(data, layout.speed, bo),
        moving=moving,
        running_in=running_in,
        running_out=running_out,
        at_end_in=bit(layout.bit_at_end_in),
        at_end_out=bit(layout.bit_at_end_out),
        overcurrent=bit(layout.bit_overcurrent),
        error=error,
        position_lost=position_lost,
        status_raw=status,
        error_name=None if error_code is None else _error_name(layout, error_code),
    )


# ---------------------------------------------------------------------------------------- error frames

# linux/can/error.h: error class in can_id, details in data[].
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
_CAN_ERR_MASK = 0x1FFFFFFF

# Severity order: the first class present becomes BusError.kind.
_ERROR_CLASSES: tuple[tuple[int, BusErrorKind], ...] = (
    (CAN_ERR_BUSOFF, "bus_off"),
    (CAN_ERR_RESTARTED, "restarted"),
    (CAN_ERR_CRTL, "controller"),
    (CAN_ERR_ACK, "no_ack"),
    (CAN_ERR_PROT, "protocol"),
    (CAN_ERR_BUSERROR, "bus_error"),
    (CAN_ERR_TRX, "transceiver"),
    (CAN_ERR_LOSTARB, "lost_arbitration"),
    (CAN_ERR_TX_TIMEOUT, "tx_timeout"),
    (CAN_ERR_CNT, "error_counters"),
)

_CRTL_FLAGS: tuple[tuple[int, str], ...] = (
    (0x01, "rx_overflow"),
    (0x02, "tx_overflow"),
    (0x04, "rx_warning"),
    (0x08, "tx_warning"),
    (0x10, "rx_passive"),
    (0x20, "tx_passive"),
    (0x40, "active"),
)


def classify_error_frame(arbitration_id: int, data: bytes) -> BusError:
    """Decode a SocketCAN error frame: class bits from the id, controller flags from data[1],
    error counters from data[6]/data[7] when CAN_ERR_CNT is set. Never raises for int/bytes input."""
    cls_bits = arbitration_id & _CAN_ERR_MASK
    data = bytes(data)
    classes = tuple(kind for mask, kind in _ERROR_CLASSES if cls_bits & mask)
    controller: tuple[str, ...] = ()
    if cls_bits & CAN_ERR_CRTL and len(data) > 1:
        controller = tuple(name for mask, name in _CRTL_FLAGS if data[1] & mask)
    tx = rx = None
    if cls_bits & CAN_ERR_CNT and len(data) >= 8:
        tx, rx = data[6], data[7]
    return BusError(
        kind=classes[0] if classes else "unknown",
        error_class=cls_bits,
        classes=classes,
        controller=controller,
        tx_errors=tx,
        rx_errors=rx,
        raw=data,
    )


def coerce_data(data: object) -> bytes | str:
    """``bytes(data)`` for bytes-like / int sequences, else a reason string (never raises)."""
    if isinstance(data, bytes):
        return data
    if isinstance(data, str | int | float) or data is None:
        return f"data must be bytes-like, got {type(data).__name__}"
    try:
        return bytes(data)  # type: ignore[call-overload]
    except (TypeError, ValueError, OverflowError) as exc:
        return f"data must be bytes-like: {exc}"


# -------------------------------------------------------------------------------------------- decoder


def _is_valid_address(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 0xFD


class FrameDecoder:
    """What every received frame goes through before a profile looks at it: a foreign object, bad
    data, an error frame, a remote frame, the wrong id width, more than 8 bytes. Never raises: the
    bus reader must not die on a frame. Subclasses set ``EXTENDED`` and implement ``_frame``."""

    EXTENDED: ClassVar[bool] = True
    PROFILE: ClassVar[str] = "J1939"

    def decode_message(self, msg: Any) -> Any:
        """Decode a python-can ``Message`` (or anything with the same attributes), used as plain data."""
        try:
            return self.decode(
                getattr(msg, "arbitration_id", None),  # type: ignore[arg-type]
                getattr(msg, "data", b""),
                bool(getattr(msg, "is_error_frame", False)),
                is_extended_id=bool(getattr(msg, "is_extended_id", self.EXTENDED)),
                is_remote_frame=bool(getattr(msg, "is_remote_frame", False)),
            )
        except Exception as exc:  # attribute access on a foreign object may raise anything
            return Rejected(f"unreadable message object: {type(exc).__name__}")

    def decode(
        self,
        arbitration_id: int,
        data: bytes,
        is_error_frame: bool = False,
        *,
        is_extended_id: bool | None = None,
        is_remote_frame: bool = False,
    ) -> Any:
        ext = self.EXTENDED if is_extended_id is None else is_extended_id
        try:
            return self._checked(arbitration_id, data, is_error_frame, ext, is_remote_frame)
        except Exception as exc:  # last line of defence: the bus reader must never die on a frame
            return Rejected(f"decoder fault: {type(exc).__name__}: {exc}")

    def _checked(self, arbitration_id: object, data_in: object, is_error_frame: bool, is_extended_id: bool,
                 is_remote_frame: bool) -> Any:
        if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int):
            return Rejected(f"arbitration_id must be an int, got {type(arbitration_id).__name__}")
        data = coerce_data(data_in)
        if isinstance(data, str):
            return Rejected(data)
        if is_error_frame:
            return classify_error_frame(arbitration_id, data)
        if is_remote_frame:
            return Ignored("remote frame")
        bits = 29 if self.EXTENDED else 11
        if is_extended_id != self.EXTENDED:
            other = 11 if self.EXTENDED else 29
            return Ignored(f"{other}-bit frame ({self.PROFILE} uses {bits}-bit ids)")
        if not 0 <= arbitration_id <= (j1939.ID_MASK if self.EXTENDED else 0x7FF):
            return Rejected(f"arbitration_id 0x{arbitration_id:X} is not a {bits}-bit id")
        if len(data) > 8:
            return Rejected(f"{len(data)} data bytes (classic CAN carries at most 8)")
        return self._frame(arbitration_id, data)

    def _frame(self, arbitration_id: int, data: bytes) -> Any:
        raise NotImplementedError


@dataclass(slots=True)
class Decoder(FrameDecoder):
    """Classify received J1939 frames into events. :meth:`decode` never raises.

    ``own_address``: our source address (requests/claims addressed to it are ours).
    ``devices``: actuator source address -> device name; feedback from other sources is Ignored.
    ``feedback_pgns``: PGNs carrying feedback (default Proprietary B 0xFF00). A PDU1 PGN here is
    accepted only when addressed to us or to global.
    ``own_name``: our NAME; an Address Claimed frame with our address and our NAME is our own echo.
    """

    own_address: int
    devices: Mapping[int, str]
    layout: FeedbackLayout = field(default_factory=FeedbackLayout)
    feedback_pgns: Iterable[int] = (j1939.PGN_PROPRIETARY_B_FIRST,)
    own_name: int | None = None
    _devices: dict[int, str] = field(init=False, repr=False)
    _feedback_pgns: frozenset[int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not _is_valid_address(self.own_address):
            raise La25Error(f"own_address must be 0x00..0xFD, got {self.own_address!r}")
        if not isinstance(self.layout, FeedbackLayout):
            raise La25Error("layout must be a FeedbackLayout")
        self._devices = {}
        self.update_devices(self.devices)
        pgns = frozenset(self.feedback_pgns)
        for pgn in pgns:
            if isinstance(pgn, bool) or not isinstance(pgn, int) or not 0 <= pgn <= 0x3FFFF:
                raise La25Error(f"feedback pgn must be an 18-bit int, got {pgn!r}")
            if j1939.is_pdu1(pgn) and pgn & 0xFF:
                raise La25Error(f"PDU1 feedback pgn 0x{pgn:X} must have a zero low byte")
        self._feedback_pgns = pgns

    def update_devices(self, devices: Mapping[int, str]) -> None:
        """Add or rename devices (e.g. after an actuator re-addressed itself)."""
        for address, name in devices.items():
            if not _is_valid_address(address):
                raise La25Error(f"device address must be 0x00..0xFD, got {address!r}")
            if not isinstance(name, str) or not name:
                raise La25Error(f"device name for 0x{address:02X} must be a non-empty str")
            self._devices[address] = name
        self.devices = dict(self._devices)

    def remove_device(self, address: int) -> None:
        self._devices.pop(address, None)
        self.devices = dict(self._devices)

    def _frame(self, arbitration_id: int, data: bytes) -> Event:
        jid = j1939.unpack_id(arbitration_id)
        pgn = jid.pgn
        if pgn == j1939.PGN_ADDRESS_CLAIMED:
            return self._address_claimed(jid, data)
        if pgn == j1939.PGN_REQUEST:
            if jid.destination not in (self.own_address, j1939.GLOBAL_ADDRESS):
                return Ignored(f"request to 0x{jid.destination:02X}")
            requested = j1939.decode_request(data)
            if requested is None:
                return Rejected(f"request with {len(data)} data bytes (needs 3)")
            if requested != j1939.PGN_ADDRESS_CLAIMED:
                return Ignored(f"request for pgn 0x{requested:X}")
            return AddressClaimRequest(requester=jid.source, destination=jid.destination)
        if pgn in self._feedback_pgns:
            if jid.is_pdu1 and jid.destination not in (self.own_address, j1939.GLOBAL_ADDRESS):
                return Ignored(f"pgn 0x{pgn:X} to 0x{jid.destination:02X}")
            device = self._devices.get(jid.source)
            if device is None:
                return Ignored(f"feedback from unknown source 0x{jid.source:02X}")
            if len(data) < self.layout.min_length:
                return Rejected(
                    f"feedback from {device} has {len(data)} bytes, layout needs {self.layout.min_length}"
                )
            return replace(decode_feedback(self.layout, data), device=device, source=jid.source)
        return Ignored(f"pgn 0x{pgn:X} not handled")

    def _address_claimed(self, jid: j1939.J1939Id, data: bytes) -> Event:
        if len(data) != 8:
            return Rejected(f"address claim with {len(data)} data bytes (needs 8)")
        name = int.from_bytes(data, "little")
        if jid.source == self.own_address and name == self.own_name:
            return Ignored("own address claim")
        return AddressClaimed(
            address=jid.source,
            name=name,
            device=self._devices.get(jid.source),
            conflicts_with_own=jid.source == self.own_address,
        )


# ------------------------------------------------------ the other direction (simulators, log decoding)


def decode_command(layout: CommandLayout, data: bytes) -> Command:
    """Inverse of :func:`encode_command`: what an actuator (or a capture decoder) reads from a command.

    Parameter fields holding their ``default_raw`` (or above ``max_raw``) decode as None. Raises
    La25Error for a short frame or an unknown special code in the position word.
    """
    data = bytes(data)
    if len(data) < layout.frame_length:
        raise La25Error(f"command needs {layout.frame_length} bytes, got {len(data)}")
    bo = layout.byteorder
    word = _get(data, layout.position, bo)
    params: dict[str, float | None] = {}
    for field_name, attr, _upper in _PARAM_ATTRS:
        spec = layout.parameter_fields()[field_name]
        if spec is None:
            continue
        raw = _get(data, spec, bo)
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


def encode_feedback(
    layout: FeedbackLayout,
    *,
    position_mm: float | None,
    current_a: float = 0.0,
    running_in: bool = False,
    running_out: bool = False,
    at_end_in: bool = False,
    at_end_out: bool = False,
    overcurrent: bool = False,
    error_code: int = 0,
    fill: int = 0xFF,
) -> bytes:
    """Inverse of :func:`decode_feedback` (for simulators and tests). ``position_mm`` None = position lost.

    Values are clamped into their fields; unused bytes are ``fill`` (0xFF, "not available" in J1939).
    """
    buf = bytearray([fill]) * layout.frame_length
    bo = layout.byteorder
    pos = layout.position
    if position_mm is None:
        raw = layout.position_lost_raw if layout.position_lost_raw is not None else pos.full_scale_raw
    else:
        raw = max(0, min(pos.data_max_raw, round(position_mm / pos.scale)))
    _put(buf, pos, raw, bo)
    if layout.current is not None:
        cur = layout.current
        _put(buf, cur, max(0, min(cur.data_max_raw, round(current_a / cur.scale))), bo)
    if layout.status_offset is not None:
        status = 0
        for bit, on in (
            (layout.bit_running_in, running_in),
            (layout.bit_running_out, running_out),
            (layout.bit_at_end_in, at_end_in),
            (layout.bit_at_end_out, at_end_out),
            (layout.bit_overcurrent, overcurrent),
            (layout.bit_moving, running_in or running_out),
            (layout.bit_error, error_code != layout.error_code_none),
        ):
            if bit is not None and on:
                status |= 1 << bit
        buf[layout.status_offset : layout.status_offset + layout.status_width] = status.to_bytes(
            layout.status_width, bo
        )
    if layout.error_code_offset is not None:
        buf[layout.error_code_offset] = error_code & 0xFF
    return bytes(buf)
