"""``idrive config check --strict``: open what a config names, on this machine, now.

``config check`` says whether a file is valid; ``--strict`` says whether the daemon could start
with it here: every serial port opens and is a tty, every CAN channel exists and is up (at the
configured bit rate, where ``ip`` can tell), every TCP endpoint accepts a connection, ``log_dir``
and the socket's directory are writable (or can be created). Each target is named with the config
fields that name it, so a missing ``/dev/idrive-imu`` points at ``devices.imu.settings.port``.

Backends are known here by the shape of their settings, not by name: a ``port`` (a serial
device), a ``url`` (``serial:///dev/x`` or ``tcp://host:port``), an ``interface`` + ``channel``
(python-can). A device on the ``sim`` backend or on a protocol simulator has nothing to open.
Opening a serial port does not change its settings (``O_NONBLOCK | O_NOCTTY``, closed at once);
nothing is written to a device.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from idrive.config import DEVICES, AppConfig, resolve_backend

TCP_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class Probe:
    """One thing the config names, and what opening it said."""

    kind: str  # serial | can | tcp | directory | socket
    target: str
    fields: tuple[str, ...]
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{', '.join(self.fields)}: {self.target} ({self.kind}): {'ok' if self.ok else 'MISSING'}: {self.detail}"


def _why(exc: OSError) -> str:
    if exc.errno == errno.EACCES or exc.errno == errno.EPERM:
        return "permission denied"
    return exc.strerror or str(exc)


def probe_serial(path: str) -> tuple[bool, str]:
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except FileNotFoundError:
        return False, "no such device (plugged in? the udev rule in systemd/99-idrive.rules?)"
    except OSError as exc:
        hint = " (is the daemon's user in the dialout group?)" if exc.errno in (errno.EACCES, errno.EPERM) else ""
        return False, _why(exc) + hint
    try:
        if not os.isatty(fd):
            return False, "opens, but is not a serial device (not a tty)"
    finally:
        os.close(fd)
    real = os.path.realpath(path)
    return True, "opens" + (f" ({real})" if real != path else "")


def _ip_bitrate(channel: str) -> int | None:
    """The bit rate ``ip -details link`` reports for a CAN interface, if it can be read."""
    with contextlib.suppress(OSError, subprocess.SubprocessError, ValueError, KeyError, IndexError, TypeError):
        out = subprocess.run(["ip", "-details", "-json", "link", "show", "dev", channel], capture_output=True,
                             text=True, timeout=2.0, check=True).stdout
        rate = json.loads(out)[0]["linkinfo"]["info_data"]["bittiming"]["bitrate"]
        return int(rate)
    return None


def probe_can(interface: str, channel: str, bitrate: int | None) -> tuple[bool, str]:
    if interface == "virtual":
        return True, "python-can virtual bus, in-process: nothing to open"
    if interface == "lawicel":
        # an SLCAN adapter (drivers.la25.slcan): its serial port is opened and closed, nothing written —
        # a bus's set-up and its closing C would close the CAN channel under a daemon that uses it
        ok, detail = probe_serial(channel)
        return ok, f"SLCAN adapter's serial port {detail}" if ok else detail
    if interface == "socketcan":
        if not os.path.exists(f"/sys/class/net/{channel}"):
            return False, "no such CAN interface (`ip link show`; systemd/80-can0.network brings can0 up)"
        if not hasattr(socket, "AF_CAN"):
            return False, "this system has no SocketCAN"
        try:
            with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
                s.bind((channel,))
        except OSError as exc:
            if exc.errno == errno.ENODEV:
                return False, "no such CAN interface (`ip link show`; systemd/80-can0.network brings can0 up)"
            if exc.errno == errno.EAFNOSUPPORT:
                return False, "this kernel has no SocketCAN (`modprobe can_raw`)"
            return False, _why(exc)
        state = ""
        with contextlib.suppress(OSError):
            state = Path(f"/sys/class/net/{channel}/operstate").read_text(encoding="ascii").strip()
        if state == "down":
            return False, f"exists but is down (`ip link set {channel} up type can bitrate {bitrate or 250000}`)"
        rate = _ip_bitrate(channel)
        if bitrate is not None and rate is not None and rate != bitrate:
            return False, f"runs at {rate} bit/s, the config says {bitrate}"
        return True, "opens" + (f", {rate} bit/s" if rate is not None else "") + (f", {state}" if state else "")
    try:
        import can

        bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        bus.shutdown()
    except Exception as exc:  # python-can's interfaces raise whatever their vendor library raises
        return False, f"python-can {interface}: {type(exc).__name__}: {exc}"
    return True, f"python-can {interface} opens"


def probe_tcp(host: str, port: int) -> tuple[bool, str]:
    try:
        with socket.create_connection((host, port), timeout=TCP_TIMEOUT_S):
            pass
    except TimeoutError:
        return False, f"no answer in {TCP_TIMEOUT_S:g} s"
    except OSError as exc:
        return False, _why(exc)
    return True, "accepts a connection"


def probe_directory(path: str) -> tuple[bool, str]:
    """A directory we can write a file in; or, if missing, one that can be created."""
    p = Path(path)
    if p.is_dir():
        try:
            with tempfile.TemporaryFile(dir=p):
                pass
        except OSError as exc:
            return False, f"exists, but a file cannot be created in it: {_why(exc)}"
        free = shutil.disk_usage(p).free / 1e9
        return True, f"writable, {free:.1f} GB free"
    if os.path.lexists(p):
        return False, "exists and is not a directory"
    for parent in p.parents:
        if parent.is_dir():
            try:  # really try (permission bits say nothing for root, or on /proc): create and remove
                os.rmdir(tempfile.mkdtemp(prefix=".idrive-check-", dir=parent))
            except OSError as exc:
                return False, f"missing, and it cannot be created in {parent}: {_why(exc)}"
            return True, f"missing; will be created (in {parent}, writable)"
        if os.path.lexists(parent):
            return False, f"cannot be created: {parent} is not a directory"
    return False, "cannot be created"


def endpoints(cfg: AppConfig) -> list[tuple[str, str, Any, str]]:
    """(kind, target, key, field path) for every endpoint the config's devices name."""
    out: list[tuple[str, str, Any, str]] = []
    for name in DEVICES:
        dev = getattr(cfg.devices, name)
        if dev.backend == "sim" or dev.simulator is not None:
            continue
        _, s = resolve_backend(name, dev)
        base = f"devices.{name}.settings"
        port = getattr(s, "port", None)
        if isinstance(port, str):
            out.append(("serial", port, ("serial", port), f"{base}.port"))
        url = getattr(s, "url", None)
        if isinstance(url, str):
            parts = urlsplit(url)
            if parts.scheme == "serial":
                out.append(("serial", parts.path, ("serial", parts.path), f"{base}.url"))
            elif parts.scheme == "tcp" and parts.hostname and parts.port:
                target = f"{parts.hostname}:{parts.port}"
                out.append(("tcp", target, ("tcp", parts.hostname, parts.port), f"{base}.url"))
        interface, channel = getattr(s, "interface", None), getattr(s, "channel", None)
        if isinstance(interface, str) and isinstance(channel, str):
            bitrate = getattr(s, "bitrate", None)
            out.append(("can", f"{interface}:{channel}", ("can", interface, channel, bitrate), f"{base}.channel"))
    return out


def run_probes(cfg: AppConfig) -> list[Probe]:
    """Open each endpoint once (three actuators on one can0 are one probe), then the directories."""
    groups: dict[Any, tuple[str, str, list[str]]] = {}
    for kind, target, key, path in endpoints(cfg):
        groups.setdefault(key, (kind, target, []))[2].append(path)
    probes: list[Probe] = []
    for key, (kind, target, fields) in groups.items():
        if kind == "serial":
            ok, detail = probe_serial(key[1])
        elif kind == "tcp":
            ok, detail = probe_tcp(key[1], key[2])
        else:
            ok, detail = probe_can(key[1], key[2], key[3])
        probes.append(Probe(kind, target, tuple(fields), ok, detail))
    if cfg.daemon.log_dir:
        ok, detail = probe_directory(cfg.daemon.log_dir)
        probes.append(Probe("directory", cfg.daemon.log_dir, ("daemon.log_dir",), ok, detail))
    if cfg.daemon.socket:
        parent = str(Path(cfg.daemon.socket).parent)
        ok, detail = probe_directory(parent)
        probes.append(Probe("socket", cfg.daemon.socket, ("daemon.socket",), ok, f"its directory {parent}: {detail}"))
    return probes
