"""The front's one way into the control loop: calls, fire-and-forget posts, and bounded records.

On the tablet the control loop (supervisor tick, failsafe, device I/O, e-stop) runs on a thread
of its own with its own event loop, and the JSON-RPC front on the main thread. Nothing the front
does reaches the control loop except through this port:

- ``call(fn, ...)``: run ``fn`` on the control loop and await its result (a state change, a
  consistent status snapshot). One ``call_soon_threadsafe`` each way: the control loop runs it
  at its next iteration, whatever the front is busy with (the GIL hands the control thread the
  interpreter at least every ``sys.getswitchinterval()``, which the daemon sets to 1 ms).
- ``post(fn, ...)``: the same, without waiting (the e-stop's first hop).
- ``publish(topic, msg)``: the front's records (RPC requests, replies, clients) for the bus. A
  bounded queue drained by one coalesced callback, at most ``DRAIN_BATCH`` records per control
  iteration: a flooding client fills the queue and loses records (counted in ``dropped``), it
  never floods the control loop.

When the front and the control loop share one loop (virtual time: the simulator and the in-process
tests; ``idrive run --sim-speed``), every method runs its function at once, exactly as a direct
call would: the port is then only a seam.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")
DRAIN_BATCH = 64


class ControlPort:
    def __init__(self, publish: Callable[[str, Any], None], record_cap: int = 4096) -> None:
        self._publish = publish
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: int | None = None
        self._records: deque[tuple[str, Any]] = deque()
        self._scheduled = False
        self._lock = threading.Lock()
        self.record_cap = record_cap
        self.dropped = 0  # front records the bounded queue had no room for
        self.posted = 0

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The control loop, before its thread starts: from now on everything is scheduled onto it."""
        self._loop = loop
        self._thread = -1  # no thread's ident: until ``claim``, every caller schedules

    def claim(self) -> None:
        """From the control thread itself, first thing: its calls run directly from now on."""
        self._thread = threading.get_ident()

    @property
    def threaded(self) -> bool:
        """The control loop runs on a thread of its own (else: one loop, direct calls)."""
        return self._thread is not None

    def here(self) -> bool:
        """On the control thread (or not split at all): run directly."""
        return self._thread is None or self._thread == threading.get_ident()

    def _schedule(self, fn: Callable[..., Any], *args: Any) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            raise RuntimeError("the control loop is not running")
        loop.call_soon_threadsafe(fn, *args)

    async def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        if self.here():
            return fn(*args, **kwargs)
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()

        def run() -> None:
            if not fut.set_running_or_notify_cancel():
                return
            try:
                fut.set_result(fn(*args, **kwargs))
            except BaseException as exc:  # handed to the caller, who decides
                fut.set_exception(exc)

        self._schedule(run)
        return await asyncio.wrap_future(fut)

    def post(self, fn: Callable[..., Any], *args: Any) -> None:
        self.posted += 1
        if self.here():
            fn(*args)
        else:
            self._schedule(fn, *args)

    def publish(self, topic: str, msg: Any) -> None:
        if self.here():
            self._publish(topic, msg)
            return
        with self._lock:
            if len(self._records) >= self.record_cap:
                self.dropped += 1
                return
            self._records.append((topic, msg))
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._schedule(self._drain)
        except RuntimeError:
            with self._lock:
                self._scheduled = False

    def _drain(self) -> None:
        for _ in range(DRAIN_BATCH):
            with self._lock:
                if not self._records:
                    self._scheduled = False
                    return
                topic, msg = self._records.popleft()
            self._publish(topic, msg)
        assert self._loop is not None
        self._loop.call_soon(self._drain)  # more waiting: yield to the tick and the devices first
