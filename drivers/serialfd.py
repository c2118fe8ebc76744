"""A serial port read straight from its file descriptor: the lean transport under the serial drivers.

pyserial configures the port (termios: baud, 8N1, raw) and is then out of the way: its
``Serial.read`` runs a ``select`` before every ``read`` (two system calls per chunk), and
pyserial-asyncio-fast adds a protocol, a ``StreamReader`` and a future per chunk. Here a read is
one non-blocking ``os.read`` of everything the port holds, and the loop wakes in one of two ways:

* ``read_period_s`` > 0: once per period, on a timer, whatever has arrived (a 200 Hz sensor's
  four packets in one wake-up instead of one per readiness); the bytes wait at most one period.
  Pushing reads fall on the loop's grid of their period (``hal.clock.grid_after``), so every port
  read at one period — the IMU's and the Roboteq's — and the daemon's work on that grid share one
  wake-up;
* ``read_period_s`` = 0: when the descriptor is readable (``loop.add_reader``), for a device
  whose replies someone waits on, or whose lines come slower than any period worth having.

Writes go straight out with ``os.write``; what the port does not take at once is queued and
flushed by ``loop.add_writer``, so a write never blocks. Close never drains (``tcdrain`` hangs on a
port that is gone: pyserial-asyncio-fast's close drains, and hangs there); the close itself runs in the
executor, bounded by ``CLOSE_TIMEOUT_S``, as the kernel may wait for the output to drain. An unplugged
USB port (EIO, or a hang-up) raises :class:`PortGone` from ``read``.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno as errno_mod
import functools
import os
import select
from collections.abc import Callable
from typing import Any

from hal.clock import grid_after

READ_MAX = 65536
CLOSE_TIMEOUT_S = 2.0
BUFFER_MAX = 1 << 20  # readiness mode: a reader this far behind stops the callback until it catches up
AGAIN = (errno_mod.EAGAIN, errno_mod.EWOULDBLOCK, errno_mod.EINTR)  # a non-blocking fd's "not now"


def write_some(fd: int, data: bytes | bytearray) -> int:
    """One non-blocking write: the bytes the port took, 0 when its output is full ("not now");
    any other error raises (the port is gone)."""
    try:
        return os.write(fd, data)
    except OSError as exc:
        if exc.errno in AGAIN:
            return 0
        raise


def hung_up(fd: int) -> bool:
    """After a read of nothing: is the port hung up (a pty's other end closed, a USB adapter
    unplugged)? A tty in raw mode with VMIN 0 reads nothing both when it has nothing and when
    the bytes were taken a moment before, so nothing read alone says nothing."""
    p = select.poll()
    p.register(fd, select.POLLIN)
    try:
        events = p.poll(0)
    except OSError:
        return True
    return any(ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL) for _, ev in events)


class PortGone(OSError):
    """The open port failed under us: end of file, or a read/write error (an unplugged USB device)."""


def _ready(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class FdSerial:
    """One open serial port. ``read`` waits (by period or readiness) and returns what arrived."""

    def __init__(self, ser: Any, port: str, read_period_s: float, loop: asyncio.AbstractEventLoop) -> None:
        self._ser = ser
        self.port = port
        self.fd: int = ser.fileno()
        os.set_blocking(self.fd, False)
        self.read_period_s = read_period_s
        self._loop = loop
        self._next_read = loop.time()
        self._out = bytearray()  # what the port has not taken yet
        self._buf = bytearray()  # readiness mode: read by the loop's callback, not yet by ``read``
        self._error: PortGone | None = None
        self._waiter: asyncio.Future[None] | None = None
        self._reading = False  # readiness mode: the reader callback is registered
        self._push: tuple[Callable[[bytes], object], asyncio.Future[None]] | None = None
        self._push_timer: asyncio.TimerHandle | None = None
        self._push_next = 0.0
        self._writing = False
        self.closed = False
        self.reads = 0  # wake-ups that read, for tests and status
        self.bytes_in = 0
        self.bytes_out = 0

    @classmethod
    async def open(cls, port: str, baud: int, read_period_s: float = 0.0) -> FdSerial:
        """Open ``port`` at ``baud`` 8N1 (in the executor: a USB port's open may block a moment).
        Raises what pyserial raises (``serial.SerialException``, an ``OSError``)."""
        import serial  # the configuring part only

        loop = asyncio.get_running_loop()
        ser = await loop.run_in_executor(None, functools.partial(
            serial.serial_for_url, port, baudrate=baud, bytesize=8, parity="N", stopbits=1, timeout=0))
        try:
            return cls(ser, port, read_period_s, loop)
        except BaseException:
            ser.close()
            raise

    # ---- reading -------------------------------------------------------------------------------------
    def read_now(self) -> bytes:
        """Everything the port holds now (``b""`` if nothing); ``PortGone`` on EOF or a port error."""
        if self._error is not None:
            raise self._error
        if self.closed:
            raise PortGone(errno_mod.EBADF, "port closed")
        chunks: list[bytes] = []
        if self._buf:
            chunks.append(bytes(self._buf))
            self._buf.clear()
        while True:
            try:
                data = os.read(self.fd, READ_MAX)
            except OSError as exc:
                if exc.errno in AGAIN:
                    break
                err = PortGone(exc.errno or errno_mod.EIO, exc.strerror or str(exc))
                if chunks:  # what came before the error first; the error on the next read
                    self._error = err
                    break
                raise err from exc
            if not data:  # a tty in raw mode (VMIN 0) reads nothing when it has nothing: gone only if hung up
                if not chunks and hung_up(self.fd):
                    raise PortGone(errno_mod.EIO, "end of file on the port (hung up)")
                break
            chunks.append(data)
            if len(data) < READ_MAX:
                break
        if not chunks:
            return b""
        out = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        self.reads += 1
        self.bytes_in += len(out)
        return out

    def _take(self) -> bytes:
        """Readiness mode: what the reader callback has read (it reads everything as it comes)."""
        if self._buf:
            out = bytes(self._buf)
            self._buf.clear()
            self.reads += 1
            self.bytes_in += len(out)
            return out
        if self._error is not None:
            raise self._error
        if self.closed:
            raise PortGone(errno_mod.EBADF, "port closed")
        if not self._reading:  # a reader this far behind, or the first read: what the port holds
            return self.read_now()
        return b""

    def _on_readable(self) -> None:
        """Readiness mode: the loop's reader callback; the bytes wait in ``_buf`` for ``read``."""
        try:
            data = os.read(self.fd, READ_MAX)
        except OSError as exc:
            if exc.errno in AGAIN:
                return
            self._error = PortGone(exc.errno or errno_mod.EIO, exc.strerror or str(exc))
            data = b""
        if data:
            self._buf += data
            if len(self._buf) < BUFFER_MAX:
                self._wake()
                return
        elif not hung_up(self.fd):
            return  # read by ``read_now`` since the loop saw it readable
        elif self._error is None:
            self._error = PortGone(errno_mod.EIO, "end of file on the port (hung up)")
        self._loop.remove_reader(self.fd)  # gone, or a reader this far behind: it reads the rest itself
        self._reading = False
        self._wake()

    def _wake(self) -> None:
        if self._push is not None:
            self._push_deliver()
            return
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    async def read(self, max_wait_s: float | None = None) -> bytes:
        """The bytes that arrived, at the next period (or readiness); ``b""`` if none came within
        ``max_wait_s`` (None: wait for them). ``PortGone`` when the port fails."""
        loop = self._loop
        deadline = None if max_wait_s is None else loop.time() + max_wait_s
        periodic = self.read_period_s > 0
        while True:
            if periodic:
                now = loop.time()
                nxt = self._next_read + self.read_period_s
                if nxt <= now:  # fell behind (a stalled loop), or the first read: one period from now
                    nxt = now + self.read_period_s
                if deadline is not None and nxt > deadline:
                    nxt = deadline
                await self._wait(nxt)
                self._next_read = nxt
                data = self.read_now()
            else:
                data = self._take()
                if not data:
                    if not self._reading and not self.closed:
                        self._reading = True
                        loop.add_reader(self.fd, self._on_readable)
                    await self._wait(deadline)
                    data = self._take()
            if data:
                return data
            if deadline is not None and loop.time() >= deadline:
                return b""

    async def _wait(self, until: float | None) -> None:
        """Until the reader callback wakes us, or the loop time ``until``, whichever comes first."""
        loop = self._loop
        fut = self._waiter = loop.create_future()
        timer = loop.call_at(until, _ready, fut) if until is not None else None
        try:
            await fut
        finally:
            self._waiter = None
            if timer is not None:
                timer.cancel()

    # ---- push mode: the bytes handed to a callback, no task woken per read ------------------------------
    def start_reading(self, on_data: Callable[[bytes], object],
                      period_s: float | None = None) -> asyncio.Future[None]:
        """Hand what arrives to ``on_data`` from the loop's own callback (a timer each ``read_period_s``
        on the loop's grid of it, or the reader on readiness), with no task to wake per read.
        ``period_s``: read at this period from now on (a device set up by its replies, then read
        periodically). Returns a future that fails with ``PortGone`` when the port fails (or with
        what ``on_data`` raised); ``stop_reading`` ends it."""
        loop = self._loop
        done: asyncio.Future[None] = loop.create_future()
        self._push = (on_data, done)
        if period_s is not None:
            self.read_period_s = period_s
        if self.read_period_s > 0:
            if self._reading:  # read on readiness until now (the set-up's replies): the timer takes over
                loop.remove_reader(self.fd)
                self._reading = False
            self._push_next = grid_after(loop.time(), self.read_period_s)
            self._push_timer = loop.call_at(self._push_next, self._push_tick)
        elif not self._reading:
            self._reading = True
            loop.add_reader(self.fd, self._on_readable)
        if self._buf:  # read by the callback before pushing began
            loop.call_soon(self._push_deliver)
        return done

    def stop_reading(self) -> None:
        if self._push_timer is not None:
            self._push_timer.cancel()
            self._push_timer = None
        self._push = None

    def _push_tick(self) -> None:
        self._push_timer = None
        if self._push is None or self.closed:
            return
        self._next_read = self._push_next
        self._push_deliver()
        if self._push is not None:
            loop = self._loop
            nxt = self._push_next + self.read_period_s
            now = loop.time()
            if nxt <= now:  # fell behind (a stalled loop): the grid's next instant, no burst
                nxt = grid_after(now, self.read_period_s)
            self._push_next = nxt
            self._push_timer = loop.call_at(nxt, self._push_tick)

    def _push_deliver(self) -> None:
        push = self._push
        if push is None:
            return
        on_data, done = push
        try:
            data = self._take() if self.read_period_s <= 0 else self.read_now()
            if data:
                on_data(data)
        except Exception as exc:  # the port failed, or the driver's own handling did: its task decides
            self.stop_reading()
            if not done.done():
                done.set_exception(exc)

    # ---- writing -------------------------------------------------------------------------------------
    def write(self, data: bytes) -> bool:
        """Send ``data`` without blocking (the rest queued); False if the port is closed or gone."""
        if self.closed:
            return False
        self.bytes_out += len(data)
        if self._out:
            self._out += data
            return True
        try:
            n = write_some(self.fd, data)
        except OSError:
            return False
        if n < len(data):
            self._out += data[n:]
            if not self._writing:
                self._writing = True
                self._loop.add_writer(self.fd, self._flush)
        return True

    def _flush(self) -> None:
        try:
            n = write_some(self.fd, self._out)
        except OSError:
            n = len(self._out)  # the port is gone: the reader finds out and says so
        del self._out[:n]
        if not self._out:
            self._writing = False
            self._loop.remove_writer(self.fd)

    @property
    def pending_out(self) -> int:
        return len(self._out)

    async def close(self) -> None:
        """Release the port now; queued bytes are dropped (never a drain that can hang)."""
        if self.closed:
            return
        self.closed = True
        loop = self._loop
        if self._writing:
            loop.remove_writer(self.fd)
            self._writing = False
        if self._reading:
            loop.remove_reader(self.fd)
            self._reading = False
        self._out.clear()
        push, self._push = self._push, None
        if self._push_timer is not None:
            self._push_timer.cancel()
            self._push_timer = None
        if push is not None and not push[1].done():
            push[1].set_exception(PortGone(errno_mod.EBADF, "port closed"))
        self._wake()
        # In the executor, bounded: the kernel's close of a tty waits for its output to drain
        # (closing_wait), which a device that stopped reading can hold up; the loop must not wait.
        with contextlib.suppress(Exception):  # a port that is gone closes anyway; TimeoutError too
            await asyncio.wait_for(loop.run_in_executor(None, self._ser.close), CLOSE_TIMEOUT_S)
