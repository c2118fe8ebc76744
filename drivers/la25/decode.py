"""``idrive decode la25 FILE``: a CAN capture to one dict per frame, through the LA25 codec.

Formats: candump ``-l`` logs (``(1700000000.000000) can0 18FF0020#5C10190800FFFFFF``), plain candump
output (``can0  18FF0020   [8]  5C 10 ...``) — parsed here, so a bad line becomes an error record
instead of ending the file — and, through python-can's readers, Vector ASC, BLF, PCAN TRC and
python-can CSV. 29-bit frames are read as J1939 (address claim, request, Proprietary A commands,
Proprietary B feedback), 11-bit frames as CANopen (NMT, EMCY, TPDO1/RPDO1, SDO, heartbeat), error
frames as SocketCAN error classes. Payloads use the default layouts (drivers.la25.layout).
"""

from __future__ import annotations

import dataclasses
import io
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from . import canopen, j1939
from .commands import decode_command
from .errorframe import classify_error_frame
from .feedback import decode_feedback
from .j1939 import La25Error
from .layout import CommandLayout, FeedbackLayout

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000

_LOG_LINE = re.compile(r"^\((?P<t>[0-9.]+)\)\s+(?P<ch>\S+)\s+(?P<id>[0-9A-Fa-f]+)#(?P<rest>\S*)\s*[RT]?$")
_PLAIN_LINE = re.compile(
    r"^(?:\((?P<t>[0-9.]+)\)\s+)?(?P<ch>\S+)\s+(?P<id>[0-9A-Fa-f]{3,8})\s+\[(?P<dlc>\d+)\]\s*(?P<rest>.*)$")


@dataclass(frozen=True, slots=True)
class Frame:
    t: float | None
    channel: str
    arbitration_id: int
    data: bytes
    extended: bool
    error: bool = False
    remote: bool = False


_COMMAND = CommandLayout()
_FEEDBACK = FeedbackLayout()
_COMMAND_NAMES = {"MoveTo": "move_to", "RunIn": "run_in", "RunOut": "run_out", "Stop": "stop",
                  "ClearError": "clear_error"}


def decode_capture(data: bytes) -> Iterator[dict[str, Any]]:
    """One dict per frame (with a "type"), or ``{"error": reason, "raw": hex}`` per unreadable one."""
    if data.startswith(b"LOGG"):
        yield from _python_can("blf", data)
        return
    text = data.decode("utf-8", errors="replace")
    head = text.lstrip()[:200].lower()
    if head.startswith(("date ", "base ")):
        yield from _python_can("asc", data)
    elif head.startswith(";$fileversion"):
        yield from _python_can("trc", data)
    elif head.startswith("timestamp,arbitration_id"):
        yield from _python_can("csv", data)
    else:
        for item in _candump(text.splitlines()):
            yield item if isinstance(item, dict) else describe(item)


def _candump(lines: Iterable[str]) -> Iterator[Frame | dict[str, Any]]:
    for line in lines:
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        m = _LOG_LINE.match(s)
        try:
            if m is not None:
                yield _log_frame(m)
                continue
            m = _PLAIN_LINE.match(s)
            if m is not None:
                yield _plain_frame(m)
                continue
        except ValueError as exc:
            yield {"error": str(exc), "raw": s.encode().hex()}
            continue
        yield {"error": "not a candump line", "raw": s.encode().hex()}


def _log_frame(m: re.Match[str]) -> Frame:
    ident = m["id"]
    raw_id = int(ident, 16)
    rest = m["rest"]
    remote = rest.upper().startswith("R")
    if rest.startswith("#"):  # CAN FD: "##<flags><data>"
        rest = rest[2:]
    hexdata = "" if remote else rest.replace(".", "")
    if len(hexdata) % 2:
        raise ValueError(f"odd number of hex digits in {m['rest']!r}")
    payload = bytes.fromhex(hexdata)
    if len(payload) > 64:
        raise ValueError(f"{len(payload)} data bytes")
    error = bool(raw_id & CAN_ERR_FLAG) and len(ident) == 8
    extended = len(ident) == 8 and not error
    return Frame(float(m["t"]), m["ch"], raw_id & (0x1FFFFFFF if len(ident) == 8 else 0x7FF), payload,
                 extended, error=error, remote=remote)


def _plain_frame(m: re.Match[str]) -> Frame:
    ident = m["id"]
    rest = m["rest"].strip()
    remote = "remote request" in rest
    payload = b"" if remote else bytes.fromhex(rest.split("'")[0].replace(" ", ""))
    if not remote and len(payload) != int(m["dlc"]):
        raise ValueError(f"dlc {m['dlc']} but {len(payload)} data bytes")
    raw_id = int(ident, 16)
    error = bool(raw_id & CAN_ERR_FLAG) and len(ident) == 8
    return Frame(float(m["t"]) if m["t"] else None, m["ch"], raw_id & 0x1FFFFFFF, payload,
                 len(ident) == 8 and not error, error=error, remote=remote)


