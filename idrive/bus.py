"""In-process publish/subscribe on named topics. Everything the daemon knows passes through here,
so one subscriber that sees every topic (the recorder) records everything by construction.

Two kinds of subscriber:

- *listeners*: plain callbacks run inside ``publish``. For the daemon's own trackers and the
  recorder's hand-off to its thread; each must take microseconds and never block.
- *subscriptions*: bounded queues read by async consumers (RPC telemetry, the status line). A full
  queue drops the new message and counts it: a slow consumer loses messages, it never slows the
  publisher. A subscription may be read from another thread's loop than the publisher's (the RPC
  front reads the control loop's bus): the wake-up then crosses with ``call_soon_threadsafe``.

The bus itself belongs to one thread (the control loop's): listen, subscribe and publish there.
"""

from __future__ import annotations

import asyncio
from collections import Counter, deque
from collections.abc import Callable, Iterable
from typing import Any

Listener = Callable[[str, Any], None]


def _wake(w: asyncio.Future[None]) -> None:
    if not w.done():
        w.set_result(None)


class Subscription:
    def __init__(self, bus: Bus, topics: frozenset[str] | None, maxsize: int) -> None:
        self._bus = bus
        self.topics = topics
        self.maxsize = maxsize
        self._items: deque[tuple[str, Any]] = deque()
        self._waiter: asyncio.Future[None] | None = None
        self._waiter_loop: asyncio.AbstractEventLoop | None = None
        self.dropped = 0
        self.delivered = 0

    def matches(self, topic: str) -> bool:
        return self.topics is None or topic in self.topics

    def _put(self, topic: str, msg: Any) -> None:
        if len(self._items) >= self.maxsize:
            self.dropped += 1
            return
        self._items.append((topic, msg))
        w = self._waiter
        if w is not None and not w.done():
            loop = self._waiter_loop
            if loop is not None and asyncio._get_running_loop() is not loop:
                loop.call_soon_threadsafe(_wake, w)  # the reader is on another thread's loop
            else:
                w.set_result(None)

    def get_nowait(self) -> tuple[str, Any] | None:
        if self._items:
            self.delivered += 1
            return self._items.popleft()
        return None

    async def get(self) -> tuple[str, Any]:
        while not self._items:
            loop = asyncio.get_running_loop()
            self._waiter_loop = loop
            self._waiter = loop.create_future()
            if self._items:  # published between the check and the waiter (another thread)
                self._waiter = None
                break
            try:
                await self._waiter
            finally:
                self._waiter = None
        self.delivered += 1
        return self._items.popleft()

    def drain(self) -> list[tuple[str, Any]]:
        items = list(self._items)
        self._items.clear()
        self.delivered += len(items)
        return items

    def close(self) -> None:
        self._bus._remove(self)


class _ListenerEntry:
    __slots__ = ("errors", "fn", "topics")

    def __init__(self, fn: Listener, topics: frozenset[str] | None) -> None:
        self.fn = fn
        self.topics = topics
        self.errors = 0

    def matches(self, topic: str) -> bool:
        return self.topics is None or topic in self.topics


class Bus:
    def __init__(self) -> None:
        self._listeners: list[_ListenerEntry] = []
        self._subs: list[Subscription] = []
        self._routes: dict[str, tuple[tuple[_ListenerEntry, ...], tuple[Subscription, ...]]] = {}
        self.counts: Counter[str] = Counter()
        self.on_error: Callable[[BaseException, str], None] | None = None

    def publish(self, topic: str, msg: Any) -> None:
        route = self._routes.get(topic)
        if route is None:
            route = self._route(topic)
        self.counts[topic] += 1
        listeners, subs = route
        for entry in listeners:
            try:
                entry.fn(topic, msg)
            except Exception as exc:  # a broken listener must not take the publisher down with it
                entry.errors += 1
                if self.on_error is not None:
                    self.on_error(exc, topic)
                else:
                    raise
        for sub in subs:
            sub._put(topic, msg)

    def listen(self, fn: Listener, topics: Iterable[str] | None = None) -> _ListenerEntry:
        entry = _ListenerEntry(fn, frozenset(topics) if topics is not None else None)
        self._listeners.append(entry)
        self._routes.clear()
        return entry

    def unlisten(self, entry: _ListenerEntry) -> None:
        self._listeners.remove(entry)
        self._routes.clear()

    def subscribe(self, topics: Iterable[str] | None = None, maxsize: int = 1000) -> Subscription:
        sub = Subscription(self, frozenset(topics) if topics is not None else None, maxsize)
        self._subs.append(sub)
        self._routes.clear()
        return sub

    def _remove(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)
            self._routes.clear()

    def _route(self, topic: str) -> tuple[tuple[_ListenerEntry, ...], tuple[Subscription, ...]]:
        route = (
            tuple(e for e in self._listeners if e.matches(topic)),
            tuple(s for s in self._subs if s.matches(topic)),
        )
        self._routes[topic] = route
        return route

    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self._subs)
