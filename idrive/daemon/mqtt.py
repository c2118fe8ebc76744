"""The robot's seat in the fleet: an MQTT 5 client on the daemon's front (``[fleet]`` in the config).

It sits beside the JSON-RPC server, on the front's loop, and reaches the control loop only through
the ``ControlPort`` as the server does: the control loop never waits on the network. What it does:

- publishes the robot's status and pose (``RobotState``), retained, at least every
  ``status_period_s`` and at once on a change of state, step or phase; its last will, published by
  the broker when the connection dies, is the same topic with ``online: false``;
- runs the coordinator's commands (``P/robot/ID/cmd``) through the daemon's own JSON-RPC dispatcher,
  as a session with the role ``fleet.role``: the same validation, roles and lease as a local client
  (a local operator holding the motion lease keeps it). A command published with the retain flag is
  never run: the broker would hand it over again on every reconnect (and, with persistence, after
  every broker restart), so a robot stopped since would start again with no fresh command;
- obeys the fleet-wide e-stop (``P/estop``), whatever its payload, and acknowledges it with the
  monotonic time at which the slide's stop command was given. A retained e-stop is obeyed too, on
  every connect: stale, it stops a robot that need not stop, which is safe (it is a held button:
  clear it on the broker), where ignoring a live one would not be;
- refuses messages over the codec's bound before it reads them: it tells the broker its maximum
  packet size (MQTT 5), so a bigger message is never sent to it;
- stamps its state with its instance and reads its own state topic, to find a second daemon with
  its ``robot_id`` (``idrive.daemon.fleetseat``): then it says so and takes no job;
- when the broker is lost, applies ``on_broker_loss`` locally: by default it lets the stroke under
  way end, then pauses, and never lets the robot drive on for longer than ``lease_s`` after the
  broker last answered. It reconnects by itself and says so; nothing resumes without a command.

Times are the robot's clock (``sup.now()``: virtual in a simulation, where the daemon runs at a
fixed speed-up); waits on the network are scaled so that they stay what they are in real time.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from collections import deque
from typing import Any

import aiomqtt
import structlog
from paho.mqtt.subscribeoptions import SubscribeOptions

from idrive.config.fleet import FleetConfig, parse_broker
from idrive.control._state import Event, State
from idrive.daemon.fleetseat import Seat
from idrive.daemon.mqttlink import PahoLog, connect_properties, explain
from idrive.daemon.surface import Session
from idrive.wire.fleet import (
    NODELAY,
    FleetMessageError,
    RobotState,
    Topics,
    decode_command,
    decode_estop,
    decode_state,
    dumps,
    finite,
    offline_state,
)
from idrive.wire.jsonrpc import AppError

log = structlog.get_logger("idrive.fleet")

FLEET_SESSION_ID = 1_000_000_000  # beyond any socket client's id
POLL_S = 0.25  # robot seconds between looks at the control loop (a stroke lasts 27-40 s)
CONTRACTION = {"contracting", "set_correct", "correcting", "regrip", "set_regrip"}
EXPANSION = {"expanding"}
EVENTS_MAX = 256


class _NoSocket:
    """The fleet session's writer: it has no socket (its replies go to MQTT), so nothing is written."""

    transport = None

    def write(self, data: bytes) -> None:
        pass

    def is_closing(self) -> bool:
        return True

    def close(self) -> None:
        pass


def snapshot(sup: Any) -> dict[str, Any]:
    """On the control loop: what the fleet is told, read in one breath."""
    st = sup.status_record()
    fsm = sup.fsm
    return {"t": st.t, "state": st.state, "phase": st.phase, "step": st.step, "cycle": st.cycle,
            "strokes": fsm.strokes, "mission": fsm.mission.name if fsm.mission is not None else None,
            "x_m": st.x_m, "y_m": st.y_m, "heading_deg": st.heading_deg, "energy_wh": st.energy_wh,
            "reasons": [str(r)[:200] for r in st.reasons][:20]}


def estop_now(sup: Any, reason: str) -> float:
    """On the control loop: the e-stop, and the monotonic time right after the slide's stop command."""
    sup.dispatch(Event.ESTOP, source="fleet", reason=reason)
    return time.monotonic()


def pause_now(sup: Any, reason: str) -> str | None:
    result = sup.dispatch(Event.PAUSE, source="fleet", reason=reason)
    return result.refused


def stroke_of(phase: str) -> str | None:
    if phase in CONTRACTION:
        return "contraction"
    if phase in EXPANSION:
        return "expansion"
    return None


