"""Trimble SPS930 / Trimble GNSS wire codecs: NMEA 0183 and Trimcomm/GSOF.

Pure sans-IO (h11 style): ``decoder.feed(bytes) -> list[event]``, no I/O and no
asyncio, so the serial/TCP transports, the simulators and the fuzz tests share
one implementation.  Decoders never raise on input (bad input becomes
:class:`Rejected`); encoders raise :class:`TrimbleError` for unencodable
arguments.  See protocols.md §3 for the formats and the UNCONFIRMED items
(type-5 north/east order, PJK quality 10).
"""

from .errors import Rejected, TrimbleError
from .gsof import (
    GENOUT,
    LOCAL_ZONE_NORTH_FIRST_DEFAULT,
    Attitude,
    CurrentTime,
    Dop,
    Ecef,
    GsofDecoder,
    GsofRecord,
    LatLonHeight,
    LocalZone,
    PositionTime,
    Sigma,
    TransmissionEnd,
    TrimcommPacket,
    UnknownRecord,
    Velocity,
    encode_frame,
    encode_genout,
    encode_record,
)
from .gsof import Event as GsofEvent
from .nmea import Event as NmeaEvent
from .nmea import Gga, Gst, NmeaDecoder, Pjk, Sentence, encode_sentence, nmea_checksum

__all__ = [
    "GENOUT",
    "LOCAL_ZONE_NORTH_FIRST_DEFAULT",
    "Attitude",
    "CurrentTime",
    "Dop",
    "Ecef",
    "Gga",
    "GsofDecoder",
    "GsofEvent",
    "GsofRecord",
    "Gst",
    "LatLonHeight",
    "LocalZone",
    "NmeaDecoder",
    "NmeaEvent",
    "Pjk",
    "PositionTime",
    "Rejected",
    "Sentence",
    "Sigma",
    "TransmissionEnd",
    "TrimbleError",
    "TrimcommPacket",
    "UnknownRecord",
    "Velocity",
    "encode_frame",
    "encode_genout",
    "encode_record",
    "encode_sentence",
    "nmea_checksum",
]
