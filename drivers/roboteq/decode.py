"""``idrive decode roboteq FILE``: a Roboteq byte capture to one dict per line, through the codec.

A capture may hold either direction or both interleaved (a sniffed serial line, or the ``rx``/``tx``
RawFrames of a recording concatenated): host commands come out as ``command`` (the codec sees them
as echoes), controller answers as ``reply`` with their physical values, telemetry stream lines as
``stream`` (their values in the stream's query order), ``ack``/``nak``/``presence``
for the one-byte answers, and ``{"error": reason, "raw": hex}`` per line the codec rejected.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from drivers.roboteq.protocol import (
    Ack,
    Decoder,
    Echo,
    Nak,
    PresenceAck,
    Rejected,
    Reply,
    RoboteqError,
    StreamLine,
    TextReply,
    decode_reply,
)


def _plain(value: Any) -> Any:
    """JSON-friendly: flag sets become sorted lists, tuples lists."""
    if isinstance(value, frozenset | set):
        return sorted(value)
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def decode_capture(data: bytes) -> Iterator[dict[str, Any]]:
    """Decode ``data`` in one pass (the codec resynchronises per line, so garbage costs one line)."""
    for ev in Decoder().feed(data):
        if isinstance(ev, Reply):
            item: dict[str, Any] = {"type": "reply", "name": ev.name, "values": list(ev.values)}
            try:
                item.update({k: _plain(v) for k, v in decode_reply(ev).items()})
            except RoboteqError as exc:  # e.g. a multi-value FF from unexpected firmware
                item["note"] = str(exc)
            yield item
        elif isinstance(ev, StreamLine):
            yield {"type": "stream", "values": list(ev.values)}
        elif isinstance(ev, Echo):
            yield {"type": "command", "prefix": ev.command[:1], "text": ev.command}
        elif isinstance(ev, TextReply):
            yield {"type": "text", "name": ev.name, "text": ev.text}
        elif isinstance(ev, Ack):
            yield {"type": "ack"}
        elif isinstance(ev, Nak):
            yield {"type": "nak"}
        elif isinstance(ev, PresenceAck):
            yield {"type": "presence"}
        elif isinstance(ev, Rejected):
            yield {"error": ev.reason, "raw": ev.raw.hex()}
    cut = max(data.rfind(t) for t in (b"\r", b"\n", b"_", b"\x06"))
    tail = data[cut + 1 :]
    if tail.strip(bytes(range(0x21))):
        yield {"error": "incomplete line at end of capture", "raw": tail.hex()}
