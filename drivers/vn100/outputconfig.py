"""Binary output registers 75..77: which fields the sensor streams, and how fast.

Why a module of its own: this is where the two halves of the protocol meet — the binary field masks
of :mod:`.fields` written and read back through an ASCII register command of :mod:`.sentences` — so
neither framing module has to depend on the other for it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .fields import GroupSpec, Vn100Error, field_defs, field_masks, packet_size
from .sentences import RegisterReply, write_register

__all__ = [
    "BINARY_OUTPUT_REGISTERS",
    "IMU_RATE_HZ",
    "BinaryOutputConfig",
    "binary_output",
    "binary_output_command",
]

IMU_RATE_HZ = 800  # VN-100 binary output base rate; output rate = 800 / RateDivisor
BINARY_OUTPUT_REGISTERS = (75, 76, 77)


@dataclass(frozen=True, slots=True)
class BinaryOutputConfig:
    """Contents of binary output register 75/76/77."""

    register: int
    async_mode: int  # 0 off, 1 port 1, 2 port 2, 3 both
    rate_divisor: int  # output rate = 800 Hz / rate_divisor
    masks: dict[int, int]

    @property
    def rate_hz(self) -> float:
        return IMU_RATE_HZ / self.rate_divisor

    @property
    def packet_size(self) -> int:
        return packet_size(self.masks)

    def to_command(self, *, pad_fields: bool = False) -> bytes:
        """``$VNWRG,75,<mode>,<div>,<groups hex>,<mask hex>...``; ``pad_fields`` -> ``%04X``."""
        fmt = "{:04X}" if pad_fields else "{:X}"
        groups = sum(self.masks)
        return write_register(self.register, self.async_mode, self.rate_divisor, f"{groups:X}",
                              *(fmt.format(m) for m in self.masks.values()))

    @classmethod
    def from_reply(cls, reply: RegisterReply) -> BinaryOutputConfig:
        """Parse a ``$VNRRG,75,...`` reply (or a host's ``$VNWRG,75,...`` seen by a simulator)."""
        v = reply.values
        try:
            mode, div, groups = int(v[0]), int(v[1]), int(v[2], 16)
            gbits = [1 << b for b in range(8) if groups >> b & 1]
            masks = {g: int(m, 16) for g, m in zip(gbits, v[3:], strict=True)}
        except (ValueError, IndexError) as exc:
            raise Vn100Error(f"not a binary output register reply: {v!r}") from exc
        return binary_output(div, masks, register=reply.register, async_mode=mode)


def binary_output(rate_divisor: int, groups: GroupSpec, *, register: int = 75,
                  async_mode: int = 1) -> BinaryOutputConfig:
    """Validated register-75..77 configuration (``rate_divisor`` on the 800 Hz base)."""
    if register not in BINARY_OUTPUT_REGISTERS:
        raise Vn100Error(f"binary output registers are 75..77, got {register!r}")
    if async_mode not in (0, 1, 2, 3):
        raise Vn100Error(f"async mode must be 0..3, got {async_mode!r}")
    if isinstance(rate_divisor, bool) or not isinstance(rate_divisor, int) or not 0 < rate_divisor <= 0xFFFF:
        raise Vn100Error(f"rate divisor must be 1..65535, got {rate_divisor!r}")
    masks = field_masks(groups)
    field_defs(masks)  # sizes must be known, or the decoder could not frame the packets
    return BinaryOutputConfig(register, async_mode, rate_divisor, masks)


def binary_output_command(rate_divisor: int, groups: GroupSpec, *, register: int = 75,
                          async_mode: int = 1, pad_fields: bool = False) -> bytes:
    """Shortcut: the ``$VNWRG,75,...`` bytes for :func:`binary_output`."""
    cfg = binary_output(rate_divisor, groups, register=register, async_mode=async_mode)
    return cfg.to_command(pad_fields=pad_fields)
