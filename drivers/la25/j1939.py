"""SAE J1939 framing primitives (pure, sans-IO).

29-bit identifier layout (J1939-21)::

    bit 28..26  priority (3)
    bit 25      EDP (extended data page)
    bit 24      DP  (data page)
    bit 23..16  PF  (PDU format)
    bit 15..8   PS  (PDU specific: destination address if PF < 240, group extension otherwise)
    bit  7..0   SA  (source address)

PGN = EDP | DP | PF | (PS if PDU2 else 0), an 18-bit number. For PDU1 PGNs (PF < 240) the low byte of the
PGN is always 0 and the destination address travels in PS; PDU2 PGNs (PF >= 240) are broadcast only.

NAME (J1939-81), a 64-bit number sent little-endian in the Address Claimed frame (PGN 0xEE00)::

    bit  0..20  identity number (21)        bit 49..55  vehicle system (7)
    bit 21..31  manufacturer code (11)      bit 56..59  vehicle system instance (4)
    bit 32..34  ECU instance (3)            bit 60..62  industry group (3)
    bit 35..39  function instance (5)       bit 63      arbitrary address capable (1)
    bit 40..47  function (8)
    bit 48      reserved (1)

Test vectors (protocols.md §4.2, public candump): ``18EAFFFE [3] 00 EE 00`` is a request for address
claimed from the null address to global; ``18EEFF51 [8] 81 77 66 55 44 33 22 11`` is SA 0x51 claiming
with NAME 0x1122334455667781.

All functions here are pure; they raise only :class:`La25Error` for bad arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "DEFAULT_PRIORITY",
    "GLOBAL_ADDRESS",
    "ID_MASK",
    "NULL_ADDRESS",
    "PGN_ADDRESS_CLAIMED",
    "PGN_COMMANDED_ADDRESS",
    "PGN_PROPRIETARY_A",
    "PGN_PROPRIETARY_B_FIRST",
    "PGN_PROPRIETARY_B_LAST",
    "PGN_REQUEST",
    "J1939Id",
    "J1939Name",
    "La25Error",
    "address_claim_frame",
    "cannot_claim_frame",
    "decode_request",
    "is_pdu1",
    "is_proprietary_b",
    "pack_id",
    "proprietary_a_id",
    "proprietary_b_id",
    "request_address_claim_frame",
    "request_frame",
    "unpack_id",
]


class La25Error(ValueError):
    """Bad argument to an encoder, or a bad layout. Decoders never raise it for received frames."""


ID_MASK = 0x1FFFFFFF
GLOBAL_ADDRESS = 0xFF
NULL_ADDRESS = 0xFE
DEFAULT_PRIORITY = 6

PGN_PROPRIETARY_A = 0xEF00  # 61184, destination-specific (PDU1)
PGN_PROPRIETARY_B_FIRST = 0xFF00  # 65280, broadcast (PDU2)
PGN_PROPRIETARY_B_LAST = 0xFFFF  # 65535
PGN_ADDRESS_CLAIMED = 0xEE00  # 60928
PGN_REQUEST = 0xEA00  # 59904
PGN_COMMANDED_ADDRESS = 0xFED8  # 65240

_PGN_MAX = 0x3FFFF
_PDU2_THRESHOLD = 240


def _check_int(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise La25Error(f"{name} must be an int, got {value!r}")
    if not lo <= value <= hi:
        raise La25Error(f"{name} must be in 0x{lo:X}..0x{hi:X}, got 0x{value:X}")
    return value


def is_pdu1(pgn: int) -> bool:
    """True if ``pgn`` is destination-specific (PDU format < 240)."""
    return ((pgn >> 8) & 0xFF) < _PDU2_THRESHOLD


def is_proprietary_b(pgn: int) -> bool:
    return PGN_PROPRIETARY_B_FIRST <= pgn <= PGN_PROPRIETARY_B_LAST


@dataclass(frozen=True, slots=True)
class J1939Id:
    """A decoded 29-bit identifier. ``destination`` is GLOBAL_ADDRESS for PDU2 (broadcast) PGNs."""

    priority: int
    pgn: int
    source: int
    destination: int = GLOBAL_ADDRESS

    @property
    def pdu_format(self) -> int:
        return (self.pgn >> 8) & 0xFF

    @property
    def is_pdu1(self) -> bool:
        return is_pdu1(self.pgn)

    def pack(self) -> int:
        return pack_id(self.priority, self.pgn, self.source, self.destination)


def pack_id(priority: int, pgn: int, source: int, destination: int = GLOBAL_ADDRESS) -> int:
    """Build a 29-bit identifier.

    For a PDU1 PGN the PGN's low byte must be 0 and ``destination`` goes into PS. For a PDU2 PGN the low
    byte is the group extension and ``destination`` must be left at GLOBAL_ADDRESS (0xFF).
    """
    _check_int("priority", priority, 0, 7)
    _check_int("pgn", pgn, 0, _PGN_MAX)
    _check_int("source", source, 0, 0xFF)
    _check_int("destination", destination, 0, 0xFF)
    if is_pdu1(pgn):
        if pgn & 0xFF:
            raise La25Error(f"PDU1 pgn 0x{pgn:X} must have a zero low byte (it carries the destination)")
        ps = destination
    else:
        if destination != GLOBAL_ADDRESS:
            raise La25Error(
                f"pgn 0x{pgn:X} is PDU2 (broadcast); destination 0x{destination:02X} cannot be encoded"
            )
        ps = pgn & 0xFF
    return (priority << 26) | ((pgn & 0x3FF00) << 8) | (ps << 8) | source


def unpack_id(arbitration_id: int) -> J1939Id:
    """Split a 29-bit identifier. Raises La25Error only if the id is not a 29-bit non-negative int."""
    _check_int("arbitration_id", arbitration_id, 0, ID_MASK)
    priority = (arbitration_id >> 26) & 0x7
    edp_dp_pf = (arbitration_id >> 16) & 0x3FF
    ps = (arbitration_id >> 8) & 0xFF
    source = arbitration_id & 0xFF
    if (edp_dp_pf & 0xFF) < _PDU2_THRESHOLD:
        return J1939Id(priority, edp_dp_pf << 8, source, ps)
    return J1939Id(priority, (edp_dp_pf << 8) | ps, source, GLOBAL_ADDRESS)


def proprietary_a_id(destination: int, source: int, priority: int = DEFAULT_PRIORITY) -> int:
    """Identifier for Proprietary A (PGN 0xEF00), destination-specific: e.g. 6, 0x13, 0xFE -> 0x18EF13FE."""
    return pack_id(priority, PGN_PROPRIETARY_A, source, destination)


def proprietary_b_id(
    source: int, pgn: int = PGN_PROPRIETARY_B_FIRST, priority: int = DEFAULT_PRIORITY
) -> int:
    """Identifier for Proprietary B (PGN 0xFF00-0xFFFF, broadcast): e.g. SA 0x20, 0xFF00 -> 0x18FF0020."""
    _check_int("pgn", pgn, PGN_PROPRIETARY_B_FIRST, PGN_PROPRIETARY_B_LAST)
    return pack_id(priority, pgn, source)


# --------------------------------------------------------------------------------------------- NAME

_NAME_FIELDS: tuple[tuple[str, int, int], ...] = (
    # (field, lowest bit, width)
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("reserved", 48, 1),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)


@dataclass(frozen=True, slots=True)
class J1939Name:
    """The 64-bit J1939-81 NAME, field by field."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    reserved: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: int = 0

    def to_int(self) -> int:
        value = 0
        for field, shift, width in _NAME_FIELDS:
            v = getattr(self, field)
            _check_int(f"NAME.{field}", v, 0, (1 << width) - 1)
            value |= v << shift
        return value

    @classmethod
    def from_int(cls, value: int) -> J1939Name:
        _check_int("NAME", value, 0, (1 << 64) - 1)
        kwargs = {field: (value >> shift) & ((1 << width) - 1) for field, shift, width in _NAME_FIELDS}
        return cls(**kwargs)

    def encode(self) -> bytes:
        """8 bytes, little-endian (as sent in the Address Claimed data field)."""
        return self.to_int().to_bytes(8, "little")

    @classmethod
    def decode(cls, data: bytes) -> J1939Name:
        if len(data) != 8:
            raise La25Error(f"NAME must be 8 bytes, got {len(data)}")
        return cls.from_int(int.from_bytes(data, "little"))


