"""JSON-RPC 2.0, hand-written: the dispatcher, the error codes, the config section and the bus records.

Why by hand (``docs/decisions.md``): the libraries tried either answer ``[1,2]`` with one error instead of
two, or ``[]`` with ``[]``, or coerce ``"3"`` into ``3``. This module follows the spec to the letter:

- a line that is not JSON → -32700 with ``id: null``; not a request object → -32600;
- ``[]`` → one -32600 object; ``[1, 2, 3]`` → an array of three -32600 objects;
- a request without ``id`` is a notification: never answered, not even with an error; a batch of
  only notifications gets no reply at all;
- unknown method → -32601; parameters that fail their pydantic model (strict mode: ``"3"`` is not
  an int) → -32602 with the list of ``field: problem`` lines as ``data``; an unexpected exception
  → a bare -32603 (the traceback goes to the log, not to the client).

Application errors are ``RpcError`` with a code from ``AppError`` (-32000 down, stable: clients may
switch on them) and a message naming the cause, e.g. "not allowed in ESTOP: reset first".

Transport-free: ``Dispatcher.handle_line(bytes, session)`` returns the reply bytes or None, so the
spec's examples are unit-tested without a socket (``tests/test_rpc_spec.py``).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field, fields, is_dataclass
from enum import Enum, IntEnum
from typing import Any

import structlog
from pydantic import BaseModel, ConfigDict, ValidationError

from idrive.errors import format_validation_error

log = structlog.get_logger("idrive.rpc")

TOPIC_RPC_REQUEST = "/rpc/request"
TOPIC_RPC_REPLY = "/rpc/reply"
TOPIC_RPC_CLIENT = "/rpc/client"

PARSE_ERROR = -32700
INVALID_REQUEST = -32600
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
INTERNAL_ERROR = -32603


class AppError(IntEnum):
    """Application error codes. Stable: append new ones, never renumber."""

    REFUSED = -32000  # the state machine refused the event; message = its reason
    FORBIDDEN = -32001  # the caller's role may not call this method
    NOT_READY = -32002  # devices have not all reported yet (HAL self-test not passed)
    UNAVAILABLE = -32003  # the feature is not in this build or not configured (e.g. no recorder)
    TOO_MANY_CLIENTS = -32004  # over rpc.max_clients: only `estop` is served, then the link closes
    REQUEST_TOO_LARGE = -32005  # a line over rpc.max_request_bytes; the connection is closed after it
    LIMIT = -32006  # another cap reached (subscriptions per client)
    NOT_FOUND = -32007  # e.g. unsubscribe from an unknown subscription
    LEASE_HELD = -32008  # motion is leased to another client (lease.take takes it over)


class RpcError(Exception):
    def __init__(self, code: int, message: str, data: Any = None) -> None:
        super().__init__(message)
        self.code = int(code)
        self.message = message
        self.data = data


class Params(BaseModel):
    """Base of every method's parameters: strict types, unknown keys refused."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)


# ---- bus records ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RpcRequestRecord:
    t: float
    client: int
    uid: int
    role: str
    method: str
    id: str  # the request id as JSON ("" for a notification)
    params: str  # compact JSON, cut at 2 KiB


@dataclass(frozen=True, slots=True)
class RpcReplyRecord:
    t: float
    client: int
    method: str
    id: str
    ok: bool
    code: int = 0
    message: str = ""
    duration_ms: float = 0.0


@dataclass(frozen=True, slots=True)
class RpcClientRecord:
    t: float
    client: int
    event: str  # connected | disconnected | refused | lease_expired | subscriber_dropped
    uid: int = -1
    gid: int = -1
    pid: int = -1
    role: str = ""
    detail: str = ""


# ---- JSON -------------------------------------------------------------------------------------
_FIELDS: dict[type, tuple[str, ...]] = {}


