"""The dispatcher against the JSON-RPC 2.0 specification's own cases, without a socket."""

from __future__ import annotations

import asyncio
import json
from typing import Any

from pydantic import Field

from idrive.wire.jsonrpc import (
    TOPIC_RPC_REPLY,
    TOPIC_RPC_REQUEST,
    AppError,
    Call,
    Dispatcher,
    MethodSpec,
    Params,
    RpcError,
    RpcReplyRecord,
    RpcRequestRecord,
    jsonable,
)


class SubtractParams(Params):
    minuend: int
    subtrahend: int


class NoParams(Params):
    pass


class UpdateParams(Params):
    a: int = 0
    b: int = 0
    c: int = 0
    d: int = 0
    e: int = 0


class LenParams(Params):
    n: int = Field(ge=0, le=3)


def make() -> tuple[Dispatcher, list[tuple[str, Any]]]:
    seen: list[tuple[str, Any]] = []
    calls: list[str] = []

    async def subtract(call: Call, p: SubtractParams) -> int:
        return p.minuend - p.subtrahend

    async def update(call: Call, p: UpdateParams) -> None:
        calls.append("update")

    async def boom(call: Call, p: NoParams) -> None:
        raise KeyError("secret internals")

    async def refuse(call: Call, p: NoParams) -> None:
        raise RpcError(AppError.REFUSED, "not allowed in ESTOP: reset first")

    async def length(call: Call, p: LenParams) -> int:
        return p.n

    d = Dispatcher(publish=lambda topic, msg: seen.append((topic, msg)), now=lambda: 1.0)
    for name, fn, model in [("subtract", subtract, SubtractParams), ("update", update, UpdateParams),
                            ("notify_hello", update, UpdateParams), ("boom", boom, NoParams),
                            ("refuse", refuse, NoParams), ("length", length, LenParams)]:
        d.add(MethodSpec(name, model, fn))
    return d, seen


def call(d: Dispatcher, line: str | bytes) -> Any:
    raw = line.encode() if isinstance(line, str) else line
    out = asyncio.run(d.handle_line(raw))
    return None if out is None else json.loads(out)


def test_named_and_positional_params() -> None:
    d, _ = make()
    assert call(d, '{"jsonrpc":"2.0","method":"subtract","params":[42,23],"id":1}') == \
        {"jsonrpc": "2.0", "result": 19, "id": 1}
    assert call(d, '{"jsonrpc":"2.0","method":"subtract","params":{"subtrahend":23,"minuend":42},"id":"a"}') == \
        {"jsonrpc": "2.0", "result": 19, "id": "a"}


def test_parse_error_has_null_id() -> None:
    d, _ = make()
    r = call(d, '{"jsonrpc": "2.0", "method": "foobar, "params": "bar", "baz]')
    assert r["error"]["code"] == -32700 and r["id"] is None


def test_invalid_request() -> None:
    d, _ = make()
    r = call(d, '{"jsonrpc": "2.0", "method": 1, "params": "bar"}')
    assert r["error"]["code"] == -32600 and r["id"] is None
    assert call(d, '{"method":"subtract","params":[1,2],"id":3}')["error"]["code"] == -32600  # no "jsonrpc"
    assert call(d, '{"jsonrpc":"2.0","method":"subtract","params":5,"id":3}')["error"]["code"] == -32600
    assert call(d, '{"jsonrpc":"2.0","method":"subtract","id":{"x":1}}')["error"]["code"] == -32600
    assert call(d, '"just a string"')["error"]["code"] == -32600


def test_method_not_found() -> None:
    d, _ = make()
    r = call(d, '{"jsonrpc":"2.0","method":"foobar","id":"1"}')
    assert r["error"]["code"] == -32601 and r["id"] == "1" and "foobar" in r["error"]["message"]


def test_invalid_params_strict_types_and_ranges() -> None:
    d, _ = make()
    r = call(d, '{"jsonrpc":"2.0","method":"subtract","params":{"minuend":"42","subtrahend":1},"id":7}')
    assert r["error"]["code"] == -32602 and r["id"] == 7
    assert r["error"]["data"] == ["minuend: Input should be a valid integer (got '42')"]
    r = call(d, '{"jsonrpc":"2.0","method":"subtract","params":{"minuend":1},"id":8}')
    assert r["error"]["data"] == ["subtrahend: Field required"]
    r = call(d, '{"jsonrpc":"2.0","method":"length","params":{"n":9},"id":9}')
    assert r["error"]["code"] == -32602 and "less than or equal to 3" in r["error"]["message"]
    r = call(d, '{"jsonrpc":"2.0","method":"length","params":{"n":1,"bogus":2},"id":10}')
    assert r["error"]["data"] == ["bogus: Extra inputs are not permitted (got 2)"]
    r = call(d, '{"jsonrpc":"2.0","method":"subtract","params":[1,2,3],"id":11}')
    assert r["error"]["code"] == -32602


