"""``idrive decode la25 FILE``: a CAN capture to one dict per frame, through the LA25 codec.

Formats: candump ``-l`` logs (``(1700000000.000000) can0 18FF0020#5C10190800FFFFFF``), plain candump
output (``can0  18FF0020   [8]  5C 10 ...``) — parsed here, so a bad line becomes an error record
instead of ending the file — and, through python-can's readers, Vector ASC, BLF, PCAN TRC and
python-can CSV. 29-bit frames are read as J1939 (address claim, request, Proprietary A commands,
Proprietary B feedback), 11-bit frames as CANopen (NMT, EMCY, TPDO1/RPDO1, SDO, heartbeat), error
frames as SocketCAN error classes.

Only frames of the configured actuators are read as LA25 commands and feedback (``Attribution``:
their J1939 addresses and CANopen node ids, the feedback and command PGNs, each actuator's payload
layout; defaults: spike_left 0x20, spike_right 0x21, tool 0x22, feedback on 0xFF00, commands on
0xEF00, as the driver's). A Proprietary B frame from another source, or on another PGN, is not
guessed at: it comes out as ``{"type": "unattributed", "reason": ...}``, as does any other frame
this decoder cannot put to an actuator. Address claims, requests, NMT and bus errors concern the
whole bus and are always decoded.
"""

from __future__ import annotations

import dataclasses
import io
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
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


# the driver's defaults (drivers.la25.backend), repeated here so that decoding needs no python-can
DEFAULT_DEVICES: dict[int, str] = {0x20: "spike_left", 0x21: "spike_right", 0x22: "tool"}
DEFAULT_OWN_ADDRESS = 0xF9


@dataclass(frozen=True)
class Attribution:
    """Which frames belong to which actuator: what ``decode la25`` reads as LA25 commands and feedback.

    ``devices``: J1939 source address -> device name; ``nodes``: CANopen node id -> name (default: as
    the addresses); ``feedback_pgns`` / ``command_pgn``: the PGNs that carry them; ``layouts``: a
    device's (command, feedback) payload layouts where they are not the defaults.
    """

    devices: Mapping[int, str] = field(default_factory=lambda: dict(DEFAULT_DEVICES))
    nodes: Mapping[int, str] | None = None
    feedback_pgns: frozenset[int] = frozenset({j1939.PGN_PROPRIETARY_B_FIRST})
    command_pgn: int = j1939.PGN_PROPRIETARY_A
    own_address: int = DEFAULT_OWN_ADDRESS
    layouts: Mapping[str, tuple[CommandLayout, FeedbackLayout]] = field(default_factory=dict)
    tpdo_ids: Mapping[int, str] = field(default_factory=dict)  # CANopen feedback COB-ID -> device
    rpdo_ids: Mapping[int, str] = field(default_factory=dict)  # CANopen command COB-ID -> device

    def __post_init__(self) -> None:
        for address, name in self.devices.items():
            if not (isinstance(address, int) and 0 <= address <= 0xFD) or not name:
                raise La25Error(f"actuator address must be 0x00..0xFD with a name, got {address!r}={name!r}")
        for pgn in (*self.feedback_pgns, self.command_pgn):
            if not (isinstance(pgn, int) and 0 <= pgn <= 0x3FFFF):
                raise La25Error(f"pgn must be an 18-bit number, got {pgn!r}")
        nodes = dict(self.nodes) if self.nodes is not None else {
            min(a, 127) or 1: n for a, n in self.devices.items()}
        object.__setattr__(self, "nodes", nodes)
        tpdo = {canopen.COB_TPDO1 + node: n for node, n in nodes.items()}
        rpdo = {canopen.COB_RPDO1 + node: n for node, n in nodes.items()}
        object.__setattr__(self, "tpdo_ids", {**tpdo, **self.tpdo_ids})
        object.__setattr__(self, "rpdo_ids", {**rpdo, **self.rpdo_ids})

    def layout(self, device: str) -> tuple[CommandLayout, FeedbackLayout]:
        return self.layouts.get(device, (_COMMAND, _FEEDBACK))

    def describe(self) -> str:
        addrs = ", ".join(f"{n} 0x{a:02X}" for a, n in sorted(self.devices.items()))
        pgns = ", ".join(f"0x{p:04X}" for p in sorted(self.feedback_pgns))
        return f"actuators {addrs}; feedback pgn {pgns}; command pgn 0x{self.command_pgn:04X}"

    @classmethod
    def from_settings(cls, settings: Mapping[str, Mapping[str, Any]]) -> Attribution:
        """From a config's LA25 devices: device name -> its ``settings`` table (``La25Settings``)."""
        from .backend import DEFAULT_ADDRESSES, La25Settings

        devices: dict[int, str] = {}
        nodes: dict[int, str] = {}
        layouts: dict[str, tuple[CommandLayout, FeedbackLayout]] = {}
        pgns: set[int] = set()
        command_pgns: set[int] = set()
        own: set[int] = set()
        tpdo: dict[int, str] = {}
        rpdo: dict[int, str] = {}
        for name, raw in settings.items():
            s = La25Settings.model_validate(dict(raw))
            address = s.address if s.address is not None else DEFAULT_ADDRESSES.get(name, 0x20)
            node = s.node_id if s.node_id is not None else min(address, 127) or 1
            devices[address], nodes[node] = name, name
            layouts[name] = (s.layout.command, s.layout.feedback)
            pgns.add(s.layout.feedback_pgn)
            command_pgns.add(s.layout.command_pgn)
            own.add(s.own_address)
            if s.layout.tpdo_cob_id is not None:
                tpdo[s.layout.tpdo_cob_id] = name
            if s.layout.rpdo_cob_id is not None:
                rpdo[s.layout.rpdo_cob_id] = name
        if not devices:
            return cls()
        if len(command_pgns) > 1:
            raise La25Error(f"the actuators use different command pgns ({sorted(command_pgns)}): decode one at a time")
        return cls(devices, nodes, frozenset(pgns), command_pgns.pop(), min(own), layouts, tpdo, rpdo)


