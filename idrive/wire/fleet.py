"""The fleet's messages on MQTT: topic names and JSON payloads, as pure functions (bytes in, values out).

Everything that arrives from the network is bounded and validated here before anything acts on it:
a payload that is too long, not JSON, or not of its topic's form is a ``FleetMessageError`` naming the
field, never an exception from deep inside. The one exception to strictness is the e-stop: whatever
its payload, ``decode_estop`` gives a reason, so a garbled e-stop still stops (as on JSON-RPC).

Topics, under ``prefix`` (``[fleet] topic_prefix``):

| topic | who publishes | retained | payload |
| --- | --- | --- | --- |
| ``P/robot/ID/state`` | the robot (last will: ``online: false``) | yes | ``RobotState`` |
| ``P/robot/ID/cmd`` | the coordinator | never (a robot runs no retained command) | a JSON-RPC request |
| ``P/robot/ID/reply`` | the robot | no | its JSON-RPC reply |
| ``P/robot/ID/event`` | the robot | no | ``RobotEvent``: mission ends, e-stop acks, broker-loss actions |
| ``P/estop`` | anyone with the fleet's credentials | no (a retained one holds every robot) | ``{"reason": ...}`` |
| ``P/coordinator/state`` | the coordinator | yes | its progress (``idrive fleet run``'s status) |

``MAX_PAYLOAD`` bounds every message of ours, and the broker and the robot's client are sized from it
(``MAX_PACKET``): a bigger message is dropped by the broker and never reaches a robot's memory.
"""

from __future__ import annotations

import json
import math
import socket
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from idrive.errors import format_validation_error

# every client sends at once: an e-stop waits for no ACK of an earlier packet (Nagle)
NODELAY = ((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),)
MAX_PAYLOAD = 64 * 1024  # the longest message of ours; an assignment is ~1 KB
# the longest MQTT packet that carries one: the payload, its topic (a prefix of at most 200 characters and
# a robot id of 64), MQTT 5 properties and the fixed header, with room to spare
MAX_PACKET = MAX_PAYLOAD + 4096
# the JSON-RPC methods a fleet command may call: motion under the robot's roles, never config or logs
FLEET_METHODS = ("mission.start", "mission.pause", "mission.resume", "mission.abort", "estop.reset", "status")
ESTOP_DEFAULT = "fleet e-stop"
ESTOP_REASON_MAX = 300


class FleetMessageError(ValueError):
    """A message that is not what its topic says it holds: ``field: why``."""