def jsonable(obj: Any) -> Any:
    """Bus records and results to JSON types: NaN/inf → null (JSON has no NaN), bytes → hex."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj.value if isinstance(obj, Enum) else obj
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return bytes(obj).hex()
    if isinstance(obj, BaseModel):
        return jsonable(obj.model_dump(mode="json"))
    if is_dataclass(obj) and not isinstance(obj, type):
        names = _FIELDS.get(type(obj))
        if names is None:
            names = _FIELDS[type(obj)] = tuple(f.name for f in fields(obj))
        return {n: jsonable(getattr(obj, n)) for n in names}
    return str(obj)


def dumps(obj: Any) -> bytes:
    try:
        return json.dumps(obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode() + b"\n"
    except UnicodeEncodeError:  # a lone surrogate echoed from a request: escape it
        return json.dumps(obj, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode() + b"\n"


def error_obj(code: int, message: str, id_: Any = None, data: Any = None) -> dict[str, Any]:
    err: dict[str, Any] = {"code": code, "message": message}
    if data is not None:
        err["data"] = data
    return {"jsonrpc": "2.0", "error": err, "id": id_}


def notification(method: str, params: Any) -> bytes:
    return dumps({"jsonrpc": "2.0", "method": method, "params": params})


# ---- the dispatcher ---------------------------------------------------------------------------
def _is_estop(m: Any) -> bool:
    return isinstance(m, dict) and m.get("method") == "estop"


@dataclass(frozen=True, slots=True)
class FirstLook:
    """What a request line is, as far as a refusal needs to know: does it hold an e-stop, and its id."""

    estop: bool = False
    id: Any = None  # the request's id when the line is one request whose id JSON-RPC allows; else None
    parsed: bool = False


def first_look(line: bytes, max_bytes: int) -> FirstLook:
    """Read ``line`` as JSON, at a bounded cost, for a peer that is about to be refused.

    Bytes are not enough: ``"\\u0065stop"`` is ``"estop"`` to any JSON parser, and a batch may hold
    the e-stop anywhere. So the line is parsed, but only when it is at most ``max_bytes`` long and a
    pre-check says parsing can change the answer: a line naming the method ``estop`` holds the bytes
    ``estop`` or a ``\\u`` escape (no other JSON escape yields a letter), and one with an id holds
    ``"id"`` or a ``\\u`` escape. A flood of ``{}`` or of ``[[[[`` is therefore not parsed at all,
    and a deep one that is costs one ``RecursionError`` (the C parser's depth limit).
    """
    if len(line) > max_bytes:
        return FirstLook()
    escaped = b"\\u" in line
    if not (escaped or b"estop" in line or b'"id"' in line):
        return FirstLook()
    try:
        msg = json.loads(line)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return FirstLook()
    if isinstance(msg, list):
        return FirstLook(any(_is_estop(m) for m in msg), None, True)
    if not isinstance(msg, dict):
        return FirstLook(parsed=True)
    id_ = msg.get("id")
    return FirstLook(_is_estop(msg), None if id_problem(id_) else id_, True)


Handler = Callable[[Any, Any], Awaitable[Any]]  # (call context, params model) -> result


@dataclass(frozen=True, slots=True)
class MethodSpec:
    name: str
    params: type[Params]
    fn: Handler
    role: str = "viewer"
    motion: bool = False  # starts motion: the caller becomes the motion owner and holds a lease
    doc: str = ""
    # runs whatever is wrong with its request (the e-stop): the handler then gets ``None`` for its
    # params, and the raw params in ``Call.raw``, and must make do
    always: bool = False


@dataclass
class Call:
    """What a handler sees: the session it came from and the spec of the method called."""

    session: Any
    spec: MethodSpec
    id: Any = None
    raw: Any = None  # the params as sent (for an ``always`` method whose params did not validate)


MAX_ID_INT = 2**53  # ids beyond this are not exact in most clients' JSON (doubles)
MAX_ID_CHARS = 256


def id_problem(id_: Any) -> str:
    """Why an id is not one JSON-RPC allows ('' when it is fine)."""
    if id_ is None:
        return ""
    if isinstance(id_, bool) or not isinstance(id_, (str, int, float)):
        return "id must be a string, a number or null"
    if isinstance(id_, float) and not math.isfinite(id_):
        return "id must be a finite number"
    if isinstance(id_, int) and abs(id_) > MAX_ID_INT:
        return f"id must be within ±2^53 (got a {len(str(abs(id_)))}-digit number)"
    if isinstance(id_, str):
        if len(id_) > MAX_ID_CHARS:
            return f"id longer than {MAX_ID_CHARS} characters"
        try:
            id_.encode("utf-8")
        except UnicodeEncodeError:
            return "id is not valid Unicode (a lone surrogate)"
    return ""


@dataclass
class Dispatcher:
    methods: dict[str, MethodSpec] = field(default_factory=dict)
    publish: Callable[[str, Any], None] | None = None
    now: Callable[[], float] = time.monotonic
    # called before each method's params are validated (role and lease checks live in the server);
    # may raise RpcError
    before: Callable[[Call], None] | None = None
    after: Callable[[Call, Any], None] | None = None
    # told how many requests a line held (the server's budget), before any of them runs
    charge: Callable[[Any, int], None] | None = None
    max_batch: int = 100
    _discovered: dict[str, Any] | None = None  # rpc.discover's answer: the schemas cost ms to build

    def add(self, spec: MethodSpec) -> None:
        self.methods[spec.name] = spec
        self._discovered = None

    async def handle_line(self, line: bytes, session: Any = None) -> bytes | None:
        """One framed line in; the reply line out, or None when nothing is to be sent. Never raises."""
        try:
            return await self._handle_line(line, session)
        except RecursionError:
            return dumps(error_obj(INVALID_REQUEST, "Invalid Request: nested too deeply"))

    async def _handle_line(self, line: bytes, session: Any) -> bytes | None:
        try:
            msg = json.loads(line)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            if self.charge is not None:
                self.charge(session, 1)
            self._record_request(session, "", None, None, notif=False)
            why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
            reply = error_obj(PARSE_ERROR, f"Parse error: {why}")
            self._record_reply(session, "", reply, 0.0)
            return dumps(reply)
        if isinstance(msg, list):
            if self.charge is not None:
                self.charge(session, max(1, len(msg)))
            if not msg:
                return dumps(error_obj(INVALID_REQUEST, "Invalid Request: empty batch"))
            # the spec lets a server take a batch in any order: its e-stops first, whatever else it holds
            first = [m for m in msg if _is_estop(m)]
            if len(msg) > self.max_batch:
                answers = [await self.handle_obj(m, session) for m in first[:1]]
                too_big = error_obj(INVALID_REQUEST, f"Invalid Request: batch too large ({len(msg)} requests; "
                                                     f"rpc.max_batch is {self.max_batch})")
                out = [r for r in answers if r is not None] + [too_big]
                return dumps(out if len(out) > 1 else too_big)
            rest = [m for m in msg if not _is_estop(m)]
            replies = []
            for m in first + rest:
                r = await self.handle_obj(m, session)
                if r is not None:
                    replies.append(r)
                await asyncio.sleep(0)  # between requests: another client's e-stop is not kept waiting
            return dumps(replies) if replies else None
        if self.charge is not None:
            self.charge(session, 1)
        single = await self.handle_obj(msg, session)
        return dumps(single) if single is not None else None

    async def handle_obj(self, msg: Any, session: Any = None) -> dict[str, Any] | None:
        t0 = time.perf_counter()
        if not isinstance(msg, dict):
            return error_obj(INVALID_REQUEST, "Invalid Request: not an object")
        notif = "id" not in msg
        id_ = msg.get("id")
        method = msg.get("method")
        name = method if isinstance(method, str) else ""
        reply = self._check_envelope(msg, id_)
        if reply is not None:  # not a valid request, so not a notification either: always answered
            self._record_request(session, name, msg.get("params"), reply["id"], False)
            spec = self.methods.get(name)
            if spec is not None and spec.always:  # the e-stop lands all the same
                done = await self._call(name, msg.get("params"), None, session, force=True)
                reply["error"]["data"] = {name: done.get("result", done.get("error"))}
            self._record_reply(session, name, reply, (time.perf_counter() - t0) * 1e3)
            return reply
        self._record_request(session, name, msg.get("params"), id_, notif)
        reply = await self._call(name, msg.get("params"), id_, session)
        self._record_reply(session, name, reply, (time.perf_counter() - t0) * 1e3, notif)
        return None if notif else reply

    def _check_envelope(self, msg: dict[str, Any], id_: Any) -> dict[str, Any] | None:
        problem = id_problem(id_)
        if problem:
            return error_obj(INVALID_REQUEST, f"Invalid Request: {problem}")
        if msg.get("jsonrpc") != "2.0":
            return error_obj(INVALID_REQUEST, 'Invalid Request: "jsonrpc" must be exactly "2.0"', id_)
        if not isinstance(msg.get("method"), str):
            return error_obj(INVALID_REQUEST, 'Invalid Request: "method" must be a string', id_)
        if "params" in msg and not isinstance(msg["params"], (dict, list)):
            return error_obj(INVALID_REQUEST, 'Invalid Request: "params" must be an object or an array', id_)
        extra = set(msg) - {"jsonrpc", "method", "params", "id"}
        if extra:
            return error_obj(INVALID_REQUEST, f"Invalid Request: unknown member(s) {sorted(extra)}", id_)
        return None

    async def _call(self, name: str, raw: Any, id_: Any, session: Any, force: bool = False) -> dict[str, Any]:
        spec = self.methods.get(name)
        if spec is None:
            return error_obj(METHOD_NOT_FOUND, f"Method not found: {name!r} (rpc.discover lists the methods)", id_)
        call = Call(session, spec, id_, raw)
        try:
            if self.before is not None:  # the role first: a refused caller costs no validation
                self.before(call)
            params: Params | None = None
            if not force:
                try:
                    params = self._validate(spec, raw)
                except ValidationError as exc:
                    if not spec.always:
                        lines = format_validation_error(exc)
                        return error_obj(INVALID_PARAMS, f"Invalid params: {'; '.join(lines)}", id_, lines)
                except RpcError:
                    if not spec.always:
                        raise
            result = await spec.fn(call, params)
            if self.after is not None:
                self.after(call, result)
            return {"jsonrpc": "2.0", "result": jsonable(result), "id": id_}
        except RpcError as exc:
            return error_obj(exc.code, exc.message, id_, jsonable(exc.data))
        except Exception as exc:
            log.error("rpc_internal_error", method=name, error=repr(exc), exc_info=True)
            return error_obj(INTERNAL_ERROR, "Internal error", id_)

    @staticmethod
    def _validate(spec: MethodSpec, raw: Any) -> Params:
        if isinstance(raw, list):
            names = list(spec.params.model_fields)
            if len(raw) > len(names):
                raise RpcError(INVALID_PARAMS, f"Invalid params: {spec.name} takes at most {len(names)} "
                                               f"positional parameters, got {len(raw)}")
            raw = dict(zip(names, raw, strict=False))
        return spec.params.model_validate(raw if raw is not None else {})

    # ---- the record: every request and reply goes on the bus ---------------------------------------
    def _record_request(self, session: Any, method: str, params: Any, id_: Any, notif: bool) -> None:
        if self.publish is None:
            return
        try:
            p = json.dumps(params, separators=(",", ":"))[:2048] if params is not None else ""
        except (TypeError, ValueError):
            p = "<unserialisable>"
        self.publish(TOPIC_RPC_REQUEST, RpcRequestRecord(
            self.now(), getattr(session, "id", 0), getattr(session, "uid", -1), getattr(session, "role", ""),
            method, "" if notif else json.dumps(id_), p))

    def _record_reply(self, session: Any, method: str, reply: dict[str, Any], ms: float, notif: bool = False) -> None:
        if self.publish is None:
            return
        err = reply.get("error")
        self.publish(TOPIC_RPC_REPLY, RpcReplyRecord(
            self.now(), getattr(session, "id", 0), method, "" if notif else json.dumps(reply.get("id")),
            err is None, err["code"] if err else 0, err["message"] if err else "", round(ms, 3)))

    def discover(self) -> dict[str, Any]:
        """``rpc.discover``: every method with its role and its parameters' JSON Schema."""
        if self._discovered is None:
            self._discovered = self._discover()
        return self._discovered

    def _discover(self) -> dict[str, Any]:
        return {
            "jsonrpc": "2.0",
            "methods": [
                {"name": s.name, "role": s.role, "motion": s.motion, "description": s.doc,
                 "params": s.params.model_json_schema()}
                for s in sorted(self.methods.values(), key=lambda s: s.name)
            ],
            "errors": {e.name.lower(): int(e) for e in AppError},
        }