_COMMAND = CommandLayout()
_FEEDBACK = FeedbackLayout()
_COMMAND_NAMES = {"MoveTo": "move_to", "RunIn": "run_in", "RunOut": "run_out", "Stop": "stop",
                  "ClearError": "clear_error"}


def decode_capture(data: bytes, attribution: Attribution | None = None) -> Iterator[dict[str, Any]]:
    """One dict per frame (with a "type"), or ``{"error": reason, "raw": hex}`` per unreadable one.
    LA25 commands and feedback only from the actuators of ``attribution`` (default: the driver's)."""
    att = attribution or Attribution()
    if data.startswith(b"LOGG"):
        yield from _python_can("blf", data, att)
        return
    text = data.decode("utf-8", errors="replace")
    head = text.lstrip()[:200].lower()
    if head.startswith(("date ", "base ")):
        yield from _python_can("asc", data, att)
    elif head.startswith(";$fileversion"):
        yield from _python_can("trc", data, att)
    elif head.startswith("timestamp,arbitration_id"):
        yield from _python_can("csv", data, att)
    else:
        for item in _candump(text.splitlines()):
            yield item if isinstance(item, dict) else describe(item, att)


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


def _python_can(kind: str, data: bytes, att: Attribution) -> Iterator[dict[str, Any]]:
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
                                 msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame), att)
    except Exception as exc:  # python-can's readers raise anything on a damaged file
        yield {"error": f"{kind} reader: {type(exc).__name__}: {exc}", "raw": data[:64].hex()}


# ------------------------------------------------------------------------------------------ frames


def describe(f: Frame, attribution: Attribution | None = None) -> dict[str, Any]:
    """One decoded frame as a plain dict (JSON-ready)."""
    att = attribution or Attribution()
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
            out.update(_j1939(f, att))
        else:
            out.update(_canopen(f, att))
    except La25Error as exc:
        return {"error": str(exc), "raw": f.data.hex(), "can_id": out["can_id"], "t": f.t}
    return out


def _unattributed(reason: str) -> dict[str, Any]:
    return {"type": "unattributed", "reason": reason}


def _command(data: bytes, layout: CommandLayout) -> dict[str, Any]:
    cmd = decode_command(layout, data)
    d = {k: v for k, v in dataclasses.asdict(cmd).items() if v is not None}
    return {"type": "command", "command": _COMMAND_NAMES[type(cmd).__name__], **d}


def _feedback(data: bytes, layout: FeedbackLayout) -> dict[str, Any]:
    fb = decode_feedback(layout, data)
    d = dataclasses.asdict(fb)
    for k in ("raw", "device", "source", "speed_pct"):
        d.pop(k)
    d["actuator_error"] = d.pop("error")  # "error" is reserved for rejected frames
    return {"type": "feedback", **d}


