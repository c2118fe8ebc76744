"""What the robots' states tell the coordinator of the robots themselves: online, back, restarted, twice.

A mix-in of ``Coordinator`` (``idrive.fleet.coordinator``), apart so that the rules for a robot's
comings and goings read in one place: a last will starts a grace (``offline_grace_s``) in which the
robot keeps its job and rows; back within it, its fresh state decides (still on its job: go on;
restarted or on another mission: out); after it, its rows are handed on. Two daemons under one robot
id are named (the robot's own ``duplicate``, or instances taking turns on its topic) and left out.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any

import aiomqtt

from idrive.fleet.ledger import Job, Robot
from idrive.fleet.plan import CoordinatorSettings
from idrive.wire.fleet import FleetMessageError, RobotState


class Presence:
    # the coordinator's, used here
    s: CoordinatorSettings
    robots: dict[str, Robot]
    stats: dict[str, int]
    client: aiomqtt.Client | None
    first_seen: float | None
    clock: Callable[[], float]
    _dirty: asyncio.Event

    def note(self, what: str, **kw: Any) -> None:
        raise NotImplementedError

    def _lose(self, r: Robot, why: str, job: Job | None = None) -> None:
        raise NotImplementedError

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        raise NotImplementedError

    async def _quiet_send(self, rid: str, method: str) -> None:
        raise NotImplementedError

    def on_state(self, rid: str, st: RobotState) -> None:
        if st.robot != rid:
            raise FleetMessageError(f"state.robot: {st.robot!r} on the topic of {rid!r}")
        r = self.robots.get(rid)
        if r is None:
            if not st.online:
                return  # a retained will of a robot we never saw
            r = self.robots[rid] = Robot(rid, st)
            self.first_seen = self.first_seen or self.clock()
            self.note("robot_seen", robot=rid, state=st.state)
        prev, prev_online = r.state, r.online
        if st.online and st.x_m is None and prev.x_m is not None:
            st = st.model_copy(update={"x_m": prev.x_m, "y_m": prev.y_m})
        if st.online:
            r.state = st
        r.online = st.online
        if prev_online and not st.online:
            self.stats["offline"] += 1
            self.note("robot_offline", robot=rid, row=r.row, job=r.job.kind if r.job else None,
                      grace_s=self.s.offline_grace_s if r.out is None else None)
            if r.out is None:  # its job and rows wait for its fresh state (a will is also what a flap leaves)
                r.offline_since = self.clock()
                if self.s.offline_grace_s <= 0:
                    self._expire()
            return
        if not st.online:
            return
        if st.instance is not None:
            self._instance(r, st.instance)
        if not prev_online and not self._back(r, prev, st):
            return
        if st.duplicate is not None:
            self._duplicate(r, st.duplicate)
        elif st.state in ("FAULT", "ESTOP") and r.out is None and r.placed:
            self.note("robot_stopped", robot=rid, state=st.state, reasons=st.reasons[:3])
            self._lose(r, st.state)
        elif st.state == "PAUSED" and r.job is not None and st.assignment == r.job.id \
                and st.policy == "pause" and self.client is not None and r.resumed != (r.job.id, st.broker_lost):
            # it paused on its own when the broker went away (its local policy): the broker is back
            r.resumed = (r.job.id, st.broker_lost)
            self._spawn(self._quiet_send(rid, "mission.resume"))

    def _back(self, r: Robot, prev: RobotState, st: RobotState) -> bool:
        """A robot online again after its last will: True when its work goes on as it was."""
        since, r.offline_since = r.offline_since, None
        if since is None:  # gone longer than the grace (or out before it went): its rows are others' now
            self.note("robot_back", robot=r.id, state=st.state, resumed=False, why=r.out)
            if r.out is None and r.placed:
                r.out = "came back after its rows were handed on: needs an operator"
            if st.state in ("RUNNING", "PAUSED") and self.client is not None and r.placed:
                self._spawn(self._quiet_send(r.id, "mission.abort"))
            return False
        away = round(self.clock() - since, 3)
        why = None
        if prev.instance is not None and st.instance is not None and st.instance != prev.instance:
            why = f"restarted while offline ({prev.instance} -> {st.instance}): its job is gone"
        elif r.job is not None and st.assignment not in (r.job.id, None):
            why = f"back on another mission ({st.assignment}) than its job {r.job.id}"
        if why is not None:
            self.note("robot_back", robot=r.id, state=st.state, resumed=False, offline_s=away, why=why)
            self._lose(r, why)
            return False
        # still on its job (or done with it: its mission_end follows its state): the bookkeeping goes on
        self.note("robot_back", robot=r.id, state=st.state, resumed=True, offline_s=away,
                  job=r.job.id if r.job else None)
        self._dirty.set()
        return True

    def _expire(self) -> None:
        """Robots offline for longer than the grace: out, their rows handed on."""
        now = self.clock()
        for r in self.robots.values():
            if r.offline_since is not None and now - r.offline_since >= self.s.offline_grace_s:
                self.note("robot_lost", robot=r.id, offline_s=round(now - r.offline_since, 3))
                r.offline_since = None
                self._lose(r, "offline (last will)")

    def _instance(self, r: Robot, inst: str) -> None:
        """Two daemons under one robot id: their instances take turns on its topic (a restart never goes back)."""
        if r.instances and r.instances[-1] == inst:
            return
        if inst in r.instances:
            others = [i for i in r.instances if i != inst]
            self._duplicate(r, f"instances {inst} and {others[-1]} take turns on its state topic")
        r.instances = [*(i for i in r.instances if i != inst), inst][-4:]

    def _duplicate(self, r: Robot, detail: str) -> None:
        why = f"duplicate robot id: {detail}"[:300]
        if r.out is not None and r.out.startswith("duplicate robot id"):
            return
        self.note("robot_duplicate", robot=r.id, detail=detail[:300])
        if r.out is None:
            self._lose(r, why)
        else:
            r.out = why
