"""What a client may cost: a token bucket per connection and a gate on new connections.

Pure bookkeeping with the time passed in, so the rules are unit-tested without a socket. The
server charges a connection one token per request (a batch costs its length) *after* serving a
line, and sleeps off any debt before it reads the next one: a flooding client is slowed to its
rate by its own socket's back-pressure, and the others never wait behind it.
"""

from __future__ import annotations

from dataclasses import dataclass, field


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
    """New connections, fairly: a rate per peer process, and a cap per peer uid on open ones.

    A process that connects in a loop spends its own budget only: another process (``idrive ctl
    estop`` from a shell) is admitted at once. Refused connections are not clients: only an
    ``estop`` on their first line is served, and they cost no record.
    """

    rate: float  # connections per second per peer pid
    burst: float
    per_uid: int
    max_tracked: int = 4096
    buckets: dict[int, TokenBucket] = field(default_factory=dict)
    open_by_uid: dict[int, int] = field(default_factory=dict)

    def admit(self, now: float, uid: int, pid: int) -> str:
        """'' when admitted (call ``closed`` later), else why not."""
        if self.open_by_uid.get(uid, 0) >= self.per_uid:
            return f"too many connections from uid {uid} (rpc.max_clients_per_uid = {self.per_uid})"
        bucket = self.buckets.get(pid)
        if bucket is None:
            if len(self.buckets) >= self.max_tracked:  # forget the quiet ones: the table stays bounded
                self.buckets = {p: b for p, b in self.buckets.items() if b.tokens < b.burst}
                if len(self.buckets) >= self.max_tracked:
                    self.buckets.clear()
            bucket = self.buckets[pid] = TokenBucket(self.rate, self.burst, t=now)
        if not bucket.allow(now):
            return f"pid {pid} is connecting too fast (rpc.accept_rate_hz = {self.rate:g} per process)"
        self.open_by_uid[uid] = self.open_by_uid.get(uid, 0) + 1
        return ""

    def closed(self, uid: int) -> None:
        n = self.open_by_uid.get(uid, 0) - 1
        if n > 0:
            self.open_by_uid[uid] = n
        else:
            self.open_by_uid.pop(uid, None)