def _j1939(f: Frame, att: Attribution) -> dict[str, Any]:
    jid = j1939.unpack_id(f.arbitration_id)
    out: dict[str, Any] = {"pgn": f"{jid.pgn:04X}", "source": jid.source, "priority": jid.priority}
    if jid.is_pdu1:
        out["destination"] = jid.destination
    known = att.devices
    if jid.pgn == j1939.PGN_ADDRESS_CLAIMED:
        if len(f.data) != 8:
            raise La25Error(f"address claim with {len(f.data)} data bytes (needs 8)")
        name = j1939.J1939Name.decode(f.data)
        out.update(type="address_claimed", address=jid.source, name=f"{name.to_int():016X}",
                   name_fields=dataclasses.asdict(name), cannot_claim=jid.source == j1939.NULL_ADDRESS)
        if jid.source in known:
            out["device"] = known[jid.source]
    elif jid.pgn == j1939.PGN_REQUEST:
        requested = j1939.decode_request(f.data)
        if requested is None:
            raise La25Error(f"request with {len(f.data)} data bytes (needs 3)")
        out.update(type="request", requested_pgn=f"{requested:04X}")
    elif jid.pgn == att.command_pgn and jid.is_pdu1 and jid.destination in known:
        device = known[jid.destination]
        out.update(device=device, **_command(f.data, att.layout(device)[0]))
    elif jid.pgn in att.feedback_pgns and jid.source in known and (
            not jid.is_pdu1 or jid.destination in (att.own_address, j1939.GLOBAL_ADDRESS)):
        device = known[jid.source]
        out.update(device=device, **_feedback(f.data, att.layout(device)[1]))
    elif jid.pgn == att.command_pgn:
        out.update(_unattributed(f"command pgn 0x{jid.pgn:04X} to 0x{jid.destination:02X}: "
                                 f"not a configured actuator ({att.describe()})"))
    elif jid.pgn in att.feedback_pgns:
        out.update(_unattributed(f"feedback pgn 0x{jid.pgn:04X} from 0x{jid.source:02X}: "
                                 f"not a configured actuator ({att.describe()})"))
    elif jid.source in known and j1939.is_proprietary_b(jid.pgn):
        out.update(_unattributed(f"pgn 0x{jid.pgn:04X} from {known[jid.source]} (0x{jid.source:02X}) is not "
                                 f"its feedback pgn ({att.describe()})"))
    else:
        out.update(_unattributed(f"pgn 0x{jid.pgn:04X} from 0x{jid.source:02X}: not an LA25 frame "
                                 f"({att.describe()})"))
    return out


def _canopen(f: Frame, att: Attribution) -> dict[str, Any]:
    cob = f.arbitration_id
    function, node = cob & 0x780, cob & 0x7F
    if cob == canopen.COB_NMT:
        if len(f.data) != 2:
            raise La25Error(f"NMT with {len(f.data)} data bytes (needs 2)")
        return {"type": "nmt", "command": f.data[0], "node_id": f.data[1]}
    if cob in att.tpdo_ids:
        device = att.tpdo_ids[cob]
        return {"node_id": node, "device": device, **_feedback(f.data, att.layout(device)[1])}
    if cob in att.rpdo_ids:
        device = att.rpdo_ids[cob]
        return {"node_id": node, "device": device, **_command(f.data, att.layout(device)[0])}
    nodes = att.nodes or {}
    if node == 0 or node not in nodes:
        return {"node_id": node, **_unattributed(f"CANopen COB-ID 0x{cob:03X} (node {node}): not a configured "
                                                 f"actuator ({att.describe()})")}
    device = nodes[node]
    if function == canopen.COB_HEARTBEAT and len(f.data) == 1:
        state = f.data[0] & 0x7F
        name = canopen.NmtState(state).name.lower() if state in set(canopen.NmtState) else f"0x{state:02X}"
        return {"type": "heartbeat", "node_id": node, "device": device, "state": name}
    if function == canopen.COB_EMCY and len(f.data) == 8:
        return {"type": "emergency", "node_id": node, "device": device,
                "error_code": int.from_bytes(f.data[0:2], "little"), "error_register": f.data[2]}
    if function in (canopen.COB_SDO_RX, canopen.COB_SDO_TX) and len(f.data) == 8:
        return {"type": "sdo_request" if function == canopen.COB_SDO_RX else "sdo_response", "node_id": node,
                "device": device, "index": f"{int.from_bytes(f.data[1:3], 'little'):04X}", "subindex": f.data[3]}
    return {"type": "canopen", "node_id": node, "device": device}
