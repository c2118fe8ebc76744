"""A thin asyncio serial link over pyserial-asyncio-fast, kept behind our own small API.

Why a wrapper: the serial library is the one dependency with a shaky future (pyserial is
unmaintained; ``serialx`` is the watch item, libraries.md §3). Everything the driver needs from a
port is here, so switching libraries touches this file only. Close is bounded by a timeout
because ``flush()`` (tcdrain) can hang on close in the fast fork (its issue #33).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno as errno_mod
import os

import serial
import serial_asyncio_fast

CLOSE_TIMEOUT_S = 2.0
READ_CHUNK = 4096


class PortError(OSError):
    """The port could not be opened; ``strerror`` is the short reason (e.g. "No such file or directory")."""


class LinkLost(Exception):
    """The open port failed under us (unplug: EIO / EOF)."""


class SerialLink:
    """An open port: non-blocking ``write``, awaitable ``read``, bounded ``close``."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, port: str) -> None:
        self._reader = reader
        self._writer = writer
        self.port = port
        self.bytes_out = 0
        self.bytes_in = 0

    @classmethod
    async def open(cls, port: str, baud: int) -> SerialLink:
        """Open ``port`` at ``baud`` 8N1; ``PortError`` with the OS reason if that fails."""
        if not os.path.exists(port):  # fail fast and clearly, before a thread is spent on it
            raise PortError(errno_mod.ENOENT, os.strerror(errno_mod.ENOENT))
        try:
            reader, writer = await serial_asyncio_fast.open_serial_connection(
                url=port, baudrate=baud, bytesize=8, parity="N", stopbits=1
            )
        except serial.SerialException as exc:
            code = exc.args[0] if exc.args and isinstance(exc.args[0], int) else errno_mod.EIO
            raise PortError(code, os.strerror(code)) from exc
        except OSError as exc:
            raise PortError(exc.errno or errno_mod.EIO, exc.strerror or str(exc)) from exc
        return cls(reader, writer, port)

    @property
    def closing(self) -> bool:
        return self._writer.is_closing()

    def write(self, data: bytes) -> bool:
        """Queue ``data`` (never blocks); False if the link is already closing."""
        if self._writer.is_closing():
            return False
        self._writer.write(data)
        self.bytes_out += len(data)
        return True

    async def read(self) -> bytes:
        """The next chunk of bytes; ``LinkLost`` on EOF or a port error (an unplugged USB device)."""
        try:
            data = await self._reader.read(READ_CHUNK)
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(str(exc) or type(exc).__name__) from exc
        if not data:
            raise LinkLost("end of file on the port")
        self.bytes_in += len(data)
        return data

    async def close(self) -> None:
        """Close, giving the library at most ``CLOSE_TIMEOUT_S`` (it may hang in tcdrain)."""
        with contextlib.suppress(Exception):
            self._writer.close()
        with contextlib.suppress(Exception):  # TimeoutError included
            async with asyncio.timeout(CLOSE_TIMEOUT_S):
                await self._writer.wait_closed()
