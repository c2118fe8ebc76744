"""Who may take a seat on which surface: the server's ``UidShares`` as the socket, the page and the live view ask it.

The counting is ``idrive.daemon.budget.UidShares`` (pure, one table for every surface); this is the
glue that knows roles and surfaces: a peer is *privileged* when its role is operator or maintainer
(``RpcConfig.role_for``: ``rpc.uid_roles``, ``gid_roles``, root and the daemon's own user), the
operator page falls back to an e-stop-only page when its uid has no seat left, and a WebSocket
surface finds its peer's uid in the kernel's socket table (``idrive.daemon.webpeer``). The
``RpcServer`` owns one ``Seats``; nothing here ever refuses an e-stop (those are served over every cap).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from idrive.config.front import ROLE_RANK, RpcConfig
from idrive.daemon.budget import UidShares
from idrive.daemon.webpeer import loopback_owner

# one pool per surface; the page's e-stop-only sessions are a way to stop the robot, not a seat, so
# they do not count against rpc.max_clients_per_uid
SOCKET, PAGE, PAGE_ESTOP, LIVE = "socket", "page", "page-estop", "live"


def privileged(role: str) -> bool:
    """Operators and maintainers: the reserved slots are theirs."""
    return ROLE_RANK.get(role, 0) >= ROLE_RANK["operator"]


def _nothing() -> None:
    return None


class Seats:
    def __init__(self, cfg: RpcConfig, own_uid: int) -> None:
        self.cfg = cfg
        self.own_uid = own_uid
        self.shares = UidShares(cfg.max_clients_per_uid, cfg.reserved_slots, frozenset({PAGE_ESTOP}))

    def socket(self, uid: int, groups: tuple[int, ...]) -> str:
        """A slot of ``rpc.max_clients`` for a new connection: '' when taken, else why not."""
        role = self.cfg.role_for(uid, groups, self.own_uid)
        return self.shares.take(SOCKET, self.cfg.max_clients, uid, privileged(role), "clients", "rpc.max_clients")

    def page(self, uid: int, role: str, max_pages: int, estop_pages: int) -> tuple[str, str, str]:
        """``(role, why, pool)`` for a new operator page: a page with its role within its uid's share of
        ``operator.max_clients``, else an e-stop-only page within its share of ``estop_pages``, else no
        page (``pool`` ''; ``why`` says which rule). ``pool`` goes to ``RpcServer.open_session``, which
        gives the slot back when the session closes."""
        why = ""
        if role != "none":
            why = self.shares.take(PAGE, max_pages, uid, privileged(role), "operator pages", "operator.max_clients")
            if not why:
                return role, "", PAGE
        refused = self.shares.take(PAGE_ESTOP, estop_pages, uid, privileged(role), "e-stop-only operator pages",
                                   "the page's e-stop slots")
        if refused:  # no page at all: the last rule that said no is the one to tell
            return "none", refused, ""
        return "none", why, PAGE_ESTOP

    def web_admit(self, pool: str, cap: int, what: str, key: str) -> Callable[[Any], tuple[str, Callable[[], None]]]:
        """A gate for a WebSocket surface that holds no RPC session (the live view): called with a new
        client's TCP socket, it answers ``(why not, release)``, '' when a slot of ``pool`` is taken for
        the client's uid (``release`` gives it back). A loopback peer's uid is the kernel's; one that
        cannot be found (a peer on the network) counts as uid -1 with no role."""
        def admit(sock: Any) -> tuple[str, Callable[[], None]]:
            if self.shares.full(pool, cap):  # no seat for anyone: not worth a look at the socket table
                return f"too many {what} ({key} = {cap})", _nothing
            owner = loopback_owner(sock)
            uid = owner.uid if owner is not None else -1
            role = self.cfg.role_for(owner.uid, owner.groups, self.own_uid) if owner is not None else "none"
            why = self.shares.take(pool, cap, uid, privileged(role), what, key)
            if why:
                return why, _nothing
            return "", lambda: self.shares.release(pool, uid)
        return admit

    def release(self, pool: str, uid: int) -> None:
        self.shares.release(pool, uid)
