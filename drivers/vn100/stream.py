"""Sans-IO decoder for the VN-100 byte stream, where ASCII sentences and binary packets interleave.

Why a module of its own: the serial line has no framing layer, so one place must know both sync
bytes (``$`` and 0xFA) and decide, from the bytes alone, which codec (:mod:`.sentences` or
:mod:`.binary`) each run of bytes belongs to. h11 style: :class:`Decoder` never touches a port or a
loop, so the daemon, the simulator and the capture decoder share exactly the same framing. Malformed
input never raises; it becomes a :class:`Rejected` event so the caller can count link errors.

Formats: `/work/shared/reference/protocols.md` §2.
"""

from __future__ import annotations

import re
from binascii import crc_hqx
from dataclasses import dataclass
from typing import TypeAlias

from .binary import GROUP_MASK_COUNT, SYNC, BinaryPacket, PacketPlan, build_plan
from .fields import MAX_PACKET_SIZE
from .sentences import MAX_ASCII, AsciiSentence, RegisterReply, VnError, Ymr, parse_sentence

__all__ = ["Decoder", "Event", "Rejected"]


@dataclass(frozen=True, slots=True)
class Rejected:
    """Bytes that could not form a valid frame (bad CRC/checksum, unknown field size, ...)."""

    reason: str
    raw: bytes


Event: TypeAlias = BinaryPacket | AsciiSentence | RegisterReply | VnError | Ymr | Rejected

_SYNC_RE = re.compile(rb"[\xfa$]")
_PLAN_CACHE_MAX = 256


class Decoder:
    """Incremental decoder for an interleaved ASCII + binary VN-100 byte stream.

    Every decision depends only on the bytes, never on how they were chunked, so any split of
    the same stream yields the same events.  Bytes outside any frame are dropped and counted in
    :attr:`discarded`.  The buffer never holds more than one frame's worth of bytes
    (:attr:`max_buffer`): binary lengths are bounded by the size table and ASCII by MAX_ASCII.
    """

    max_buffer = max(MAX_PACKET_SIZE, MAX_ASCII)

    def __init__(self) -> None:
        self._buf = b""
        self._plans: dict[bytes, PacketPlan | str] = {}
        self.discarded = 0  # bytes skipped while hunting for a sync ('$' or 0xFA)

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Consume ``data``; return the events for every frame completed so far."""
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        out: list[Event] = []
        append = out.append
        plans = self._plans
        n = len(buf)
        pos = 0
        mv = memoryview(buf)
        while pos < n:
            c = buf[pos]
            if c == SYNC:
                if pos + 1 >= n:
                    break
                ng = GROUP_MASK_COUNT[buf[pos + 1]]
                if ng < 0:
                    append(Rejected("invalid group byte", buf[pos:pos + 2]))
                    pos += 1
                    continue
                hend = pos + 2 + 2 * ng
                if hend > n:
                    break
                key = buf[pos + 1:hend]
                plan = plans.get(key)
                if plan is None:
                    plan = build_plan(key)
                    if len(plans) >= _PLAN_CACHE_MAX:  # garbage headers must not grow memory
                        plans.clear()
                    plans[key] = plan
                if isinstance(plan, str):
                    append(Rejected(plan, buf[pos:hend]))
                    pos += 1
                    continue
                end = pos + plan.length
                if end > n:
                    break
                if crc_hqx(mv[pos + 1:end], 0):
                    # Drop only the sync: a real packet may start inside this candidate.
                    append(Rejected("bad CRC", buf[pos:end]))
                    pos += 1
                    continue
                append(BinaryPacket(plan, plan.unpack_from(buf, hend), buf[pos:end]))
                pos = end
            elif c == 0x24:  # '$'
                limit = pos + MAX_ASCII
                stop = n if n < limit else limit
                nl = buf.find(b"\n", pos + 1, stop)
                m = _SYNC_RE.search(buf, pos + 1, nl if nl >= 0 else stop)
                if m is not None:
                    start = m.start()
                    append(Rejected("truncated ASCII sentence", buf[pos:start]))
                    pos = start
                elif nl >= 0:
                    line = buf[pos:nl + 1]
                    ev = parse_sentence(line)
                    append(Rejected(ev, line) if isinstance(ev, str) else ev)
                    pos = nl + 1
                elif n >= limit:
                    append(Rejected("ASCII sentence too long", buf[pos:limit]))
                    pos = limit
                else:
                    break
            else:
                m = _SYNC_RE.search(buf, pos)
                nxt = n if m is None else m.start()
                self.discarded += nxt - pos
                pos = nxt
        mv.release()
        self._buf = buf[pos:]
        return out