def _python_can(kind: str, data: bytes) -> Iterator[dict[str, Any]]:
    import can

    reader: Any
    try:
        if kind == "blf":
            reader = can.BLFReader(io.BytesIO(data))
        else:
            text = io.StringIO(data.decode("utf-8", errors="replace"))
            reader = {"asc": can.ASCReader, "trc": can.TRCReader, "csv": can.CSVReader}[kind](text)
        for msg in reader:
            yield describe(Frame(msg.timestamp, str(msg.channel or ""), msg.arbitration_id, bytes(msg.data),
                                 msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame))
    except Exception as exc:  # python-can's readers raise anything on a damaged file
        yield {"error": f"{kind} reader: {type(exc).__name__}: {exc}", "raw": data[:64].hex()}


# ------------------------------------------------------------------------------------------ frames


def describe(f: Frame) -> dict[str, Any]:
    """One decoded frame as a plain dict (JSON-ready)."""
    out: dict[str, Any] = {"t": f.t, "channel": f.channel,
                           "can_id": f"{f.arbitration_id:08X}" if f.extended else f"{f.arbitration_id:03X}",
                           "data": f.data.hex()}
    try:
        if f.error:
            err = classify_error_frame(f.arbitration_id, f.data)
            out.update(type="bus_error", kind=err.kind, classes=list(err.classes),
                       controller=list(err.controller), bus_off=err.bus_off)
        elif f.remote:
            out["type"] = "remote"
        elif f.extended:
            out.update(_j1939(f))
        else:
            out.update(_canopen(f))
    except La25Error as exc:
        return {"error": str(exc), "raw": f.data.hex(), "can_id": out["can_id"], "t": f.t}
    return out


def _command(data: bytes) -> dict[str, Any]:
    cmd = decode_command(_COMMAND, data)
    d = {k: v for k, v in dataclasses.asdict(cmd).items() if v is not None}
    return {"type": "command", "command": _COMMAND_NAMES[type(cmd).__name__], **d}


def _feedback(data: bytes) -> dict[str, Any]:
    fb = decode_feedback(_FEEDBACK, data)
    d = dataclasses.asdict(fb)
    for k in ("raw", "device", "source", "speed_pct"):
        d.pop(k)
    d["actuator_error"] = d.pop("error")  # "error" is reserved for rejected frames
    return {"type": "feedback", **d}


def _j1939(f: Frame) -> dict[str, Any]:
    jid = j1939.unpack_id(f.arbitration_id)
    out: dict[str, Any] = {"pgn": f"{jid.pgn:04X}", "source": jid.source, "priority": jid.priority}
    if jid.is_pdu1:
        out["destination"] = jid.destination
    if jid.pgn == j1939.PGN_ADDRESS_CLAIMED:
        if len(f.data) != 8:
            raise La25Error(f"address claim with {len(f.data)} data bytes (needs 8)")
        name = j1939.J1939Name.decode(f.data)
        out.update(type="address_claimed", address=jid.source, name=f"{name.to_int():016X}",
                   name_fields=dataclasses.asdict(name), cannot_claim=jid.source == j1939.NULL_ADDRESS)
    elif jid.pgn == j1939.PGN_REQUEST:
        requested = j1939.decode_request(f.data)
        if requested is None:
            raise La25Error(f"request with {len(f.data)} data bytes (needs 3)")
        out.update(type="request", requested_pgn=f"{requested:04X}")
    elif jid.pgn == j1939.PGN_PROPRIETARY_A:
        out.update(_command(f.data))
    elif j1939.is_proprietary_b(jid.pgn):
        out.update(_feedback(f.data))
    else:
        out["type"] = "j1939"
    return out


def _canopen(f: Frame) -> dict[str, Any]:
    cob = f.arbitration_id
    function, node = cob & 0x780, cob & 0x7F
    if cob == canopen.COB_NMT:
        if len(f.data) != 2:
            raise La25Error(f"NMT with {len(f.data)} data bytes (needs 2)")
        return {"type": "nmt", "command": f.data[0], "node_id": f.data[1]}
    if node == 0:
        return {"type": "canopen"}
    if function == canopen.COB_HEARTBEAT and len(f.data) == 1:
        state = f.data[0] & 0x7F
        name = canopen.NmtState(state).name.lower() if state in set(canopen.NmtState) else f"0x{state:02X}"
        return {"type": "heartbeat", "node_id": node, "state": name}
    if function == canopen.COB_EMCY and len(f.data) == 8:
        return {"type": "emergency", "node_id": node, "error_code": int.from_bytes(f.data[0:2], "little"),
                "error_register": f.data[2]}
    if function == canopen.COB_TPDO1:
        return {"node_id": node, **_feedback(f.data)}
    if function == canopen.COB_RPDO1:
        return {"node_id": node, **_command(f.data)}
    if function in (canopen.COB_SDO_RX, canopen.COB_SDO_TX) and len(f.data) == 8:
        return {"type": "sdo_request" if function == canopen.COB_SDO_RX else "sdo_response", "node_id": node,
                "index": f"{int.from_bytes(f.data[1:3], 'little'):04X}", "subindex": f.data[3]}
    return {"type": "canopen", "node_id": node}
