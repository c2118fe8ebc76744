"""Thin asyncio serial transport for the VN-100 over pyserial-asyncio-fast.

Kept deliberately small and ours (protocols/libraries notes: pyserial is unmaintained, so the
backend must be able to switch to ``serialx`` by changing this file only).  Opening runs in the
default executor inside ``serial_asyncio_fast``; closing is bounded by ``asyncio.timeout(2)``
because ``flush()`` (tcdrain) can hang on close (pyserial-asyncio-fast issue #33).
"""

from __future__ import annotations

import asyncio
import contextlib

import serial_asyncio_fast

CLOSE_TIMEOUT_S = 2.0
READ_CHUNK = 4096


class SerialLink:
    """One open serial port: ``read`` chunks, ``write`` without blocking, ``close`` bounded."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, port: str) -> None:
        self._reader = reader
        self._writer = writer
        self.port = port
        self.closed = False

    @classmethod
    async def open(cls, port: str, baud: int) -> SerialLink:
        """Open ``port`` at ``baud`` 8N1; raises ``OSError`` (``serial.SerialException``) on failure."""
        reader, writer = await serial_asyncio_fast.open_serial_connection(url=port, baudrate=baud)
        return cls(reader, writer, port)

    async def read(self) -> bytes:
        """The next chunk; ``b""`` at end of file. Raises ``OSError`` when the port goes away."""
        return await self._reader.read(READ_CHUNK)

    def write(self, data: bytes) -> bool:
        """Queue ``data``; never blocks. False when the link is already closing (bytes dropped)."""
        if self.closed or self._writer.is_closing():
            return False
        self._writer.write(data)
        return True

    async def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(Exception):
            async with asyncio.timeout(CLOSE_TIMEOUT_S):
                self._writer.close()
                await self._writer.wait_closed()
