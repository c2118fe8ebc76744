"""The robot's MQTT connection in detail: its TLS context, what it tells the broker on CONNECT, and its
failures told as the field engineer reads them (which key of ``[fleet]`` to look at).

A TLS broker that refuses the robot's certificate (or its lack of one) closes the connection after the
handshake, and paho-mqtt then only says that the CONNACK never came; the alert itself goes to paho's
log. ``PahoLog`` keeps the last such line so that the failure can be named.
"""

from __future__ import annotations

import logging
import re

from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from idrive.config.fleet import FleetConfig, parse_broker
from idrive.wire.fleet import MAX_PACKET


def connect_properties() -> Properties:
    """MQTT 5's Maximum Packet Size: the broker drops, for this client, any message over the codec's bound
    (a broker without a size limit of its own would otherwise hand it over whole, into the daemon's memory)."""
    props = Properties(PacketTypes.CONNECT)
    props.MaximumPacketSize = MAX_PACKET
    return props


_TLS_ALERT = re.compile(r"(?i)alert|certificate required|unknown ca|bad certificate|handshake failure")
_SSL_REASON = re.compile(r"\[SSL: [A-Z0-9_]+\] ([^(]+)")  # OpenSSL's words, without the source line


def explain(why: str, cfg: FleetConfig) -> str:
    """A connection's failure as the field engineer reads it: which key of ``[fleet]`` to look at."""
    if "CERTIFICATE_VERIFY_FAILED" in why or "certificate verify failed" in why:
        detail = why.split("certificate verify failed:", 1)[-1].split("(_ssl.c")[0].strip(" :") or why
        if "mismatch" in detail or "not valid for" in detail:
            return (f"TLS: the broker's certificate is not for {parse_broker(cfg.broker)[0]!r} ({detail}): "
                    "check fleet.broker's host against the certificate")[:300]
        return (f"TLS: the broker's certificate was refused ({detail}): fleet.ca_file "
                f"({cfg.ca_file or 'the system CAs'}) does not vouch for it")[:300]
    if parse_broker(cfg.broker)[2] and _TLS_ALERT.search(why):
        alert = _SSL_REASON.search(why)
        return (f"TLS: the broker refused this robot's certificate "
                f"({alert.group(1).strip() if alert else why[:120]}): check fleet.cert_file "
                f"({cfg.cert_file or 'none given'}) and fleet.key_file")[:300]
    return why[:200]


class PahoLog(logging.Handler):
    """paho-mqtt's own log for one client: its last warning kept, nothing printed (our log says it once)."""

    def __init__(self, robot_id: str) -> None:
        super().__init__(logging.WARNING)
        self.last: str | None = None
        self.logger = logging.getLogger(f"idrive.fleet.paho.{robot_id}")
        self.logger.setLevel(logging.WARNING)
        self.logger.propagate = False
        self.logger.handlers = [self]

    def emit(self, record: logging.LogRecord) -> None:
        self.last = record.getMessage()[:300]

    def why(self, error: str) -> str:
        """The client's error, with what paho saw if the error alone says nothing of the cause."""
        if self.last and self.last not in error:
            return f"{error} ({self.last})"
        return error
