"""SocketCAN error frames (linux/can/error.h) classified into :class:`BusError`.

Why a module of its own: the kernel reports bus trouble the same way whatever runs on the bus, so the
shared bus supervision (:mod:`.canbus`), the capture decoder (:mod:`.decode`) and both profile decoders
classify error frames with this one function; nothing here is LINAK-specific.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = [
    "CAN_ERR_ACK",
    "CAN_ERR_BUSERROR",
    "CAN_ERR_BUSOFF",
    "CAN_ERR_CNT",
    "CAN_ERR_CRTL",
    "CAN_ERR_LOSTARB",
    "CAN_ERR_PROT",
    "CAN_ERR_RESTARTED",
    "CAN_ERR_TRX",
    "CAN_ERR_TX_TIMEOUT",
    "BusError",
    "BusErrorKind",
    "classify_error_frame",
]

BusErrorKind = Literal[
    "bus_off",
    "restarted",
    "controller",
    "no_ack",
    "protocol",
    "bus_error",
    "transceiver",
    "lost_arbitration",
    "tx_timeout",
    "error_counters",
    "unknown",
]


@dataclass(frozen=True, slots=True)
class BusError:
    """A SocketCAN error frame. ``kind`` is the most severe class present; ``classes`` lists all."""

    kind: BusErrorKind
    error_class: int
    classes: tuple[BusErrorKind, ...] = ()
    controller: tuple[str, ...] = ()
    tx_errors: int | None = None
    rx_errors: int | None = None
    raw: bytes = b""

    @property
    def bus_off(self) -> bool:
        return "bus_off" in self.classes

    @property
    def error_passive(self) -> bool:
        return "rx_passive" in self.controller or "tx_passive" in self.controller

    @property
    def error_warning(self) -> bool:
        return "rx_warning" in self.controller or "tx_warning" in self.controller


# linux/can/error.h: error class in can_id, details in data[].
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
_CAN_ERR_MASK = 0x1FFFFFFF

# Severity order: the first class present becomes BusError.kind.
_ERROR_CLASSES: tuple[tuple[int, BusErrorKind], ...] = (
    (CAN_ERR_BUSOFF, "bus_off"),
    (CAN_ERR_RESTARTED, "restarted"),
    (CAN_ERR_CRTL, "controller"),
    (CAN_ERR_ACK, "no_ack"),
    (CAN_ERR_PROT, "protocol"),
    (CAN_ERR_BUSERROR, "bus_error"),
    (CAN_ERR_TRX, "transceiver"),
    (CAN_ERR_LOSTARB, "lost_arbitration"),
    (CAN_ERR_TX_TIMEOUT, "tx_timeout"),
    (CAN_ERR_CNT, "error_counters"),
)

_CRTL_FLAGS: tuple[tuple[int, str], ...] = (
    (0x01, "rx_overflow"),
    (0x02, "tx_overflow"),
    (0x04, "rx_warning"),
    (0x08, "tx_warning"),
    (0x10, "rx_passive"),
    (0x20, "tx_passive"),
    (0x40, "active"),
)


def classify_error_frame(arbitration_id: int, data: bytes) -> BusError:
    """Decode a SocketCAN error frame: class bits from the id, controller flags from data[1],
    error counters from data[6]/data[7] when CAN_ERR_CNT is set. Never raises for int/bytes input."""
    cls_bits = arbitration_id & _CAN_ERR_MASK
    data = bytes(data)
    classes = tuple(kind for mask, kind in _ERROR_CLASSES if cls_bits & mask)
    controller: tuple[str, ...] = ()
    if cls_bits & CAN_ERR_CRTL and len(data) > 1:
        controller = tuple(name for mask, name in _CRTL_FLAGS if data[1] & mask)
    tx = rx = None
    if cls_bits & CAN_ERR_CNT and len(data) >= 8:
        tx, rx = data[6], data[7]
    return BusError(
        kind=classes[0] if classes else "unknown",
        error_class=cls_bits,
        classes=classes,
        controller=controller,
        tx_errors=tx,
        rx_errors=rx,
        raw=data,
    )
