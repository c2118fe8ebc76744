"""Thin asyncio transports for the Trimble streams: a serial port or a TCP socket, one URL.

The receiver/total station only talks (NMEA or GSOF at its output rate), so a transport is a
``StreamReader`` plus a writer to close. Both kinds come from one parsed URL so a config line is
all a field engineer changes between the foot-connector cable and the receiver's network port:

* ``serial:///dev/ttyUSB0?baud=38400`` — pyserial-asyncio-fast (opens and closes the port in the
  executor, never blocking the loop); kept behind :func:`open_link` so the library can change;
* ``tcp://192.168.0.50:5018`` — ``asyncio.open_connection`` (receivers stream on a TCP port).

Closing is bounded by ``asyncio.timeout(2)``: pyserial-asyncio-fast's flush (``tcdrain``) hangs
on a port that is gone, and a close must never hold up a reconnect or the daemon's exit.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno as _errno
import functools
import os
import re
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

__all__ = ["BAUDS", "BAUD_DEFAULT", "LinkUrl", "OpenFailed", "close_link", "open_link", "parse_url"]

BAUD_DEFAULT = 38400
BAUDS = (4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800)
CLOSE_TIMEOUT_S = 2.0


class OpenFailed(Exception):
    """The endpoint could not be opened; ``str()`` is a one-line reason without the URL's noise."""


@dataclass(frozen=True, slots=True)
class LinkUrl:
    scheme: str  # "serial" | "tcp"
    path: str = ""  # serial device path
    baud: int = BAUD_DEFAULT
    host: str = ""
    port: int = 0

    def describe(self) -> str:
        """What a person calls the endpoint in a message: ``/dev/ttyUSB0`` or ``192.168.0.50:5018``."""
        return self.path if self.scheme == "serial" else f"{self.host}:{self.port}"


def parse_url(url: str) -> LinkUrl:
    """``serial:///dev/x?baud=N`` or ``tcp://host:port`` → :class:`LinkUrl`; ``ValueError`` says why not."""
    parts = urlsplit(url.strip())
    if parts.scheme == "serial":
        path = parts.path
        if parts.netloc:
            raise ValueError(f"serial URL needs an absolute path after 'serial://' (serial:///dev/ttyUSB0), "
                             f"got host {parts.netloc!r}")
        if not path.startswith("/") or path == "/":
            raise ValueError("serial URL needs a device path, e.g. serial:///dev/ttyUSB0?baud=38400")
        query = parse_qs(parts.query, keep_blank_values=True)
        unknown = set(query) - {"baud"}
        if unknown:
            raise ValueError(f"unknown serial URL option(s) {', '.join(sorted(unknown))}; only 'baud' is known")
        baud = BAUD_DEFAULT
        if "baud" in query:
            text = query["baud"][-1]
            if not re.fullmatch(r"[0-9]+", text) or int(text) not in BAUDS:
                raise ValueError(f"baud must be one of {', '.join(map(str, BAUDS))}, got {text!r}")
            baud = int(text)
        return LinkUrl("serial", path=path, baud=baud)
    if parts.scheme == "tcp":
        if parts.path not in ("", "/") or parts.query:
            raise ValueError("tcp URL is tcp://host:port with nothing after the port")
        try:
            port = parts.port
        except ValueError:
            raise ValueError("tcp URL port must be a number 1..65535") from None
        if not parts.hostname or port is None or not 0 < port < 65536:
            raise ValueError("tcp URL needs a host and a port, e.g. tcp://192.168.0.50:5018")
        return LinkUrl("tcp", host=parts.hostname, port=port)
    raise ValueError(f"URL must start with serial:// or tcp://, got {url!r}")


def _reason(exc: BaseException) -> str:
    """A short reason from whatever the open raised (pyserial wraps OSError text in its own)."""
    code = getattr(exc, "errno", None)
    if isinstance(code, int) and code in _errno.errorcode:
        return os.strerror(code)
    if exc.args and isinstance(exc.args[0], int) and exc.args[0] in _errno.errorcode:
        return os.strerror(exc.args[0])
    return str(exc) or type(exc).__name__


