"""VectorNav VN-100 IMU driver pieces.

``protocol`` is the pure sans-IO codec (bytes in, typed events out) shared by the daemon driver
and the simulator; ``fields`` is the binary field size table; ``bench`` measures decode speed.
"""

from .fields import (
    ERR_INSUFFICIENT_BAUD_RATE,
    ERROR_NAMES,
    MAX_PACKET_SIZE,
    FieldDef,
    Vn100Error,
    field_masks,
    fits_baud,
    output_size,
    packet_size,
)
from .protocol import (
    IMU_RATE_HZ,
    AsciiSentence,
    BinaryOutputConfig,
    BinaryPacket,
    Decoder,
    Event,
    RegisterReply,
    Rejected,
    VnError,
    Ymr,
    async_output_pause,
    async_output_resume,
    binary_output,
    binary_output_command,
    checksum8,
    crc16,
    encode_binary_packet,
    read_register,
    write_register,
)

__all__ = [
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
    "async_output_pause",
    "async_output_resume",
    "binary_output",
    "binary_output_command",
    "checksum8",
    "crc16",
    "encode_binary_packet",
    "field_masks",
    "fits_baud",
    "output_size",
    "packet_size",
    "read_register",
    "write_register",
]