@dataclass(frozen=True)
class Topics:
    prefix: str

    def state(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/state"

    def cmd(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/cmd"

    def reply(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/reply"

    def event(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/event"

    @property
    def estop(self) -> str:
        return f"{self.prefix}/estop"

    @property
    def coordinator(self) -> str:
        return f"{self.prefix}/coordinator/state"

    def all_robots(self, kind: str) -> str:
        return f"{self.prefix}/robot/+/{kind}"

    def robot_of(self, topic: str) -> tuple[str, str] | None:
        """``(robot id, kind)`` of a robot topic, else None."""
        head = f"{self.prefix}/robot/"
        if not topic.startswith(head):
            return None
        rest = topic[len(head):].split("/")
        if len(rest) != 2 or not rest[0]:
            return None
        return rest[0], rest[1]


_STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class RobotState(BaseModel):
    """What a robot says of itself, retained: the coordinator's picture of the field."""

    model_config = _STRICT
    robot: str = Field(min_length=1, max_length=64)
    online: bool
    seq: int = Field(0, ge=0)
    t: float | None = None  # the robot's clock (virtual in a simulation)
    state: str = Field("unknown", max_length=32)
    phase: str = Field("none", max_length=32)
    step: int = -1
    cycle: int = 0
    strokes: int = 0
    mission: str | None = Field(None, max_length=200)
    assignment: str | None = Field(None, max_length=100)
    x_m: float | None = None
    y_m: float | None = None
    heading_deg: float | None = None
    energy_wh: float | None = None
    reasons: list[str] = Field(default_factory=list, max_length=20)
    broker_lost: int = Field(0, ge=0, description="times the broker was lost since start")
    policy: str | None = Field(None, max_length=300, description="'pause' while paused by the broker-loss policy")
    instance: str | None = Field(None, max_length=120, description="this daemon's run (host:pid:tag): another "
                                 "instance on this robot's topic is a second daemon with the same robot_id")
    duplicate: str | None = Field(None, max_length=500, description="set when the robot found its id in use "
                                  "by another daemon: who, and how it was seen; it then takes no job")


class RobotEvent(BaseModel):
    model_config = _STRICT
    robot: str = Field(min_length=1, max_length=64)
    kind: Literal["mission_end", "estop_ack", "policy", "rejoined"]
    t: float | None = None
    assignment: str | None = Field(None, max_length=100)
    outcome: str | None = Field(None, max_length=32)
    seq: int | None = None
    mono: float | None = None  # CLOCK_MONOTONIC when it happened (one machine: comparable across processes)
    x_m: float | None = None
    y_m: float | None = None
    energy_wh: float | None = None
    detail: str | None = Field(None, max_length=500)


def _load(payload: bytes | bytearray | str, what: str) -> Any:
    if isinstance(payload, str):
        payload = payload.encode("utf-8", "replace")
    if len(payload) > MAX_PAYLOAD:
        raise FleetMessageError(f"{what}: {len(payload)} bytes, over the {MAX_PAYLOAD} a fleet message may have")
    try:
        return json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise FleetMessageError(f"{what}: not JSON ({str(exc)[:120]})") from None


def finite(obj: Any) -> Any:
    """JSON-safe: NaN and infinity become null (the pose before the first fix)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    return obj


def dumps(obj: Any) -> bytes:
    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    return json.dumps(finite(obj), separators=(",", ":"), allow_nan=False).encode()


def _model(cls: type[BaseModel], payload: bytes | bytearray | str, what: str) -> Any:
    data = _load(payload, what)
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        raise FleetMessageError(f"{what}: " + "; ".join(format_validation_error(exc))) from None


def decode_state(payload: bytes | bytearray | str) -> RobotState:
    return _model(RobotState, payload, "state")


def decode_event(payload: bytes | bytearray | str) -> RobotEvent:
    return _model(RobotEvent, payload, "event")


def decode_command(payload: bytes | bytearray | str) -> dict[str, Any]:
    """A JSON-RPC request of the fleet's methods; the params are the method's (validated by it)."""
    msg = _load(payload, "cmd")
    if not isinstance(msg, dict):
        raise FleetMessageError(f"cmd: a JSON object is needed (got {type(msg).__name__})")
    extra = sorted(set(msg) - {"jsonrpc", "id", "method", "params"})
    if extra:
        raise FleetMessageError(f"cmd: unknown keys {', '.join(str(k)[:40] for k in extra[:5])}")
    method = msg.get("method")
    if method not in FLEET_METHODS:
        raise FleetMessageError(f"cmd.method: {str(method)[:60]!r} is not a fleet method "
                                f"(one of {', '.join(FLEET_METHODS)})")
    id_ = msg.get("id")
    if not (id_ is None or (isinstance(id_, str) and len(id_) <= 100)
            or (isinstance(id_, int) and not isinstance(id_, bool) and abs(id_) < 2**53)):
        raise FleetMessageError("cmd.id: a string of at most 100 characters or an integer")
    params = msg.get("params", {})
    if not isinstance(params, dict):
        raise FleetMessageError("cmd.params: a JSON object is needed")
    return {"jsonrpc": "2.0", "id": id_, "method": method, "params": params}


def decode_estop(payload: bytes | bytearray | str) -> tuple[str, int | None]:
    """(reason, seq) of a fleet e-stop, whatever was sent: it never fails."""
    try:
        msg = _load(payload, "estop")
    except FleetMessageError:
        return ESTOP_DEFAULT + " (unreadable payload)", None
    reason: Any = msg.get("reason") if isinstance(msg, dict) else msg if isinstance(msg, str) else None
    seq = msg.get("seq") if isinstance(msg, dict) else None
    if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < 2**53:
        seq = None
    if not isinstance(reason, str) or not reason.strip():
        reason = ESTOP_DEFAULT
    return reason[:ESTOP_REASON_MAX], seq


def offline_state(robot: str, instance: str | None = None) -> bytes:
    """The last will: the broker publishes it, retained, when the robot's connection dies (with the
    instance, so that a will can be told from a second daemon's under the same robot id)."""
    return dumps({"robot": robot, "online": False, "state": "offline",
                  **({"instance": instance} if instance is not None else {})})
