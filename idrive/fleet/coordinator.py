"""``idrive fleet run FIELD.toml``: shares a field's rows among the robots online, over MQTT.

The coordinator is not in the safety path: it sends missions, each robot's own failsafes stay in
charge, and a robot that loses the coordinator finishes the job it has and waits. What it does:

- splits the rows into one contiguous block per robot online (``plan.split_rows``), each robot
  serpentining through its own block;
- gives one job at a time (a row, or a headland into the next row), so that a headland turn is only
  started once its cells are held (``plan`` module: no two turns in one cell, no turn over a robot
  standing at that edge) and a row only when no other robot is on a row within ``min_distance_m``;
- when a robot goes offline (its last will) or faults, hands its rows to the others: the row it was
  interrupted in goes on from where its last pose (the prism track) says it stopped, the part
  already worked driven over with the tool raised. A last will alone is not enough to hand on a
  robot's work: a connection that drops and comes back (a flaky link, a client that took the
  robot's broker session) publishes one too. The robot keeps its job and rows for
  ``offline_grace_s``; back within it, its fresh state says whether it is still on its job (then the
  bookkeeping goes on) or was restarted (then it is out). Only a robot back after its rows were
  handed on, still driving, is told to abort: its work is someone else's by then;
- leaves out a robot whose id two daemons answer to (its state says so, or two instances alternate
  on its topic), naming both;
- clears any retained message on a robot's command topic (an empty retained publish): a robot never
  runs one, and the broker would keep it for every reconnect;
- keeps a ledger of what was worked (along-row spans from the robots' poses at each job's start and
  end), and shows it as JSON-RPC ``status`` on a unix socket and, retained, on MQTT.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
from collections.abc import Callable
from typing import Any

import aiomqtt
import structlog
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.subscribeoptions import SubscribeOptions

from idrive.config.fleet import parse_broker
from idrive.fleet.ledger import TOL_M, Job, Robot, RowBook
from idrive.fleet.plan import (
    FAR,
    NEAR,
    CoordinatorSettings,
    FieldPlan,
    cells_for,
    overlap,
    row_parts,
    split_rows,
    swept,
)
from idrive.fleet.presence import Presence
from idrive.wire.fleet import (
    MAX_PACKET,
    MAX_PAYLOAD,
    NODELAY,
    FleetMessageError,
    Topics,
    decode_event,
    decode_state,
    dumps,
)

log = structlog.get_logger("idrive.fleet.coordinator")
HEADING_TOL_DEG = 45.0


class Coordinator(Presence):
    def __init__(self, plan: FieldPlan, settings: CoordinatorSettings, password: str | None = None,
                 expected: int | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.plan = plan
        self.clock = clock
        self.s = settings
        self.password = password
        self.expected = expected  # robots to wait for before the first split (None: robots_wait_s)
        self.topics = Topics(settings.topic_prefix)
        self.robots: dict[str, Robot] = {}
        self.rows = {i: RowBook() for i in range(plan.rows)}
        self.held: dict[int, dict[int, str]] = {NEAR: {}, FAR: {}}  # edge -> cell -> robot
        self.ids = itertools.count(1)
        self.client: aiomqtt.Client | None = None
        self.connected = False
        self.started = self.clock()
        self.first_seen: float | None = None
        self.split_done = False
        self.log: list[dict[str, Any]] = []  # what happened, for the summary and the tests
        self.stats = {"conflicts_avoided": 0, "reassignments": 0, "jobs": 0, "refused": 0, "offline": 0}
        self.finished = asyncio.Event()
        self.t_done: float | None = None
        self._dirty = asyncio.Event()
        self._tasks: set[asyncio.Task[None]] = set()
        # jobs' durations on the robots' clocks: (seconds) per kind; rows with whether they were whole
        self.durations: dict[str, list[Any]] = {"row": [], "headland": [], "row_whole": []}

    # ---- status ------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        length = self.plan.length_m
        done = [i for i, b in self.rows.items() if b.done(length)]
        elapsed = (self.t_done or self.clock()) - self.started
        field_s = self.field_time_s()
        worked = sum(hi - lo for b in self.rows.values() for _, lo, hi in b.spans)
        return {
            "field": self.plan.name, "rows": self.plan.rows, "rows_done": len(done), "finished": self.finished.is_set(),
            "worked_m": round(worked, 3), "wall_s": round(elapsed, 2), "field_time_s": field_s,
            "m_per_h": round(worked / field_s * 3600, 2) if field_s else None,
            "energy_wh": round(sum(b.energy_wh for b in self.rows.values()), 3),
            "energy_per_row_wh": {i: round(b.energy_wh, 3) for i, b in self.rows.items()},
            "robots": {r.id: {"online": r.online, "state": r.state.state, "row": r.row, "end": r.end,
                              "job": r.job.kind + f" {r.job.row}" if r.job else None, "block": r.block,
                              "rows_done": r.rows_done, "waiting": r.waiting, "out": r.out,
                              "instance": r.state.instance, "offline_since": r.offline_since}
                       for r in self.robots.values()},
            "spans": {i: [[rid, round(lo, 3), round(hi, 3)] for rid, lo, hi in b.spans] for i, b in self.rows.items()},
            "overlap_m": {i: round(overlap([(lo, hi) for _, lo, hi in b.spans]), 3) for i, b in self.rows.items()},
            **self.stats, "connected": self.connected,
        }

    def field_time_s(self) -> float | None:
        """The longest robot's time from its first job to its last job's end, on its own clock."""
        spans = [r.t_last - r.t_first for r in self.robots.values() if r.t_first is not None and r.t_last is not None]
        return round(max(spans), 2) if spans else None

    def note(self, what: str, **kw: Any) -> None:
        entry = {"wall": round(self.clock() - self.started, 3), "what": what, **kw}
        self.log.append(entry)
        log.info("fleet_" + what, **kw)

    # ---- MQTT ----------------------------------------------------------------------------------
    async def run(self) -> None:
        host, port, _ = parse_broker(self.s.broker)
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._planner())
            while not self.finished.is_set():
                try:
                    props = Properties(PacketTypes.CONNECT)
                    props.MaximumPacketSize = MAX_PACKET
                    async with aiomqtt.Client(host, port, username=self.s.username, password=self.password,
                                              identifier=self.s.username or "idrive-coordinator",
                                              socket_options=NODELAY, protocol=aiomqtt.ProtocolVersion.V5,
                                              tls_context=self.s.tls_context(),
                                              properties=props, keepalive=10, timeout=10) as client:
                        self.client = client
                        await client.subscribe(self.topics.all_robots("state"), qos=1)
                        await client.subscribe(self.topics.all_robots("event"), qos=1)
                        await client.subscribe(self.topics.all_robots("reply"), qos=1)
                        # retained ones keep their flag; our own commands are not sent back to us
                        flagged = SubscribeOptions(qos=1, noLocal=True, retainAsPublished=True)
                        await client.subscribe(self.topics.all_robots("cmd"), options=flagged)
                        await client.subscribe(self.topics.estop, options=flagged)
                        self.connected = True
                        self.note("connected")
                        self._dirty.set()
                        await self._read(client)
                except aiomqtt.MqttError as exc:
                    if self.connected:
                        self.note("broker_lost", why=str(exc)[:200])
                finally:
                    self.connected = False
                    self.client = None
                if not self.finished.is_set():
                    await asyncio.sleep(0.5)
            raise asyncio.CancelledError  # the planner ends with us

    async def _read(self, client: aiomqtt.Client) -> None:
        async for msg in client.messages:
            payload = msg.payload if isinstance(msg.payload, bytes | bytearray) else str(msg.payload).encode()
            if msg.topic.value == self.topics.estop:
                if msg.retain and payload:  # left there on purpose or not: every robot obeys it on each connect
                    self.note("retained_estop", bytes=len(payload), detail="every robot stops on each connect "
                              "while it stays: clear it on the broker (an empty retained message)")
                continue
            who = self.topics.robot_of(msg.topic.value)
            if who is None:
                continue
            rid, kind = who
            try:
                if kind == "cmd":
                    if msg.retain and payload:
                        self._spawn(self._clear_retained(msg.topic.value, rid[:64], len(payload)))
                elif kind == "state":
                    self.on_state(rid, decode_state(payload))
                elif kind == "event":
                    self.on_event(rid, decode_event(payload).model_dump())
                elif kind == "reply":
                    self.on_reply(rid, payload)
            except FleetMessageError as exc:
                self.note("bad_message", robot=rid[:64], error=str(exc)[:300])
            self._dirty.set()
            if self.finished.is_set():
                with contextlib.suppress(aiomqtt.MqttError):
                    await client.publish(self.topics.coordinator, self.status_payload(), qos=1, retain=True)
                return

    async def _clear_retained(self, topic: str, rid: str, size: int) -> None:
        with contextlib.suppress(aiomqtt.MqttError):
            if self.client is not None:
                await self.client.publish(topic, b"", qos=1, retain=True)
                self.note("retained_cleared", robot=rid, bytes=size)

    def status_payload(self) -> bytes:
        """The status, within the broker's message size limit (a big field's spans left out, said so)."""
        out = dumps(self.status())
        if len(out) <= MAX_PAYLOAD:
            return out
        st = {k: v for k, v in self.status().items() if k not in ("spans", "overlap_m", "energy_per_row_wh")}
        return dumps({**st, "trimmed": "spans, overlap_m and energy_per_row_wh: see the status socket"})

    async def send(self, rid: str, req: dict[str, Any]) -> None:
        if self.client is None:
            raise aiomqtt.MqttError("not connected")
        await self.client.publish(self.topics.cmd(rid), dumps(req), qos=1)

    # ---- what the robots say -------------------------------------------------------------------
    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _quiet_send(self, rid: str, method: str) -> None:
        with contextlib.suppress(aiomqtt.MqttError):
            await self.send(rid, {"jsonrpc": "2.0", "id": f"c{next(self.ids)}", "method": method, "params": {}})
            self.note("sent", robot=rid, method=method)

    def on_reply(self, rid: str, payload: bytes) -> None:
        import json

        try:
            reply = json.loads(payload)
        except ValueError:
            raise FleetMessageError("reply: not JSON") from None
        r = self.robots.get(rid)
        if not isinstance(reply, dict) or r is None:
            return
        if "error" in reply and r.job is not None and reply.get("id") == r.job.id:
            self.stats["refused"] += 1
            err = reply["error"]
            self.note("job_refused", robot=rid, job=r.job.id, error=str(err.get("message", err))[:300])
            self._release(r)
            self.rows[r.job.row].claimed = None
            r.job = None
            r.out = f"refused a job: {str(err.get('message', err))[:200]}"

    def on_event(self, rid: str, ev: dict[str, Any]) -> None:
        r = self.robots.get(rid)
        if r is None:
            return
        if ev["kind"] == "mission_end" and r.job is not None and ev["assignment"] == r.job.id:
            self._job_end(r, r.job, ev)
        elif ev["kind"] in ("policy", "rejoined"):
            self.note(ev["kind"], robot=rid, detail=ev.get("detail"))

    def _job_end(self, r: Robot, job: Job, ev: dict[str, Any]) -> None:
        r.job = None
        r.t_last = ev.get("t")
        if ev["outcome"] != "done":
            self.note("job_failed", robot=r.id, job=job.id, outcome=ev["outcome"])
            self._lose(r, f"job {job.kind} ended {ev['outcome']}", job)
            return
        took = ev["t"] - job.rt_start if ev.get("t") is not None and job.rt_start is not None else None
        if job.kind == "headland":
            if took is not None:
                self.durations["headland"].append(took)
            self._release(r)
            r.row, r.facing_in, r.travel = job.row, True, -job.travel
            self.note("headland_end", robot=r.id, row=job.row, edge=job.end, cells=sorted(job.cells))
        else:
            span = self._book(r, job, ev.get("x_m"), ev.get("y_m"), ev.get("energy_wh"))
            if took is not None:
                self.durations["row"].append(took)
                self.durations["row_whole"].append((took, span is not None and span[1] - span[0] >
                                                    self.plan.length_m - 0.1 and job.tool is None))
            r.row, r.end, r.facing_in, r.travel = job.row, job.end, False, job.travel
        self._dirty.set()

    def _book(self, r: Robot, job: Job, x: float | None, y: float | None, energy: float | None
              ) -> tuple[float, float] | None:
        """A row job's worked span, from the poses at its start and where it ended (tool lowered only)."""
        book = self.rows[job.row]
        if job.started_pose is None or x is None or y is None:
            return None
        a0 = self.plan.locate(*job.started_pose)[1]
        a1 = self.plan.locate(x, y)[1]
        lo, hi = sorted((min(max(a0, 0.0), self.plan.length_m), min(max(a1, 0.0), self.plan.length_m)))
        if job.tool != "raised" and hi > lo:
            book.spans.append((r.id, lo, hi))
            if energy is not None and job.energy0 is not None:
                book.energy_wh += energy - job.energy0
        if book.done(self.plan.length_m) and book.claimed is not None:
            r.rows_done += 1
            book.claimed = None
            book.orphan = False
        elif book.claimed == r.id and not r.queue:
            book.claimed = None
        self.note("row_end", robot=r.id, row=job.row, span=[round(lo, 3), round(hi, 3)], tool=job.tool or "lowered")
        return lo, hi

    def _lose(self, r: Robot, why: str, job: Job | None = None) -> None:
        """A robot out of the work: its interrupted row booked to where it stopped, its rows handed on."""
        job = job or r.job
        r.out = why
        r.waiting = None
        if job is not None and job.kind == "row" and r.state.x_m is not None and r.state.y_m is not None:
            self._book(r, job, r.state.x_m, r.state.y_m, r.state.energy_wh)
        r.job = None
        r.queue.clear()
        self._release(r)
        for i, b in self.rows.items():
            if not b.done(self.plan.length_m) and (b.claimed == r.id or i in r.block):
                b.claimed = None
                b.orphan = True
                self.stats["reassignments"] += 1
                self.note("row_handed_on", row=i, robot=r.id, worked=[[lo, hi] for _, lo, hi in b.spans])
        r.block = []
        self._dirty.set()

    def _release(self, r: Robot) -> None:
        for cells in self.held.values():
            for c in [c for c, who in cells.items() if who == r.id]:
                del cells[c]

    # ---- planning --------------------------------------------------------------------------------
    async def _planner(self) -> None:
        while True:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._dirty.wait(), 0.5)
            self._dirty.clear()
            if self.connected and self.client is not None:
                for req in self.plan_step():
                    rid, msg = req
                    try:
                        await self.send(rid, msg)
                    except aiomqtt.MqttError:
                        break
            if all(b.done(self.plan.length_m) for b in self.rows.values()) and not self.finished.is_set():
                self.t_done = self.clock()
                self.note("field_done", **{k: self.stats[k] for k in ("conflicts_avoided", "reassignments")})
                self.finished.set()
                if self.client is not None:
                    with contextlib.suppress(aiomqtt.MqttError):
                        await self.client.publish(self.topics.coordinator, self.status_payload(), qos=1, retain=True)
                return

    def _ready_to_split(self) -> bool:
        online = [r for r in self.robots.values() if r.online and r.state.x_m is not None]
        if self.expected is not None:
            return len(online) >= self.expected
        return bool(online) and self.first_seen is not None and \
            self.clock() - self.first_seen >= self.s.robots_wait_s

    def _place(self, r: Robot) -> None:
        st = r.state
        assert st.x_m is not None and st.y_m is not None
        row_f, along = self.plan.locate(st.x_m, st.y_m)
        r.row = round(row_f)
        r.end = NEAR if along < self.plan.length_m / 2 else FAR
        d = ((st.heading_deg or 0.0) - self.plan.heading_deg + 180.0) % 360.0 - 180.0
        r.travel = 1 if abs(d) < 90 else -1
        r.facing_in = (r.travel > 0) == (r.end == NEAR)
        r.placed = True

    def plan_step(self) -> list[tuple[str, dict[str, Any]]]:
        """The jobs to send now (pure on the coordinator's picture and its clock; called whenever it changes)."""
        self._expire()
        if not self.split_done:
            if not self._ready_to_split():
                return []
            free = [r for r in self.robots.values() if r.online and r.out is None and r.state.x_m is not None]
            for r in free:
                self._place(r)
            blocks = split_rows(self.plan.rows, {r.id: r.row for r in free})
            for r in free:
                r.block = blocks[r.id]
            self.split_done = True
            self.note("split", blocks={r.id: r.block for r in free})
        out = []
        for r in sorted(self.robots.values(), key=lambda r: r.id):
            if not r.online or r.out is not None or r.job is not None or not r.placed:
                continue
            if r.state.state != "IDLE":
                continue
            job = self._next_job(r)
            if job is None:
                continue
            self._issue(r, job)
            out.append((r.id, {"jsonrpc": "2.0", "id": job.id, "method": "mission.start", "params": job.mission}))
        return out

    def _todo(self, r: Robot) -> int | None:
        length = self.plan.length_m
        held = [i for i, b in self.rows.items() if b.claimed == r.id and not b.done(length)]
        if held:
            return held[0]
        mine = [i for i in r.block if not self.rows[i].done(length) and self.rows[i].claimed in (None, r.id)]
        pool = mine or [i for i, b in self.rows.items() if b.orphan and b.claimed is None and not b.done(length)]
        if not pool:
            return None
        return min(pool, key=lambda i: (abs(i - r.row), i))

    def _standing(self, edge: int, exclude: str) -> set[int]:
        return {o.row for o in self.robots.values() if o.id != exclude and o.placed and o.job is None
                and o.end == edge and (o.online or o.offline_since is not None)}

    def _too_close(self, r: Robot, row: int) -> str | None:
        for o in self.robots.values():  # one offline within its grace still holds its row
            if o.id == r.id or not o.placed or not (o.online or o.offline_since is not None):
                continue
            if o.job is not None and o.job.kind == "row" and \
                    abs(o.job.row - row) * self.plan.spacing_m < self.s.min_distance_m - 1e-9:
                return f"{o.id} is on row {o.job.row}"
        return None

    def _wait(self, r: Robot, why: str) -> None:
        if r.waiting != why:
            if r.waiting is None:
                self.stats["conflicts_avoided"] += 1
            r.waiting = why
            self.note("wait", robot=r.id, why=why)

    def _next_job(self, r: Robot) -> Job | None:
        if r.queue:
            spec = r.queue[0]
            why = self._too_close(r, spec["row"])
            if why:
                self._wait(r, why)
                return None
            r.queue.pop(0)
            return self._row_job(r, **spec)
        target = self._todo(r)
        if target is None:
            return None
        book = self.rows[target]
        if not (r.facing_in and r.row == target):
            if r.facing_in:  # facing into another row: drive none; it has no way there but through a row
                return None
            cells = cells_for(r.row, target, self.s.margin_rows)
            held = self.held[r.end]
            clash = sorted(c for c in cells if held.get(c) not in (None, r.id))
            standing = swept(r.row, target) & self._standing(r.end, r.id)
            if clash or standing:
                who = {held[c] for c in clash} | {o.id for o in self.robots.values() if o.row in standing}
                self._wait(r, f"headland cells {clash or sorted(standing)} at the {'far' if r.end else 'near'} "
                              f"edge: {', '.join(sorted(who))}")
                return None
            book.claimed = r.id
            for c in cells:
                held[c] = r.id
            jid = f"{r.id}-{next(self.ids)}"
            mission = self.plan.headland_mission(jid, r.row, r.travel, target)
            return Job(jid, r.id, "headland", target, r.travel, mission, r.end, cells)
        why = self._too_close(r, target)
        if why:
            self._wait(r, why)
            return None
        book.claimed = r.id
        # where the row stands: worked spans by others are driven over with the tool raised
        worked = sorted((lo, hi) for _, lo, hi in book.spans)
        travel = 1 if r.end == NEAR else -1
        parts = row_parts(worked, self.plan.length_m, travel, TOL_M)
        first, rest = parts[0], parts[1:]
        # each part from where the one before stops: the mission's row is the stretch the robot drives
        r.queue = [{"row": target, "travel": travel, "to_along": to, "tool": tool, "from_along": before[0]}
                   for (to, tool), before in zip(rest, parts, strict=False)]
        return self._row_job(r, target, travel, first[0], first[1])

    def _row_job(self, r: Robot, row: int, travel: int, to_along: float, tool: str | None,
                 from_along: float | None = None) -> Job:
        jid = f"{r.id}-{next(self.ids)}"
        mission = self.plan.row_mission(jid, row, travel, to_along, tool, from_along)
        return Job(jid, r.id, "row", row, travel, mission, FAR if travel > 0 else NEAR, to_along=to_along, tool=tool)

    def _issue(self, r: Robot, job: Job) -> None:
        r.job = job
        r.waiting = None
        job.issued = self.clock()
        st = r.state
        job.started_pose = (st.x_m, st.y_m) if st.x_m is not None and st.y_m is not None else None
        job.energy0 = st.energy_wh
        job.rt_start = st.t
        if r.t_first is None:
            r.t_first = st.t
        self.stats["jobs"] += 1
        self.note("job", robot=r.id, id=job.id, job=job.kind, row=job.row, from_row=r.row, edge=job.end, tool=job.tool,
                  to_along=round(job.to_along, 3), cells=sorted(job.cells))