def test_internal_error_hides_the_exception() -> None:
    d, _ = make()
    r = call(d, '{"jsonrpc":"2.0","method":"boom","id":5}')
    assert r == {"jsonrpc": "2.0", "error": {"code": -32603, "message": "Internal error"}, "id": 5}


def test_application_error_code_and_message() -> None:
    d, _ = make()
    r = call(d, '{"jsonrpc":"2.0","method":"refuse","id":5}')
    assert r["error"] == {"code": -32000, "message": "not allowed in ESTOP: reset first"}


def test_notifications_get_no_reply_even_on_error() -> None:
    d, seen = make()
    assert call(d, '{"jsonrpc":"2.0","method":"update","params":[1,2,3,4,5]}') is None
    assert call(d, '{"jsonrpc":"2.0","method":"foobar"}') is None  # unknown method, still silent
    assert call(d, '{"jsonrpc":"2.0","method":"subtract","params":{"minuend":"x"}}') is None
    replies = [m for t, m in seen if t == TOPIC_RPC_REPLY]
    assert [r.ok for r in replies] == [True, False, False]  # recorded on the bus all the same


def test_batches() -> None:
    d, _ = make()
    r = call(d, "[]")
    assert isinstance(r, dict) and r["error"]["code"] == -32600 and r["id"] is None
    r = call(d, "[1,2,3]")
    assert isinstance(r, list) and len(r) == 3 and all(x["error"]["code"] == -32600 for x in r)
    r = call(d, "[1]")
    assert isinstance(r, list) and len(r) == 1
    r = call(d, """[
        {"jsonrpc": "2.0", "method": "subtract", "params": [42, 23], "id": "1"},
        {"jsonrpc": "2.0", "method": "notify_hello", "params": [7]},
        {"jsonrpc": "2.0", "method": "subtract", "params": [42, 23], "id": "2"},
        {"foo": "boo"},
        {"jsonrpc": "2.0", "method": "foo.get", "params": {"name": "myself"}, "id": "5"},
        {"jsonrpc": "2.0", "method": "boom", "id": "9"}
    ]""")
    by_id = {x["id"]: x for x in r}
    assert len(r) == 5
    assert by_id["1"]["result"] == 19 and by_id["2"]["result"] == 19
    assert by_id[None]["error"]["code"] == -32600
    assert by_id["5"]["error"]["code"] == -32601
    assert by_id["9"]["error"]["code"] == -32603
    assert call(d, '[{"jsonrpc":"2.0","method":"update","params":[1]},{"jsonrpc":"2.0","method":"update"}]') is None
    r = call(d, '[{"jsonrpc": "2.0", "method": "subtract", "params": [1, 2], "id": 1}, "junk"]')
    assert sorted(str(x["id"]) for x in r) == ["1", "None"]


def test_every_request_and_reply_is_recorded() -> None:
    d, seen = make()
    call(d, '{"jsonrpc":"2.0","method":"subtract","params":[5,3],"id":42}')
    call(d, "not json")
    reqs = [m for t, m in seen if t == TOPIC_RPC_REQUEST]
    reps = [m for t, m in seen if t == TOPIC_RPC_REPLY]
    assert all(isinstance(m, RpcRequestRecord) for m in reqs) and all(isinstance(m, RpcReplyRecord) for m in reps)
    assert (reqs[0].method, reqs[0].id, reqs[0].params) == ("subtract", "42", "[5,3]")
    assert (reps[0].ok, reps[0].id) == (True, "42")
    assert (reps[1].ok, reps[1].code) == (False, -32700)


def test_jsonable_has_no_nan_and_discover_lists_schemas() -> None:
    assert jsonable({"a": float("nan"), "b": (1.0, float("inf")), "c": b"\x01\x02"}) == \
        {"a": None, "b": [1.0, None], "c": "0102"}
    d, _ = make()
    doc = d.discover()
    names = [m["name"] for m in doc["methods"]]
    assert names == sorted(names) and "subtract" in names
    sub = next(m for m in doc["methods"] if m["name"] == "subtract")
    assert sub["params"]["required"] == ["minuend", "subtrahend"]
    assert doc["errors"]["refused"] == -32000
