"""Pure, sans-IO codec for LINAK TECHLINE (LA25/LA36-family) actuators on CAN.

Two profiles (``Profile = Literal["j1939", "canopen"]``):

* :mod:`drivers.la25.j1939` — 29-bit id pack/unpack, NAME, Address Claimed / Request, Proprietary A/B ids.
* :mod:`drivers.la25.j1939_profile` — :func:`command_frame`, the J1939 :class:`Decoder` and its
  address-claim events.
* :mod:`drivers.la25.commands` / :mod:`drivers.la25.feedback` — the payloads both profiles carry:
  :func:`encode_command`, :func:`decode_feedback` and their inverses.
* :mod:`drivers.la25.errorframe` — SocketCAN error frames -> :class:`BusError`;
  :mod:`drivers.la25.framedecoder` — the receive screening both profile decoders share.
* :mod:`drivers.la25.canopen` — RPDO/TPDO, NMT, heartbeat, EMCY, expedited SDO; :class:`CanOpenDecoder`.
* :mod:`drivers.la25.layout` — pydantic layouts. The LA25 CAN byte tables are NOT public: every
  position, scale and code comes from :class:`CommandLayout` / :class:`FeedbackLayout`
  (defaults: protocols.md §4.3/4.4).

Frames are plain ``(arbitration_id: int, data: bytes)`` tuples; nothing here touches a bus.
"""

from .canopen import (
    CanOpenDecoder,
    CanOpenNode,
    Emergency,
    Heartbeat,
    NmtCommand,
    NmtState,
    SdoResponse,
    consumer_heartbeat_sdo,
    heartbeat_frame,
    nmt_frame,
    nmt_start_frame,
    rpdo_frame,
    sdo_download_frame,
)
from .commands import ClearError, Command, MoveTo, RunIn, RunOut, Stop, encode_command
from .errorframe import BusError, classify_error_frame
from .feedback import Feedback, decode_feedback
from .framedecoder import Ignored, Rejected
from .j1939 import (
    J1939Id,
    J1939Name,
    La25Error,
    address_claim_frame,
    pack_id,
    proprietary_a_id,
    proprietary_b_id,
    request_address_claim_frame,
    unpack_id,
)
from .j1939_profile import AddressClaimed, AddressClaimRequest, Decoder, Event, command_frame
from .layout import CommandLayout, FeedbackLayout, FieldSpec, Profile

__all__ = [
    "AddressClaimRequest",
    "AddressClaimed",
    "BusError",
    "CanOpenDecoder",
    "CanOpenNode",
    "ClearError",
    "Command",
    "CommandLayout",
    "Decoder",
    "Emergency",
    "Event",
    "Feedback",
    "FeedbackLayout",
    "FieldSpec",
    "Heartbeat",
    "Ignored",
    "J1939Id",
    "J1939Name",
    "La25Error",
    "MoveTo",
    "NmtCommand",
    "NmtState",
    "Profile",
    "Rejected",
    "RunIn",
    "RunOut",
    "SdoResponse",
    "Stop",
    "address_claim_frame",
    "classify_error_frame",
    "command_frame",
    "consumer_heartbeat_sdo",
    "decode_feedback",
    "encode_command",
    "heartbeat_frame",
    "nmt_frame",
    "nmt_start_frame",
    "pack_id",
    "proprietary_a_id",
    "proprietary_b_id",
    "request_address_claim_frame",
    "rpdo_frame",
    "sdo_download_frame",
    "unpack_id",
]
