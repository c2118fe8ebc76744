"""A Mosquitto broker on loopback, for ``idrive fleet simulate``, the benchmark and the tests.

Debian's ``/usr/sbin/mosquitto`` (``tools/system-packages`` installs it), with a config generated in a
directory of its own: a listener on 127.0.0.1 only (plain, or TLS with the certificates given), no
persistence (unless asked: a farm broker's default, which keeps retained messages across restarts),
no anonymous clients, a password file made with ``mosquitto_passwd`` and an ACL that lets each robot
publish only its own state, replies and events and read only its own state, commands and the e-stop,
and the coordinator do everything under the prefix. A client without these credentials cannot
connect; one with a robot's or a viewer's cannot send an assignment or an e-stop.

Two more lines a farm broker needs as well (README, fleet section):

- ``use_username_as_clientid true``: the login is the session. Without it, any user who connects
  with a robot's client id takes the robot's session: the robot is cut off, its last will says it
  is offline, and the coordinator hands its rows on. With it, only the robot's own password can;
  and two clients on one login take each other's seat (one login per viewer).
- ``message_size_limit`` and ``max_packet_size``, from the fleet codec's own bound (``MAX_PAYLOAD``):
  a message over it is dropped by the broker (a packet over it cuts its sender off) instead of being
  relayed into every subscriber's memory.
"""

from __future__ import annotations

import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from idrive.wire.fleet import MAX_PACKET, MAX_PAYLOAD

MOSQUITTO = "/usr/sbin/mosquitto"
MOSQUITTO_PASSWD = "/usr/bin/mosquitto_passwd"
COORDINATOR_USER = "coordinator"
VIEWER_USER = "viewer"


def available() -> str | None:
    """Why a broker cannot be started here, or None."""
    for exe in (MOSQUITTO, MOSQUITTO_PASSWD):
        if not os.access(exe, os.X_OK):
            return f"{exe} is not installed (Debian package mosquitto; tools/system-packages installs it)"
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class TlsFiles:
    """The listener's certificates (PEM): its CA (which also vouches for clients' certificates), its own
    certificate and key; with ``require_client_cert`` a client without a certificate of that CA is
    refused during the handshake, before any MQTT."""

    ca_file: str
    cert_file: str
    key_file: str
    require_client_cert: bool = False


def acl(prefix: str, robots: list[str]) -> str:
    lines = [f"user {COORDINATOR_USER}", f"topic readwrite {prefix}/#", "",
             f"user {VIEWER_USER}", f"topic read {prefix}/#", ""]
    for rid in robots:  # a robot speaks for itself only
        # its own state read too: a state there that is not its own is a second daemon with its id
        lines += [f"user {rid}", f"topic readwrite {prefix}/robot/{rid}/state",
                  f"topic write {prefix}/robot/{rid}/reply", f"topic write {prefix}/robot/{rid}/event",
                  f"topic read {prefix}/robot/{rid}/cmd",
                  f"topic read {prefix}/estop", ""]
    return "\n".join(lines)


class Broker:
    def __init__(self, robots: list[str], prefix: str = "idrive/fleet", port: int | None = None,
                 workdir: str | Path | None = None, *, persistence: bool = False, tls: TlsFiles | None = None,
                 limits: bool = True) -> None:
        self.robots = robots
        self.persistence = persistence
        self.tls = tls
        self.limits = limits  # off only to show what a broker without them lets through
        self.prefix = prefix
        self.port = port or free_port()
        self._own_dir = workdir is None
        self.dir = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="idrive-mqtt-"))
        self.proc: subprocess.Popen[bytes] | None = None
        self.passwords: dict[str, str] = {}

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://127.0.0.1:{self.port}"

    def password_file(self, user: str) -> str:
        """A file holding one user's password, private (for ``[fleet] password_file``)."""
        path = self.dir / f"{user}.password"
        if not path.exists():
            path.write_text(self.passwords[user] + "\n")
            path.chmod(0o600)
        return str(path)

    def _write_config(self) -> Path:
        users = [COORDINATOR_USER, VIEWER_USER, *self.robots]
        for u in users:
            self.passwords.setdefault(u, os.urandom(12).hex())
        pw = self.dir / "passwd"
        pw.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        pw.chmod(0o600)
        subprocess.run([MOSQUITTO_PASSWD, "-U", str(pw)], check=True, capture_output=True, timeout=30)
        (self.dir / "acl").write_text(acl(self.prefix, self.robots))
        (self.dir / "acl").chmod(0o600)
        conf = self.dir / "mosquitto.conf"
        conf.write_text("\n".join(self.config_lines(pw)))
        return conf

    def config_lines(self, pw: Path) -> list[str]:
        lines = [f"listener {self.port} 127.0.0.1"]
        if self.tls is not None:
            lines += [f"cafile {self.tls.ca_file}", f"certfile {self.tls.cert_file}", f"keyfile {self.tls.key_file}",
                      f"require_certificate {'true' if self.tls.require_client_cert else 'false'}",
                      "tls_version tlsv1.2"]
        lines += ["allow_anonymous false", f"password_file {pw}", f"acl_file {self.dir / 'acl'}",
                  "use_username_as_clientid true"]
        if self.limits:
            lines += [f"message_size_limit {MAX_PAYLOAD}", f"max_packet_size {MAX_PACKET}"]
        if self.persistence:
            lines += ["persistence true", f"persistence_location {self.dir}/"]
        else:
            lines += ["persistence false"]
        return [*lines, "log_dest stderr", "log_type error", "log_type warning",
                f"user {pwd.getpwuid(os.getuid()).pw_name}", "max_keepalive 600", ""]

    def start(self, timeout: float = 15.0) -> Broker:
        why = available()
        if why:
            raise RuntimeError(why)
        conf = self.dir / "mosquitto.conf"
        if not conf.exists():
            conf = self._write_config()
        with open(self.dir / "mosquitto.log", "ab") as err:
            self.proc = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=err)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited ({self.proc.returncode}): "
                                   f"{(self.dir / 'mosquitto.log').read_text()[-500:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"mosquitto did not listen on 127.0.0.1:{self.port} within {timeout} s")

    def kill(self) -> None:
        """The broker gone at once (SIGKILL): what a crashed or unplugged broker looks like to clients."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)
        self.proc = None

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def close(self) -> None:
        self.stop()
        if self._own_dir:
            shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> Broker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