class FleetClient:
    def __init__(self, server: Any, cfg: FleetConfig) -> None:
        self.server = server
        self.sup = server.sup
        self.port = server.port
        self.cfg = cfg
        self.topics = Topics(cfg.topic_prefix)
        self.host, self.tcp_port, _ = parse_broker(cfg.broker)
        self.session = Session(FLEET_SESSION_ID, os.getpid(), os.getuid(), os.getgid(), (), cfg.role,
                               _NoSocket(), closed=True, server=server)  # type: ignore[arg-type]
        server.sessions[FLEET_SESSION_ID] = self.session  # the lease watch sees the fleet as a client
        self.connected = False
        self.last_contact: float | None = None  # robot time of the broker's last answer
        self.lost = 0
        self.loss: dict[str, Any] | None = None  # the broker loss under way and what was done about it
        self.last_loss: dict[str, Any] | None = None
        self.snap: dict[str, Any] = {}
        self.seq = 0
        self.assignment: str | None = None
        self._assign_steps = 0
        self._ran = False
        self._last_step = -1
        self.events: deque[dict[str, Any]] = deque(maxlen=EVENTS_MAX)
        self.policy_paused = False  # paused by the broker-loss policy, and not resumed since
        self.seat = Seat(cfg.robot_id, clock=self.sup.now)
        self.paho = PahoLog(cfg.robot_id)  # what paho saw when a connection fails without saying why
        self.last_error: str | None = None  # why the last connection failed or ended
        self._wake = asyncio.Event()
        self.stats = {"commands": 0, "refused": 0, "bad_messages": 0, "estops": 0, "published": 0,
                      "retained_ignored": 0}

    # ---- what the daemon shows ---------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        return {"robot_id": self.cfg.robot_id, "broker": self.cfg.broker, "connected": self.connected,
                "last_contact": self.last_contact, "broker_lost": self.lost, "assignment": self.assignment,
                "loss": self.loss or self.last_loss, "policy": self.cfg.on_broker_loss,
                "lease_s": self.cfg.lease_s, "instance": self.seat.instance, "duplicate": self.seat.duplicate,
                "takes_jobs": self.seat.duplicate is None and self.cfg.role == "operator",
                "last_error": self.last_error, **self.stats}

    # ---- the tasks -----------------------------------------------------------------------------
    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._guard(), name="fleet-guard")
            tg.create_task(self._connection(), name="fleet-mqtt")

    def _scale(self) -> float:
        """Robot seconds per real second: the daemon's loop may run on a sped-up virtual clock."""
        speed = getattr(asyncio.get_running_loop(), "speed", None)
        return float(speed) if isinstance(speed, int | float) and speed > 0 else 1.0

    def _contact(self) -> None:
        self.last_contact = self.sup.now()

    async def _connection(self) -> None:
        scale = self._scale()
        rid = self.cfg.robot_id
        will = aiomqtt.Will(self.topics.state(rid), offline_state(rid, self.seat.instance), qos=1, retain=True)
        # the login is the session on a broker that ties them (use_username_as_clientid): the same id here
        identifier = self.cfg.username or f"idrive-{rid}"
        while True:
            try:
                self.paho.last = None
                async with aiomqtt.Client(
                        self.host, self.tcp_port, username=self.cfg.username, password=self.cfg.password(),
                        logger=self.paho.logger,
                        identifier=identifier, protocol=aiomqtt.ProtocolVersion.V5,
                        socket_options=NODELAY, will=will, properties=connect_properties(),
                        keepalive=self.cfg.keepalive_s, timeout=self.cfg.timeout_s * scale,
                        tls_context=self.cfg.tls_context(), max_queued_incoming_messages=1000) as client:
                    # retain-as-published: a command sent retained keeps its flag, so it is known and not run
                    await client.subscribe(self.topics.cmd(rid),
                                           options=SubscribeOptions(qos=1, retainAsPublished=True))
                    await client.subscribe(self.topics.estop, qos=1)
                    self.seat.joined()
                    await client.subscribe(self.topics.state(rid), qos=1)
                    self._joined()
                    async with asyncio.TaskGroup() as tg:
                        tg.create_task(self._reader(client))
                        tg.create_task(self._writer(client))
            except* aiomqtt.MqttError as eg:
                self._broker_lost(explain(self.paho.why(str(eg.exceptions[0])), self.cfg))
            except* OSError as eg:
                self._broker_lost(explain(self.paho.why(str(eg.exceptions[0])), self.cfg))
            except* Exception as eg:  # a bug of ours must not take the daemon down: said, and tried again
                log.error("fleet_client_failed", error=f"{type(eg.exceptions[0]).__name__}: {eg.exceptions[0]}"[:300])
                self._broker_lost("client error")
            await asyncio.sleep(self.seat.retry_s(self.cfg.reconnect_s) * scale)

    def _joined(self) -> None:
        self._contact()
        self.connected = True
        if self.loss is not None:
            self.last_loss = {**self.loss, "rejoined_t": self.sup.now()}
            self.events.append({"kind": "rejoined", "detail": self.loss.get("action") or "no action needed"})
            self.loss = None
        log.info("fleet_joined", broker=self.cfg.broker, robot=self.cfg.robot_id)

    def _broker_lost(self, why: str) -> None:
        if why != self.last_error and not self.connected:  # a broker that never answers: said once, not each try
            log.warning("fleet_connect_failed", why=why, broker=self.cfg.broker)
        self.last_error = why
        if self.connected:
            self.lost += 1
            self.loss = {"detected_t": self.sup.now(), "last_contact": self.last_contact, "why": why,
                         "phase": self.snap.get("phase"), "state": self.snap.get("state"), "action": None,
                         "action_t": None}
            log.warning("fleet_broker_lost", why=why, policy=self.cfg.on_broker_loss)
        self.connected = False

    async def _guard(self) -> None:
        """Always on, connected or not: the state read, the assignment followed, the policy applied."""
        while True:
            try:
                self.snap = await self.port.call(snapshot, self.sup)
                if self.policy_paused and self.snap["state"] != State.PAUSED:
                    self.policy_paused = False  # resumed (or stopped) since: no longer the policy's pause
                self._track(self.snap)
                if self.connected:
                    self.session.last_seen = self.sup.now()  # the fleet holds its lease while the broker answers
                elif self.loss is not None:
                    await self._policy(self.snap)
                self._wake.set()
            except Exception as exc:  # said, and the next look tried: the daemon goes on
                log.error("fleet_guard_failed", error=f"{type(exc).__name__}: {exc}"[:300])
            await asyncio.sleep(POLL_S)

    async def _policy(self, snap: dict[str, Any]) -> None:
        loss = self.loss
        assert loss is not None
        if loss["action"] is not None:
            return
        if snap["state"] != State.RUNNING:
            return  # not driving: nothing to stop (a later start is a local operator's own)
        last = loss["last_contact"] if loss["last_contact"] is not None else loss["detected_t"]
        now = self.sup.now()
        over = now - last >= self.cfg.lease_s
        policy = self.cfg.on_broker_loss
        if policy == "finish_stroke" and not over:
            if loss.get("stroke") is None:
                loss["stroke"] = stroke_of(snap["phase"]) or "none"
            if loss["stroke"] != "none" and stroke_of(snap["phase"]) == loss["stroke"]:
                self.session.last_seen = now  # the stroke goes on, within the lease
                return
        why = "lease over" if over else {"finish_stroke": "stroke finished", "pause": "at once",
                                         "estop": "at once"}[policy]
        reason = f"fleet broker lost ({why})"
        if policy == "estop":
            await self.port.call(estop_now, self.sup, reason)
        else:
            await self.port.call(pause_now, self.sup, reason)
            self.policy_paused = True
        loss.update(action="estop" if policy == "estop" else "pause", action_t=now, action_phase=snap["phase"],
                    after_contact_s=round(now - last, 3), why_now=why)
        log.warning("fleet_policy", action=loss["action"], why=why, after_contact_s=loss["after_contact_s"])
        self.events.append({"kind": "policy", "detail": f"{loss['action']}: {why}, "
                                                        f"{loss['after_contact_s']} s after the broker's last answer"})

    def _track(self, snap: dict[str, Any]) -> None:
        """Tell the coordinator when its assignment ends, and how."""
        if self.assignment is None:
            return
        state = snap["state"]
        if state in (State.RUNNING, State.PAUSED):
            self._ran = True
            self._last_step = max(self._last_step, snap["step"])
            return
        if not self._ran:
            return
        if state == State.IDLE:
            outcome = "done" if self._last_step >= self._assign_steps - 1 else "aborted"
        else:
            outcome = state.lower()
        self.events.append({"kind": "mission_end", "assignment": self.assignment, "outcome": outcome,
                            "x_m": snap["x_m"], "y_m": snap["y_m"], "energy_wh": snap["energy_wh"]})
        self.assignment = None

    def state_msg(self) -> RobotState:
        s = self.snap
        self.seq += 1
        return RobotState.model_validate(finite({
            "robot": self.cfg.robot_id, "online": True, "seq": self.seq, "assignment": self.assignment,
            "broker_lost": self.lost, "policy": "pause" if self.policy_paused else None,
            "instance": self.seat.instance, "duplicate": self.seat.state_note(),
            **{k: s.get(k) for k in ("t", "state", "phase", "step", "cycle", "strokes", "mission", "x_m", "y_m",
                                     "heading_deg", "energy_wh")}, "reasons": s.get("reasons", [])}))

    async def _writer(self, client: aiomqtt.Client) -> None:
        last_key: tuple[Any, ...] | None = None
        last_pub = -1e18
        while True:
            await self._wake.wait()
            self._wake.clear()
            s = self.snap
            if not s:
                continue
            key = (s["state"], s["step"], s["phase"], self.assignment, self.seat.duplicate is None)
            now = self.sup.now()
            if key != last_key or now - last_pub >= self.cfg.status_period_s:
                await client.publish(self.topics.state(self.cfg.robot_id), dumps(_clean(self.state_msg())), qos=1,
                                     retain=True)
                self.seat.sent_state()
                self._contact()
                self.stats["published"] += 1
                last_key, last_pub = key, now
            while self.events:
                ev = self.events.popleft()
                await client.publish(self.topics.event(self.cfg.robot_id),
                                     dumps({"robot": self.cfg.robot_id, "t": self.sup.now(), **ev}), qos=1)
                self._contact()

    async def _reader(self, client: aiomqtt.Client) -> None:
        rid = self.cfg.robot_id
        estop_topic, cmd_topic, state_topic = self.topics.estop, self.topics.cmd(rid), self.topics.state(rid)
        async for msg in client.messages:
            self._contact()
            payload = msg.payload if isinstance(msg.payload, bytes | bytearray) else str(msg.payload).encode()
            topic = msg.topic.value
            if topic == estop_topic:
                reason, seq = decode_estop(payload)
                if msg.retain:
                    reason = f"{reason} (retained on the broker)"[:300]
                mono = await self.port.call(estop_now, self.sup, reason)
                self.stats["estops"] += 1
                self.events.append({"kind": "estop_ack", "seq": seq, "mono": mono, "detail": reason})
                self._wake.set()
            elif topic == cmd_topic:
                if msg.retain:
                    self._retained(payload)
                    continue
                reply = await self._command(payload)
                if reply is not None:
                    await client.publish(self.topics.reply(rid), dumps(reply), qos=1)
            elif topic == state_topic:
                self._own_state(payload, bool(msg.retain))

    def _retained(self, payload: bytes) -> None:
        if not payload:
            return  # the broker's retained command being cleared (an empty retained message)
        self.stats["retained_ignored"] += 1
        try:
            method: Any = decode_command(payload)["method"]
        except FleetMessageError:
            method = None
        log.warning("fleet_retained_command_ignored", method=method, bytes=len(payload),
                    why="a retained command would run again on every reconnect: send commands without retain")

    def _own_state(self, payload: bytes, retained: bool) -> None:
        try:
            st = decode_state(payload)
        except FleetMessageError:
            return  # not one of ours: the ACL lets only this robot (and the coordinator) write here
        if self.seat.on_own_state(st, retained):
            self._wake.set()  # the state says so at once: the coordinator leaves this robot out

    async def _command(self, payload: bytes) -> dict[str, Any] | None:
        self.stats["commands"] += 1
        try:
            req = decode_command(payload)
        except FleetMessageError as exc:
            self.stats["bad_messages"] += 1
            log.warning("fleet_bad_command", error=str(exc))
            return {"jsonrpc": "2.0", "id": None, "error": {"code": -32600, "message": f"Invalid Request: {exc}"}}
        refused = self.seat.refuses(req["method"])
        if refused is not None:
            self.stats["refused"] += 1
            return {"jsonrpc": "2.0", "id": req["id"], "error": {"code": int(AppError.REFUSED), "message": refused}}
        reply = await self.server.dispatcher.handle_obj(req, self.session)
        if reply is not None and "error" in reply:
            self.stats["refused"] += 1
        elif req["method"] == "mission.start":
            self.assignment = str(req["id"])
            steps = req["params"].get("steps")
            self._assign_steps = len(steps) if isinstance(steps, list) else 1
            self._ran, self._last_step = False, -1
        return reply


def _clean(msg: RobotState) -> dict[str, Any]:
    out = msg.model_dump(mode="json")
    with contextlib.suppress(KeyError):
        if not out["reasons"]:
            del out["reasons"]
    return out
