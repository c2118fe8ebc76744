"""Shared error type and rejection event for the Trimble codecs.

The decoders never raise on input: anything they cannot use becomes a
:class:`Rejected` event so that a stream keeps flowing and the caller can count
or log bad input.  :class:`TrimbleError` is raised only by the *encoders*, for
arguments that cannot be represented on the wire (a programming error in a
simulator or test, not a runtime condition).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Rejected", "TrimbleError"]


class TrimbleError(ValueError):
    """Bad argument to a Trimble encoder (value out of range for its field)."""


@dataclass(frozen=True, slots=True)
class Rejected:
    """Input that was framed but could not be used.

    ``reason`` is a short human-readable explanation; ``raw`` holds the offending
    bytes (a sentence, a Trimcomm frame or a GSOF record) so that captures can be
    inspected later.
    """

    reason: str
    raw: bytes
