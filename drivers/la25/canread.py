"""How the shared LA25 CAN bus is read: the four ``reader`` modes of :class:`drivers.la25.canbus.SharedCanBus`.

Reading, four ways (``reader`` setting):

* ``notifier`` (``auto`` for SocketCAN, and for an interface with no ``fileno()``): python-can's
  ``Notifier`` with the running loop. SocketCAN has a ``fileno()`` so it is read with
  ``loop.add_reader`` and no thread; adapters without one get a reader thread that hands frames
  over with ``call_soon_threadsafe``. That thread dies silently when the bus fails (libraries.md
  §2): it only calls ``on_error`` and sets ``notifier.exception``. :meth:`run` watches both,
  reports the link down for every actuator and rebuilds the bus and the Notifier with backoff.
* ``auto`` on python-can's in-process ``virtual`` interface: the bus's receive queue is swapped for
  one that tells the loop when a frame is put in it (``call_soon`` on the loop's thread, after the
  sender's callback), and the frames are read then: no polling, no thread. The virtual bus has no
  file descriptor, and a Notifier thread would race the virtual-time loop (which jumps ahead as
  soon as no timer is due, before the thread got the GIL), so feedback would arrive late by a
  random number of ticks; this reader is deterministic.
* ``fd`` (``auto`` for every interface with a ``fileno()`` but SocketCAN and ``virtual``, e.g. the
  SLCAN adapter of :mod:`drivers.la25.slcan`, ``interface = "lawicel"``): ``loop.add_reader`` on the
  bus's descriptor, and on each readiness everything there is: the bus's ``drain()`` (one read,
  every frame it brought), or ``recv(0)`` until None. No thread. The Notifier's ``add_reader`` reads
  ONE message per readiness event, which strands the frames a bus parsed from one read together
  (they wait in its queue, the descriptor no longer readable); SocketCAN hands one frame per read
  and stays readable while it has more, so it keeps the Notifier. A failing read removes the reader
  and takes the same rebuild path. With ``read_period_s`` > 0 the descriptor is not watched: it is
  drained once per period on the loop's grid (``hal.clock.grid_after``), in the wake-up the serial
  ports' reads share, instead of a wake-up per burst of feedback.
* ``poll``: an asyncio task drains ``bus.recv(timeout=0)`` every ``poll_period_s`` (any
  interface); a failing ``recv`` takes the same rebuild path.

Kept apart from the routing and the supervision in :mod:`drivers.la25.canbus`: this is the part that
knows python-can's interfaces and the event loop; :class:`BusReaders` is the bus's side of it.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
from collections.abc import Callable
from typing import Any, Protocol

import can

from hal.clock import WATCH_GRID_S, grid_after

DRAIN_MAX = 1000  # frames per callback or poll: more wait for the next one, so a flood cannot starve the loop


class _Owner(Protocol):
    """What a reader hands frames and failures to (``SharedCanBus``)."""

    def dispatch(self, msg: can.Message) -> None: ...

    def reader_failed(self, exc: BaseException) -> None: ...


class _ReadParams(Protocol):
    """The reading part of ``drivers.la25.canbus.BusParams``."""

    @property
    def poll_period_s(self) -> float: ...

    @property
    def read_period_s(self) -> float: ...


class _Listener(can.Listener):
    """Runs on the loop (the Notifier is given the loop); forwards to the bus, never raises."""

    def __init__(self, owner: _Owner) -> None:
        self.owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        self.owner.dispatch(msg)

    def on_error(self, exc: Exception) -> None:
        self.owner.reader_failed(exc)

    def stop(self) -> None:
        pass


class WakingQueue(queue.SimpleQueue):
    """python-can's ``virtual`` bus hands every frame sent on the channel to each other bus's queue;
    ours says so to the loop, so frames are read when they arrive, not by polling for them."""

    def __init__(self, on_put: Callable[[], None]) -> None:
        super().__init__()
        self._on_put = on_put

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        super().put(item, block, timeout)
        self._on_put()


def wake_on_put(bus: can.BusABC,
                on_frames: Callable[[queue.SimpleQueue[can.Message]], None]) -> queue.SimpleQueue[can.Message]:
    """Swap a python-can ``virtual`` bus's receive queue for a :class:`WakingQueue` that calls
    ``on_frames(queue)`` on the running loop once per burst of frames: with ``call_soon`` when the
    sender is on the loop's own thread (after the sender's callback, deterministic on virtual time),
    through the loop's pipe (``call_soon_threadsafe``) from another thread. Frames queued before the
    swap move over. Returns the new queue. The daemon's LA25 bus and the SLCAN adapter simulator both
    read their virtual channel this way."""
    import threading

    from can.interfaces.virtual import channels_lock

    loop = asyncio.get_running_loop()
    own = threading.get_ident()
    scheduled = False

    def run() -> None:
        nonlocal scheduled
        scheduled = False
        on_frames(q)

    def on_put() -> None:
        nonlocal scheduled
        if scheduled:
            return
        scheduled = True
        if threading.get_ident() == own:
            loop.call_soon(run)
        else:  # a sender on another thread (a test's): the loop is woken through its pipe
            loop.call_soon_threadsafe(run)

    q = WakingQueue(on_put)
    with channels_lock:
        old = bus.queue  # type: ignore[attr-defined]
        chan = bus.channel  # type: ignore[attr-defined]
        chan[chan.index(old)] = q
        bus.queue = q  # type: ignore[attr-defined]
    while not old.empty():  # anything sent before the swap
        q.put(old.get_nowait())
    return q


class BusReaders:
    """The reading half of :class:`drivers.la25.canbus.SharedCanBus` (which owns these attributes)."""

    params: _ReadParams
    _bus: can.BusABC | None
    _notifier: can.Notifier | None
    _reader_fd: int | None
    _reader_loop: asyncio.AbstractEventLoop | None
    _reader_timer: asyncio.TimerHandle | None
    _failed: asyncio.Event

    def dispatch(self, msg: can.Message) -> None: ...

    def reader_failed(self, exc: BaseException) -> None: ...

    @staticmethod
    def _fileno(bus: can.BusABC) -> int | None:
        try:
            fd = bus.fileno()
        except (NotImplementedError, OSError, ValueError, AttributeError):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    def _read_fd(self, fd: int) -> None:
        """fd mode: the loop calls :meth:`_on_readable` when the bus's descriptor is readable, or
        once per ``read_period_s`` on the loop's grid."""
        loop = self._reader_loop = asyncio.get_running_loop()
        self._reader_fd = fd
        period = self.params.read_period_s
        if period > 0:
            self._reader_timer = loop.call_at(grid_after(loop.time(), period), self._fd_tick)
        else:
            loop.add_reader(fd, self._on_readable)

    def _fd_tick(self) -> None:
        loop = self._reader_loop
        self._reader_timer = None
        if self._reader_fd is None or loop is None:
            return
        self._on_readable()
        if self._reader_fd is not None:  # still reading (a failed read stopped it)
            self._reader_timer = loop.call_at(grid_after(loop.time(), self.params.read_period_s), self._fd_tick)

    def _stop_fd_reader(self) -> None:
        fd, self._reader_fd = self._reader_fd, None
        timer, self._reader_timer = self._reader_timer, None
        if timer is not None:
            timer.cancel()
        elif fd is not None and self._reader_loop is not None:
            with contextlib.suppress(Exception):  # a loop closed since, a descriptor closed under us
                self._reader_loop.remove_reader(fd)

    def _on_readable(self) -> None:
        """Everything the bus has now: ``drain()`` if it has one, else ``recv(0)`` until None (bounded;
        the rest in a callback of its own, as the descriptor may not be readable again for it)."""
        bus = self._bus
        if bus is None or self._reader_fd is None:
            return
        drain = getattr(bus, "drain", None)
        more = False
        try:
            if drain is not None:
                msgs = drain()
            else:
                msgs = []
                while (msg := bus.recv(0.0)) is not None:
                    msgs.append(msg)
                    if len(msgs) >= DRAIN_MAX:
                        more = True
                        break
        except Exception as exc:  # CanError, OSError; anything else is a broken bus too: rebuild it
            self._stop_fd_reader()
            self.reader_failed(exc)
            return
        for msg in msgs:
            self.dispatch(msg)
        if more:
            asyncio.get_running_loop().call_soon(self._on_readable)

    def _wake_on_put(self, bus: can.BusABC) -> None:
        """Wake mode: the virtual bus's frames read as they are queued (see the module docstring)."""
        wake_on_put(bus, self._drain)

    def _drain(self, q: queue.SimpleQueue[can.Message]) -> None:
        if self._bus is None or self._bus.queue is not q:  # type: ignore[attr-defined]
            return  # a bus torn down since
        for _ in range(DRAIN_MAX):
            try:
                msg = q.get_nowait()
            except queue.Empty:
                return
            self.dispatch(msg)
        asyncio.get_running_loop().call_soon(self._drain, q)

    async def _poll_until_failed(self) -> None:
        while not self._failed.is_set():
            bus = self._bus
            if bus is None:
                return
            for _ in range(DRAIN_MAX):
                try:
                    msg = bus.recv(timeout=0.0)
                except (can.CanError, OSError, ValueError) as exc:
                    self.reader_failed(exc)
                    return
                if msg is None:
                    break
                self.dispatch(msg)
            await asyncio.sleep(self.params.poll_period_s)

    async def _watch(self, look: Callable[[], None]) -> None:
        """Until the reader fails: ``look`` for a failure it cannot report itself, twice a second, on the
        loop's 20 ms grid (in the wake-up the reads share)."""
        loop = asyncio.get_running_loop()
        while not self._failed.is_set():
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout_at(grid_after(loop.time() + 0.48, WATCH_GRID_S)):
                    await self._failed.wait()
            look()

    def _look_virtual(self) -> None:
        """Wake mode: a bus shut down under us puts nothing in the queue any more."""
        bus = self._bus
        if bus is not None and not getattr(bus, "_open", True):
            self.reader_failed(can.CanOperationError("Cannot operate on a closed bus"))

    def _look_fd(self) -> None:
        """fd mode: a read that fails says so itself; a bus shut down under us does not."""
        bus = self._bus
        if bus is not None and getattr(bus, "_is_shutdown", False):
            self._stop_fd_reader()
            self.reader_failed(can.CanOperationError("Cannot operate on a closed bus"))

    def _look_notifier(self) -> None:
        n = self._notifier
        if n is not None and n.exception is not None:
            self.reader_failed(n.exception)
