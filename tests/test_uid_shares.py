"""The bookkeeping under the stop path: seats per uid over every surface (``UidShares``), and the bounded
first look at a refused peer's request (``first_look``). Pure: no socket, no loop."""

from __future__ import annotations

import json
import timeit

import pytest

from idrive.daemon.budget import UidShares
from idrive.wire.jsonrpc import FirstLook, first_look

ESTOP_BUDGET = 8192


def shares(per_uid: int = 8, reserve: int = 1) -> UidShares:
    return UidShares(per_uid, reserve, frozenset({"page-estop"}))


def take_all(s: UidShares, pool: str, cap: int, uid: int, privileged: bool = False) -> int:
    n = 0
    while not s.take(pool, cap, uid, privileged, "clients", "rpc.max_clients"):
        n += 1
        assert n <= cap
    return n


def test_an_unprivileged_uid_holds_half_the_unreserved_slots_and_never_the_reserved_one() -> None:
    s = shares()
    assert take_all(s, "socket", 16, 1001) == 8  # (16 - 1) / 2, rounded up
    assert take_all(s, "socket", 16, 1002) == 7  # the rest but the reserved one
    why = s.take("socket", 16, 1003, False, "clients", "rpc.max_clients")
    assert "the last 1 of 16 clients (rpc.max_clients) are kept for operators" in why and "uid 1003" in why
    assert s.take("socket", 16, 0, True, "clients", "rpc.max_clients") == ""  # the operator gets in
    assert s.take("socket", 16, 0, True, "clients", "rpc.max_clients") == "too many clients (rpc.max_clients = 16)"
    assert s.used["socket"] == 16


def test_the_share_message_names_the_uid_and_its_count() -> None:
    s = shares()
    assert take_all(s, "live", 4, 1001) == 2
    why = s.take("live", 4, 1001, False, "live viewers", "live.max_clients")
    assert why == ("uid 1001 holds 2 of 4 live viewers (live.max_clients), its share: half of those not kept "
                   "for operators")


@pytest.mark.parametrize(("cap", "reserved", "share"), [(1, 0, 1), (2, 1, 1), (3, 1, 1), (4, 1, 2), (16, 1, 8)])
def test_a_small_surface_keeps_one_seat_for_anyone(cap: int, reserved: int, share: int) -> None:
    s = shares()
    assert s.reserved(cap) == reserved and s.share(cap) == share
    assert take_all(s, "p", cap, 1001) == share


def test_the_cap_per_uid_counts_every_surface_but_the_estop_only_pages() -> None:
    s = shares(per_uid=3)
    assert take_all(s, "socket", 16, 1001) == 3
    why = s.take("page", 4, 1001, False, "operator pages", "operator.max_clients")
    assert "uid 1001 holds 3 connections over the socket, the operator page and the live view" in why
    assert "rpc.max_clients_per_uid = 3" in why
    assert s.take("page-estop", 4, 1001, False, "pages", "k") == ""  # a way to stop, not a seat
    assert s.holds(1001) == 3 and s.holds(1001, "page-estop") == 1
    # privileged uids are held to the same total: the reserve is a seat, not a blank cheque
    assert take_all(s, "socket", 16, 0, privileged=True) == 3


def test_release_gives_the_slot_back_and_a_stray_release_changes_nothing() -> None:
    s = shares()
    assert take_all(s, "live", 4, 1001) == 2
    s.release("live", 1001)
    assert s.holds(1001, "live") == 1 and s.used["live"] == 1 and s.holds(1001) == 1
    s.release("live", 4242)  # never held
    s.release("socket", 1001)
    assert s.used == {"live": 1} and s.total == {1001: 1}
    s.release("live", 1001)
    assert s.used == {} and s.held == {} and s.total == {}
    assert not s.full("live", 4)


def test_no_reserve_when_configured_off() -> None:
    s = shares(reserve=0)
    assert take_all(s, "socket", 4, 1001) == 2 and take_all(s, "socket", 4, 1002) == 2


# ---- first_look: JSON, not bytes, at a bounded cost ----------------------------------------------
@pytest.mark.parametrize(("line", "estop", "id_"), [
    (b'{"jsonrpc":"2.0","id":8,"method":"\\u0065stop"}\n', True, 8),
    (b'{"jsonrpc":"2.0","id":8,"method":"\\u0065\\u0073\\u0074\\u006f\\u0070"}\n', True, 8),
    (b'{"jsonrpc":"2.0","\\u006dethod":"estop","\\u0069d":"k"}\n', True, "k"),
    (b'{"jsonrpc":"2.0","method":"estop","params":{"reason":"x"}}\n', True, None),
    (b'[{"jsonrpc":"2.0","method":"status","id":1},{"jsonrpc":"2.0","method":"\\u0065stop","id":2}]\n', True, None),
    (b'{"jsonrpc":"2.0","method":"status","id":"abc"}\n', False, "abc"),
    (b'{"jsonrpc":"2.0","method":"status","params":{"note":"estop"},"id":3}\n', False, 3),  # a word, not the method
    (b'{"jsonrpc":"2.0","method":"estop.reset","id":4}\n', False, 4),
    (b'{"jsonrpc":"2.0","method":"status","id":NaN}\n', False, None),  # an id JSON-RPC does not allow
    (b'{"jsonrpc":"2.0","method":"status","id":true}\n', False, None),
    (b'"estop"\n', False, None),
    (b'{"jsonrpc":"2.0","method":"est\n', False, None),
])
def test_first_look_reads_the_request_as_json(line: bytes, estop: bool, id_: object) -> None:
    look = first_look(line, ESTOP_BUDGET)
    assert (look.estop, look.id) == (estop, id_)


def test_first_look_does_not_parse_what_cannot_hold_an_estop_or_an_id() -> None:
    flood = b"[" + b",".join([b"{}"] * 2000) + b"]\n"
    assert first_look(flood, ESTOP_BUDGET) == FirstLook(parsed=False)
    assert first_look(b"[" * 8000 + b"\n", ESTOP_BUDGET) == FirstLook(parsed=False)


def test_first_look_over_the_budget_is_not_parsed_and_deep_nesting_is_cheap() -> None:
    big = json.dumps({"jsonrpc": "2.0", "method": "estop", "params": {"reason": "x" * 9000}, "id": 1}).encode()
    assert first_look(big, ESTOP_BUDGET) == FirstLook(parsed=False)
    deep = b"[" * 4000 + b'{"method":"estop"}' + b"]" * 4000  # 8 kB: within the budget, past the parser's depth
    assert len(deep) <= ESTOP_BUDGET + 100
    look = first_look(deep[:ESTOP_BUDGET], ESTOP_BUDGET)
    assert not look.estop and look.parsed is False
    per_call = min(timeit.repeat(lambda: first_look(deep[:ESTOP_BUDGET], ESTOP_BUDGET), number=20, repeat=5)) / 20
    assert per_call < 0.005  # a RecursionError, not 4,000 frames of work (~50 µs on the dev VM)
