"""``[fleet]`` of the daemon's config: the robot's seat in a swarm on one field (``idrive.fleet``).

Its own module of the shared ground so that the config's one file stays small; ``idrive.config``
holds it as ``AppConfig.fleet`` (absent: the daemon knows only itself). Secrets are never in the
config: the password is read from ``password_file``, which must exist and must not be readable by
others, so a config can be shown or checked in without the fleet's credentials.
"""

from __future__ import annotations

import os
import re
import ssl
import stat
from typing import Literal, Self
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
PREFIX_RE = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")
SCHEMES = {"mqtt": 1883, "mqtts": 8883}
BrokerLoss = Literal["finish_stroke", "pause", "estop"]


def parse_broker(url: str) -> tuple[str, int, bool]:
    """``mqtt://host[:port]`` or ``mqtts://host[:port]`` -> (host, port, tls); ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES:
        raise ValueError(f"{url!r}: the scheme must be mqtt:// or mqtts:// (TLS)")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username or parts.password:
        raise ValueError(f"{url!r}: give only scheme, host and port (credentials go in username and "
                         "password_file)")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{url!r}: the port must be a number from 1 to 65535") from None
    if not parts.hostname:
        raise ValueError(f"{url!r}: no host")
    return parts.hostname, port or SCHEMES[parts.scheme], parts.scheme == "mqtts"


def _private_file(path: str, what: str) -> str:
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path}: not a regular file")
    if st.st_mode & 0o004:
        raise ValueError(f"{path}: readable by every user (mode 0o{st.st_mode & 0o777:03o}); the {what} must "
                         "be private: chmod 600 or 640")
    return path


def _tls_files(ca_file: str | None, cert_file: str | None, key_file: str | None) -> None:
    """Loaded once here, as the client will: a file that is not what its key says is found at start, not at
    every reconnect in the field."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    if ca_file is not None:
        try:
            ctx.load_verify_locations(cafile=ca_file)
        except (ssl.SSLError, OSError, ValueError) as exc:
            raise ValueError(f"ca_file {ca_file}: no PEM CA certificate could be read from it "
                             f"({str(exc)[:120]})") from None
    if cert_file is not None and key_file is not None:
        try:
            ctx.load_cert_chain(cert_file, key_file)
        except (ssl.SSLError, OSError, ValueError) as exc:
            raise ValueError(f"cert_file {cert_file} with key_file {key_file}: not a PEM certificate and its "
                             f"private key ({str(exc)[:120]})") from None


class BrokerLogin(BaseModel):
    """How one client of the fleet reaches the broker: the robot's ``[fleet]`` and the coordinator's
    ``[coordinator]`` alike, so that both are held to the same rules (TLS files loaded at start, no
    password in clear across the network) and connect the same way (``tls_context``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    broker: str = Field(min_length=1, max_length=300, description="mqtt://host:port, or mqtts://host:port for TLS")
    username: str | None = Field(None, min_length=1, max_length=200, description="broker login")
    password_file: str | None = Field(None, description="file holding the broker password (one line; must not be "
                                      "world-readable)")
    ca_file: str | None = Field(None, description="mqtts: CA certificate(s) to verify the broker (default: the "
                                "system's)")
    cert_file: str | None = Field(None, description="mqtts: this client's certificate")
    key_file: str | None = Field(None, description="mqtts: its private key (must not be world-readable)")

    @field_validator("broker")
    @classmethod
    def _broker(cls, v: str) -> str:
        parse_broker(v)
        return v

    @field_validator("password_file", "key_file")
    @classmethod
    def _secret(cls, v: str | None) -> str | None:
        return v if v is None else _private_file(v, "secret")

    @field_validator("ca_file", "cert_file")
    @classmethod
    def _readable(cls, v: str | None) -> str | None:
        if v is not None and not os.path.isfile(v):
            raise ValueError(f"{v}: no such file")
        return v

    @model_validator(mode="after")
    def _together(self) -> Self:
        _, _, tls = parse_broker(self.broker)
        if (self.username is None) != (self.password_file is None):
            raise ValueError("username and password_file go together (give both, or neither)")
        if not tls and (self.ca_file or self.cert_file or self.key_file):
            raise ValueError("ca_file, cert_file and key_file need an mqtts:// broker")
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("cert_file and key_file go together")
        if tls:
            _tls_files(self.ca_file, self.cert_file, self.key_file)
        if not tls and self.password_file is not None and parse_broker(self.broker)[0] not in (
                "localhost", "127.0.0.1", "::1"):
            raise ValueError("a password over plain mqtt:// to another machine would cross the network in clear: "
                             "use mqtts://")
        return self

    def password(self) -> str | None:
        if self.password_file is None:
            return None
        with open(self.password_file, encoding="utf-8") as f:
            return f.readline().rstrip("\r\n")

    def tls_context(self) -> ssl.SSLContext | None:
        """The client's TLS: the broker verified against ``ca_file`` (else the system's CAs), this client's
        certificate when given; None for a plain mqtt:// broker."""
        if not parse_broker(self.broker)[2]:
            return None
        ctx = ssl.create_default_context(cafile=self.ca_file)
        if self.cert_file is not None:
            ctx.load_cert_chain(self.cert_file, self.key_file)
        return ctx


class FleetConfig(BrokerLogin):
    """Optional: without it the daemon knows only itself. Where the broker is, who this robot is, and what
    it does when the broker is gone (``idrive.daemon.mqtt``)."""

    robot_id: str = Field(min_length=1, max_length=64, description="this robot's name in the fleet: letters, "
                          "digits, _ and -")
    topic_prefix: str = Field("idrive/fleet", min_length=1, max_length=200,
                              description="topics live under it (no wildcards, no leading or trailing /)")
    role: Literal["viewer", "operator"] = Field("operator", description="the JSON-RPC role the fleet's commands "
                                                "have here (viewer: the robot reports, takes no assignment)")
    status_period_s: float = Field(1.0, ge=0.05, le=60, description="publish status and pose at least this often "
                                   "(and at once on a change of state, step or phase)")
    keepalive_s: int = Field(10, ge=2, le=600, description="MQTT keepalive: a silent broker is lost after 1.5x")
    timeout_s: float = Field(5.0, ge=0.5, le=120, description="a publish not acknowledged in this long: the "
                             "broker is taken for lost")
    reconnect_s: float = Field(1.0, ge=0.05, le=60, description="wait between attempts to reach the broker")
    on_broker_loss: BrokerLoss = Field("finish_stroke", description="finish_stroke: finish the stroke under way, "
                                       "then pause; pause: pause at once; estop: stop and latch")
    lease_s: float = Field(60.0, ge=0.5, le=600, description="after the broker's last answer the robot drives "
                           "on no longer than this, whatever the policy (a stroke takes 27-40 s)")

    @field_validator("robot_id")
    @classmethod
    def _robot_id(cls, v: str) -> str:
        if not ID_RE.match(v):
            raise ValueError(f"{v!r}: only letters, digits, _ and - (it is a topic level)")
        return v

    @field_validator("topic_prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        if not PREFIX_RE.match(v):
            raise ValueError(f"{v!r}: levels of letters, digits, _ and - separated by / (no +, #, spaces, "
                             "leading or trailing /)")
        return v
