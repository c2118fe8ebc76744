"""VN-100 binary output groups and the per-field size/layout table.

Binary packets carry no length: the receiver must know the size of every field selected in the
header to find the CRC, so this table *is* the framing.  Sizes and bit positions follow
`/work/shared/reference/protocols.md` §2.5 (VectorNav library ``BinaryPacketGroupLengths``);
layouts are little-endian ``struct`` codes.  A field with ``fmt=None`` has a known size but no
decoded meaning: the decoder skips it by size instead of rejecting the packet.  The helpers at
the bottom size a configured output (so a simulator can refuse a config with ``$VNERR,12``);
:class:`Vn100Error` lives here so every codec module shares it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TypeAlias


class Vn100Error(ValueError):
    """Bad argument to an encoder/helper of this module (never raised for received bytes)."""


#: $VNERR codes (VectorNav library SENSORERROR enum).
ERROR_NAMES: dict[int, str] = {
    1: "hard fault",
    2: "serial buffer overflow",
    3: "invalid checksum",
    4: "invalid command",
    5: "not enough parameters",
    6: "too many parameters",
    7: "invalid parameter",
    8: "invalid register",
    9: "unauthorized access",
    10: "watchdog reset",
    11: "output buffer overflow",
    12: "insufficient baud rate",
    255: "error buffer overflow",
}
ERR_INSUFFICIENT_BAUD_RATE = 12

GROUP_COMMON = 0x01
GROUP_TIME = 0x02
GROUP_IMU = 0x04
GROUP_GPS = 0x08
GROUP_ATTITUDE = 0x10
GROUP_INS = 0x20
GROUP_GPS2 = 0x40

#: Group bit -> short lowercase name used in field keys (``"common.YawPitchRoll"``).
GROUP_NAMES: dict[int, str] = {
    GROUP_COMMON: "common",
    GROUP_TIME: "time",
    GROUP_IMU: "imu",
    GROUP_GPS: "gps",
    GROUP_ATTITUDE: "attitude",
    GROUP_INS: "ins",
    GROUP_GPS2: "gps2",
}
GROUP_BY_NAME: dict[str, int] = {v: k for k, v in GROUP_NAMES.items()}


@dataclass(frozen=True, slots=True)
class FieldDef:
    """One binary output field: where it sits in the header masks and how to read it."""

    group: int
    bit: int
    name: str
    size: int
    fmt: str | None  # struct codes without byte-order prefix; None = skip by size

    @property
    def mask(self) -> int:
        return 1 << self.bit

    @property
    def key(self) -> str:
        return f"{GROUP_NAMES[self.group]}.{self.name}"

    @property
    def count(self) -> int:
        """Number of values ``struct`` yields for this field (0 when skipped)."""
        return 0 if self.fmt is None else len(struct.unpack("<" + self.fmt, bytes(self.size)))


def _group(group: int, spec: list[tuple[str, int, str | None]]) -> dict[int, FieldDef]:
    return {bit: FieldDef(group, bit, name, size, fmt) for bit, (name, size, fmt) in enumerate(spec)}


# Common group (0x01), bits 0..14.
_COMMON = _group(GROUP_COMMON, [
    ("TimeStartup", 8, "Q"),      # ns since power-up
    ("TimeGps", 8, "Q"),          # ns, GNSS models only
    ("TimeSyncIn", 8, "Q"),       # ns since last SyncIn
    ("YawPitchRoll", 12, "3f"),   # deg, 3-2-1 Euler, body w.r.t. NED
    ("Quaternion", 16, "4f"),     # x, y, z, w (scalar LAST)
    ("AngularRate", 12, "3f"),    # rad/s, bias-compensated, body
    ("Position", 24, "3d"),       # LLA deg, deg, m (INS models)
    ("Velocity", 12, "3f"),       # NED m/s (INS models)
    ("Accel", 12, "3f"),          # m/s^2, includes gravity
    ("Imu", 24, "6f"),            # uncomp accel xyz m/s^2, uncomp gyro xyz rad/s
    ("MagPres", 20, "5f"),        # mag xyz Gauss, temp degC, pressure kPa
    ("DeltaTheta", 28, "7f"),     # dtime s, dtheta xyz, dvel xyz
    ("InsStatus", 2, "H"),
    ("SyncInCnt", 4, "I"),
    ("TimeGpsPps", 8, "Q"),       # ns
])

# Time group (0x02), bits 0..7.  TimeUTC's internal layout is not in protocols.md: skipped by size.
_TIME = _group(GROUP_TIME, [
    ("TimeStartup", 8, "Q"),
    ("TimeGps", 8, "Q"),
    ("GpsTow", 8, "Q"),
    ("GpsWeek", 2, "H"),
    ("TimeSyncIn", 8, "Q"),
    ("TimeGpsPps", 8, "Q"),
    ("TimeUTC", 8, None),
    ("SyncInCnt", 4, "I"),
])

# IMU group (0x04), bits 0..11 documented; bit 12 (40 bytes) only from the vendor size table.
_IMU = _group(GROUP_IMU, [
    ("ImuStatus", 2, "H"),
    ("UncompMag", 12, "3f"),
    ("UncompAccel", 12, "3f"),
    ("UncompGyro", 12, "3f"),
    ("Temp", 4, "f"),
    ("Pres", 4, "f"),
    ("DeltaTheta", 16, "4f"),     # dtime s, dtheta xyz
    ("DeltaVel", 12, "3f"),
    ("Mag", 12, "3f"),
    ("Accel", 12, "3f"),
    ("AngularRate", 12, "3f"),
    ("SensSat", 2, "H"),
    ("ImuBit12", 40, None),       # size from vendor table, meaning UNCONFIRMED
])

# Attitude group (0x10), bits 0..8 documented; bits 9..11 sizes only from the vendor size table.
_ATTITUDE = _group(GROUP_ATTITUDE, [
    ("VpeStatus", 2, "H"),
    ("YawPitchRoll", 12, "3f"),
    ("Quaternion", 16, "4f"),
    ("DCM", 36, "9f"),
    ("MagNed", 12, "3f"),
    ("AccelNed", 12, "3f"),
    ("LinearAccelBody", 12, "3f"),
    ("LinearAccelNed", 12, "3f"),
    ("YprU", 12, "3f"),
    ("AttitudeBit9", 12, None),   # size from vendor table, meaning UNCONFIRMED
    ("AttitudeBit10", 28, None),  # idem
    ("AttitudeBit11", 24, None),  # idem
])

#: group bit -> {field bit -> FieldDef}.  GPS, INS and GPS2 sizes are not documented for the
#: VN-100 in protocols.md, so any field selected in those groups makes a packet unparseable.
FIELDS: dict[int, dict[int, FieldDef]] = {
    GROUP_COMMON: _COMMON,
    GROUP_TIME: _TIME,
    GROUP_IMU: _IMU,
    GROUP_GPS: {},
    GROUP_ATTITUDE: _ATTITUDE,
    GROUP_INS: {},
    GROUP_GPS2: {},
}

#: "group.Field" -> FieldDef, for name-based configuration and encoding.
FIELDS_BY_KEY: dict[str, FieldDef] = {f.key: f for g in FIELDS.values() for f in g.values()}

#: Largest packet the table can describe (header + every known field + CRC); bounds buffers.
MAX_PACKET_SIZE: int = (
    2 + 2 * len(FIELDS) + sum(f.size for g in FIELDS.values() for f in g.values()) + 2
)


# --------------------------------------------------------------------- sizes of a configuration

GroupSpec: TypeAlias = (
    Mapping[int, int | Iterable[str]] | Mapping[str, int | Iterable[str]]
    | Mapping[int | str, int | Iterable[str]]
)


def field_masks(groups: GroupSpec) -> dict[int, int]:
    """Normalise ``{group: mask | field names}`` to ``{group bit: mask}`` in group order.

    Groups may be given as bit (``0x01``) or name (``"common"``); fields as an int mask or names
    (``"YawPitchRoll"`` or ``"common.YawPitchRoll"``).
    """
    out: dict[int, int] = {}
    for g, spec in groups.items():
        gbit = GROUP_BY_NAME.get(g) if isinstance(g, str) else g
        if not isinstance(gbit, int) or gbit not in GROUP_NAMES:
            raise Vn100Error(f"unknown group {g!r}")
        if isinstance(spec, int):
            mask = spec
        else:
            mask = 0
            gname = GROUP_NAMES[gbit]
            for name in spec:
                if not isinstance(name, str):
                    raise Vn100Error(f"field names must be str, got {name!r}")
                d = FIELDS_BY_KEY.get(name if "." in name else f"{gname}.{name}")
                if d is None or d.group != gbit:
                    raise Vn100Error(f"unknown field {name!r} in group {gname}")
                mask |= d.mask
        if not 0 < mask <= 0xFFFF:
            raise Vn100Error(f"field mask for group {g!r} must be 1..0xFFFF, got {mask!r}")
        out[gbit] = out.get(gbit, 0) | mask
    if not out:
        raise Vn100Error("no output groups selected")
    return dict(sorted(out.items()))


def field_defs(masks: Mapping[int, int]) -> list[FieldDef]:
    """Fields selected by ``masks`` in wire order; unknown sizes raise (nothing could frame them)."""
    defs = []
    for gbit, mask in masks.items():
        for bit in range(16):
            if mask >> bit & 1:
                d = FIELDS[gbit].get(bit)
                if d is None:
                    raise Vn100Error(f"size of group 0x{gbit:02X} field bit {bit} is not known")
                defs.append(d)
    return defs


def output_size(groups: GroupSpec) -> int:
    """Payload bytes of a binary output configured with ``groups`` (no sync/header/CRC)."""
    return sum(d.size for d in field_defs(field_masks(groups)))


def packet_size(groups: GroupSpec) -> int:
    """Total on-wire bytes of one packet: sync + group byte + masks + payload + CRC."""
    masks = field_masks(groups)
    return 2 + 2 * len(masks) + sum(d.size for d in field_defs(masks)) + 2


def line_bits_per_s(rate_hz: float, packet_bytes: int, *, ascii_rate_hz: float = 0.0,
                    ascii_bytes: int = 0) -> float:
    """Bits per second on an 8N1 line (10 bits per byte) of binary packets plus ASCII async output."""
    if min(rate_hz, packet_bytes, ascii_rate_hz, ascii_bytes) < 0:
        raise Vn100Error("rates and sizes must be >= 0")
    return (rate_hz * packet_bytes + ascii_rate_hz * ascii_bytes) * 10


def fits_baud(rate_hz: float, packet_bytes: int, baud: int, *, ascii_rate_hz: float = 0.0,
              ascii_bytes: int = 0) -> bool:
    """True if ``rate_hz`` packets of ``packet_bytes`` fit the line (10 bits per byte, 8N1).

    The sensor's ASCII async output (registers 6/7) shares the line, so a configured one counts
    too: ``ascii_rate_hz`` sentences of ``ascii_bytes``. With register 6 at 0 only binary counts.
    """
    if baud <= 0 or rate_hz < 0 or packet_bytes < 0:
        raise Vn100Error("baud must be > 0 and rate/packet size >= 0")
    return line_bits_per_s(rate_hz, packet_bytes, ascii_rate_hz=ascii_rate_hz, ascii_bytes=ascii_bytes) <= baud
