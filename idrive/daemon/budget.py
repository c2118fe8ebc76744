"""What a client may cost: a token bucket per connection, a gate on new connections, the slots per uid.

Pure bookkeeping with the time passed in, so the rules are unit-tested without a socket. The
server charges a connection one token per request (a batch costs its length) *after* serving a
line, and sleeps off any debt before it reads the next one: a flooding client is slowed to its
rate by its own socket's back-pressure, and the others never wait behind it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class TokenBucket:
    rate: float  # tokens per second
    burst: float  # the most a client may spend at once
    tokens: float = field(default=-1.0)
    t: float = 0.0

    def __post_init__(self) -> None:
        if self.tokens < 0:
            self.tokens = self.burst

    def _refill(self, now: float) -> None:
        if now > self.t:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = max(self.t, now)

    def charge(self, now: float, n: float = 1.0) -> float:
        """Spend ``n`` tokens (going into debt if need be); the seconds to wait before the next request."""
        self._refill(now)
        self.tokens -= n
        return 0.0 if self.tokens >= 0 else -self.tokens / self.rate

    def allow(self, now: float, n: float = 1.0) -> bool:
        """Spend ``n`` tokens only if they are there (for what is dropped rather than delayed)."""
        self._refill(now)
        if self.tokens < n:
            return False
        self.tokens -= n
        return True


@dataclass
class AcceptGate:
    """New connections, fairly: a rate per peer process.

    A process that connects in a loop spends its own budget only: another process (``idrive ctl
    estop`` from a shell) is admitted at once. How many connections a uid may hold is ``UidShares``'s.
    Refused connections are not clients: only an ``estop`` in their first request is served, and they
    cost no record.
    """

    rate: float  # connections per second per peer pid
    burst: float
    max_tracked: int = 4096
    buckets: dict[int, TokenBucket] = field(default_factory=dict)

    def admit(self, now: float, pid: int) -> str:
        """'' when admitted, else why not."""
        bucket = self.buckets.get(pid)
        if bucket is None:
            if len(self.buckets) >= self.max_tracked:  # forget the quiet ones: the table stays bounded
                self.buckets = {p: b for p, b in self.buckets.items() if b.tokens < b.burst}
                if len(self.buckets) >= self.max_tracked:
                    self.buckets.clear()
            bucket = self.buckets[pid] = TokenBucket(self.rate, self.burst, t=now)
        if not bucket.allow(now):
            return f"pid {pid} is connecting too fast (rpc.accept_rate_hz = {self.rate:g} per process)"
        return ""


@dataclass
class UidShares:
    """The daemon's slots, shared between peer uids: one count for every surface, so no user holds them all.

    A *pool* is one surface's slots (the socket's ``rpc.max_clients``, the operator page's
    ``operator.max_clients`` and its e-stop-only pages, the live view's ``live.max_clients``); its
    capacity is passed with each ``take``, as the surface's config has it. The rules, for a peer of
    ``uid`` taking a slot of a pool of ``cap``:

    - never more than ``cap`` slots are held;
    - the last ``reserve`` of them (at most ``cap - 1``) only go to a *privileged* peer, one whose role
      is operator or maintainer (``rpc.uid_roles`` / ``gid_roles``, root and the daemon's own user): the
      people who drive the robot always find a seat however many viewers are connected;
    - an unprivileged uid holds at most its *share* of a pool, half of the unreserved slots rounded
      up, so a second user always finds room too;
    - every uid holds at most ``per_uid`` slots over all the pools not in ``uncounted`` together (the
      e-stop-only pages are uncounted: they are a way to stop the robot, not a seat).

    Pure bookkeeping (the server owns one and tells it every open and close), unit-tested without a
    socket. E-stops never ask it: they are served over every cap.
    """

    per_uid: int
    reserve: int = 1
    uncounted: frozenset[str] = frozenset()
    used: dict[str, int] = field(default_factory=dict)  # pool -> slots held
    held: dict[tuple[str, int], int] = field(default_factory=dict)  # (pool, uid) -> slots held
    total: dict[int, int] = field(default_factory=dict)  # uid -> slots held in counted pools

    def reserved(self, cap: int) -> int:
        return max(0, min(self.reserve, cap - 1))

    def share(self, cap: int) -> int:
        """The most slots of a pool of ``cap`` one unprivileged uid may hold."""
        return max(1, -(-(cap - self.reserved(cap)) // 2))

    def full(self, pool: str, cap: int) -> bool:
        """No slot left for anyone: a caller may refuse before finding out who the peer is."""
        return self.used.get(pool, 0) >= cap

    def take(self, pool: str, cap: int, uid: int, privileged: bool, what: str, key: str) -> str:
        """Take a slot: '' when taken (``release`` it later), else why not, naming the rule and its key.

        ``what`` names the slots in the message ("clients", "operator pages"), ``key`` the config key
        of ``cap``."""
        used = self.used.get(pool, 0)
        if used >= cap:
            return f"too many {what} ({key} = {cap})"
        n = self.held.get((pool, uid), 0)
        if not privileged:
            r = self.reserved(cap)
            if used >= cap - r:
                return (f"the last {r} of {cap} {what} ({key}) are kept for operators and maintainers "
                        f"(rpc.reserved_slots); uid {uid} is neither")
            if n >= self.share(cap):
                return (f"uid {uid} holds {n} of {cap} {what} ({key}), its share: half of those not kept "
                        "for operators")
        counted = pool not in self.uncounted
        if counted and self.total.get(uid, 0) >= self.per_uid:
            return (f"uid {uid} holds {self.total[uid]} connections over the socket, the operator page and the "
                    f"live view (rpc.max_clients_per_uid = {self.per_uid})")
        self.used[pool] = used + 1
        self.held[(pool, uid)] = n + 1
        if counted:
            self.total[uid] = self.total.get(uid, 0) + 1
        return ""

    def release(self, pool: str, uid: int) -> None:
        n = self.held.get((pool, uid), 0)
        if n <= 0:  # never taken (or released already): the counts stay true
            return
        _dec(self.held, (pool, uid))
        _dec(self.used, pool)
        if pool not in self.uncounted:
            _dec(self.total, uid)

    def holds(self, uid: int, pool: str | None = None) -> int:
        """Slots ``uid`` holds in ``pool``, or in every counted pool."""
        return self.total.get(uid, 0) if pool is None else self.held.get((pool, uid), 0)


def _dec(d: dict[Any, int], key: Any) -> None:
    n = d.get(key, 0) - 1
    if n > 0:
        d[key] = n
    else:
        d.pop(key, None)
