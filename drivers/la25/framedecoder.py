"""The never-raise screening every received CAN frame goes through before a profile decodes it.

Why a module of its own: J1939 and CANopen receive through the same checks (foreign objects, bad data,
error and remote frames, wrong id width, oversize payloads), so both profile decoders subclass
:class:`FrameDecoder` instead of each re-implementing the guarantee that the bus reader never dies on a
frame. :class:`Ignored` and :class:`Rejected` are the outcomes every profile shares.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from . import j1939
from .errorframe import classify_error_frame

__all__ = ["FrameDecoder", "Ignored", "Rejected", "coerce_data"]


@dataclass(frozen=True, slots=True)
class Ignored:
    """A well-formed frame that is not for us (other PGN, unknown source, other destination...)."""

    reason: str


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame we should be able to use but cannot (too short, bad id, not bytes...)."""

    reason: str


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
