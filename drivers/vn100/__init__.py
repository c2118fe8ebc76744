"""VectorNav VN-100 IMU driver pieces.

The pure sans-IO codec (bytes in, typed events out) shared by the daemon driver and the simulator:
``stream`` is the decoder for the interleaved byte stream, ``binary`` the binary packets, ``sentences``
the ASCII sentences, register commands and the ASCII async output (registers 6/7: type, rate, sentence
sizes), ``outputconfig`` the binary output registers 75..77 and
``fields`` the binary field size table; ``bench`` measures decode speed.
"""

from .binary import BinaryPacket, crc16, encode_binary_packet
from .fields import (
    ERR_INSUFFICIENT_BAUD_RATE,
    ERROR_NAMES,
    MAX_PACKET_SIZE,
    FieldDef,
    Vn100Error,
    field_masks,
    fits_baud,
    line_bits_per_s,
    output_size,
    packet_size,
)
from .outputconfig import IMU_RATE_HZ, BinaryOutputConfig, binary_output, binary_output_command
from .sentences import (
    ASCII_OUTPUT_BYTES,
    ASCII_OUTPUT_NAMES,
    AsciiSentence,
    RegisterReply,
    VnError,
    Ymr,
    ascii_output_sentence,
    async_output_pause,
    async_output_resume,
    checksum8,
    read_register,
    write_register,
)
from .stream import Decoder, Event, Rejected

__all__ = [
    "ASCII_OUTPUT_BYTES",
    "ASCII_OUTPUT_NAMES",
    "ERROR_NAMES",
    "ERR_INSUFFICIENT_BAUD_RATE",
    "IMU_RATE_HZ",
    "MAX_PACKET_SIZE",
    "AsciiSentence",
    "BinaryOutputConfig",
    "BinaryPacket",
    "Decoder",
    "Event",
    "FieldDef",
    "RegisterReply",
    "Rejected",
    "Vn100Error",
    "VnError",
    "Ymr",
    "ascii_output_sentence",
    "async_output_pause",
    "async_output_resume",
    "binary_output",
    "binary_output_command",
    "checksum8",
    "crc16",
    "encode_binary_packet",
    "field_masks",
    "fits_baud",
    "line_bits_per_s",
    "output_size",
    "packet_size",
    "read_register",
    "write_register",
]