def _name_int(name: J1939Name | int) -> int:
    if isinstance(name, J1939Name):
        return name.to_int()
    return _check_int("NAME", name, 0, (1 << 64) - 1)


def address_claim_frame(
    source: int, name: J1939Name | int, priority: int = DEFAULT_PRIORITY
) -> tuple[int, bytes]:
    """Address Claimed (PGN 0xEE00) to global from ``source``: ``(arbitration_id, 8-byte NAME)``."""
    return pack_id(priority, PGN_ADDRESS_CLAIMED, source), _name_int(name).to_bytes(8, "little")


def cannot_claim_frame(name: J1939Name | int, priority: int = DEFAULT_PRIORITY) -> tuple[int, bytes]:
    """Cannot Claim Address: an Address Claimed frame sent from the null address 0xFE."""
    return address_claim_frame(NULL_ADDRESS, name, priority)


def request_frame(
    requested_pgn: int,
    source: int,
    destination: int = GLOBAL_ADDRESS,
    priority: int = DEFAULT_PRIORITY,
) -> tuple[int, bytes]:
    """Request (PGN 0xEA00): 3 data bytes, the requested PGN little-endian."""
    _check_int("requested_pgn", requested_pgn, 0, _PGN_MAX)
    return pack_id(priority, PGN_REQUEST, source, destination), requested_pgn.to_bytes(3, "little")


def request_address_claim_frame(
    source: int = NULL_ADDRESS, destination: int = GLOBAL_ADDRESS, priority: int = DEFAULT_PRIORITY
) -> tuple[int, bytes]:
    """Request for Address Claimed: defaults give ``18EAFFFE [3] 00 EE 00``."""
    return request_frame(PGN_ADDRESS_CLAIMED, source, destination, priority)


def decode_request(data: bytes) -> int | None:
    """The PGN asked for by a Request frame's data, or None if the data is shorter than 3 bytes."""
    if len(data) < 3:
        return None
    return int.from_bytes(bytes(data[:3]), "little") & _PGN_MAX