async def open_link(link: LinkUrl, connect_timeout_s: float = 5.0) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """Open the endpoint; :class:`OpenFailed` with a one-line reason if it cannot be opened.

    Only the TCP connect is bounded by ``connect_timeout_s``: the serial open runs in the executor
    (a thread), which a virtual-time loop cannot see, so a loop-time bound would fire at once there;
    a local port either opens or fails immediately.
    """
    try:
        if link.scheme == "serial":
            return await _open_serial(link)
        async with asyncio.timeout(connect_timeout_s):
            return await asyncio.open_connection(link.host, link.port)
    except TimeoutError:
        raise OpenFailed(f"no answer within {connect_timeout_s:g} s") from None
    except OpenFailed:
        raise
    except Exception as exc:  # serial.SerialException, OSError, socket.gaierror...
        raise OpenFailed(_reason(exc)) from None


def _listen_transport_class() -> type:
    """pyserial-asyncio-fast's transport, but a read error tells the reader at once.

    On a read error (unplug) the library closes "gracefully": ``tcdrain`` in the executor, which
    hangs on a port that is gone (seen on a closed pty), then the
    close in the executor, and only then tells the protocol. This link never writes, so there is
    nothing to flush: hand the error to the protocol now and abort. (Waiting on a thread also lets a
    virtual-time loop jump ahead, so the loss would be seen seconds late in a simulation.)
    """
    import serial
    from serial_asyncio_fast import SerialTransport

    class ListenTransport(SerialTransport):
        def _close(self, exc: Exception | None = None) -> None:
            if exc is None or self._closing:
                super()._close(exc)
                return
            protocol = self._protocol
            self._protocol = asyncio.Protocol()  # the library's own late connection_lost goes nowhere
            protocol.connection_lost(exc)
            self._abort(exc)

        def read_pending(self) -> int:
            """One non-blocking read of what the port holds, handed to the protocol; the bytes read.

            For reading on the loop's grid with the transport's own reader paused
            (``pause_reading``): the read shares the wake-up the other ports read in, instead of the
            loop waking for every burst of an epoch. A read error closes the transport as on
            readiness (the reader sees it).
            """
            if self._closing:
                return 0
            try:
                data = self._serial.read(self._max_read_size)
            except serial.SerialException as exc:
                self._close(exc=exc)
                return 0
            if data:
                self._protocol.data_received(data)
            return len(data)

    return ListenTransport


async def _open_serial(link: LinkUrl) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    import serial  # lazy: a TCP-only setup does not need pyserial loaded

    if not os.path.exists(link.path):  # a clear errno, not pyserial's "could not open port" wrapper
        raise OpenFailed(os.strerror(_errno.ENOENT))
    loop = asyncio.get_running_loop()
    # Opened in the executor, as pyserial-asyncio-fast does: a USB port's open may block a moment.
    ser = await loop.run_in_executor(None, functools.partial(serial.serial_for_url, link.path, baudrate=link.baud))
    # Bytes queued before we opened (a pty, a USB adapter's FIFO) are old epochs: drop them so a
    # position is never read as fresh long after it was measured.
    with contextlib.suppress(Exception):
        ser.reset_input_buffer()
    reader = asyncio.StreamReader()
    protocol = asyncio.StreamReaderProtocol(reader)
    transport = _listen_transport_class()(loop, protocol, ser)
    return reader, asyncio.StreamWriter(transport, protocol, reader, loop)


async def close_link(writer: asyncio.StreamWriter | None) -> None:
    """Close and wait, bounded; never raises (the link may already be dead)."""
    if writer is None:
        return
    with contextlib.suppress(Exception):
        # Nothing is ever written to the instrument, so nothing to flush: abort (no tcdrain).
        if not writer.transport.is_closing():
            writer.transport.abort()
    with contextlib.suppress(Exception):
        async with asyncio.timeout(CLOSE_TIMEOUT_S):
            await writer.wait_closed()
