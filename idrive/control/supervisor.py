"""The supervisor: one root TaskGroup around the backends, the state machine and its executor.

It turns HAL messages into FSM events (slide arrived, actuators reached, heading reached,
timeouts, link down), executes the FSM's commands through the HAL facades, and publishes
everything it concludes on the bus. Any task that dies cancels the group; the ``finally`` path
then stops the slide and holds the actuators, each independently of the others, before the
process exits (principle 5: the safe-stop path does not depend on the failing part).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import Callable
from typing import Any

import structlog

from hal.clock import Clock
from hal.interfaces import DeviceContext, SharedResources
from hal.messages import (
    ActuatorState,
    SlideTelemetry,
    SpikeMode,
    ToolMode,
)
from idrive.bus import Bus
from idrive.config import AppConfig
from idrive.control._state import Event, Phase, State
from idrive.control.commands import (
    Command,
    HoldActuators,
    SetSpike,
    SetTool,
    SlideEstop,
    SlideHalt,
    SlideRelease,
    SlideTo,
)
from idrive.control.cycle import StrokeModes
from idrive.control.devices import Devices, build_devices, spike_mm, start_simulators, tool_mm
from idrive.control.failsafe import RULES, Action, ActuatorInput, Decision, Failsafe, Inputs, Report, SlideInput
from idrive.control.failsafe import Limits as FailsafeLimits
from idrive.control.feed import MachineFeed, limits_for
from idrive.control.fsm import Machine
from idrive.control.intake import Intake
from idrive.control.journal import Journal
from idrive.control.legs import begins_with_row, position_known
from idrive.control.mission import Mission
from idrive.control.pose import PoseEstimator
from idrive.control.power import PowerMonitor
from idrive.control.records import (
    TOPIC_FAULT,
    TOPIC_LEG,
    TOPIC_MISSION,
    TOPIC_POWER_STATUS,
    TOPIC_REJECTED,
    TOPIC_STATUS,
    TOPIC_STROKE,
    TOPIC_TRANSITION,
    FaultRecord,
    MissionRecord,
    RecorderState,
    Rejected,
    StatusRecord,
    StrokeRecord,
)
from idrive.control.sequence import Result
from idrive.control.slide import SlideController
from idrive.control.stops import StopLog
from idrive.control.traction import TractionLimits, TractionMonitor
from idrive.errors import InputError

log = structlog.get_logger("idrive.supervisor")

FAULT_EVENTS = (Event.FAULT, Event.STROKE_TIMEOUT, Event.ACTUATOR_TIMEOUT)
STROKE_PHASES = {Phase.CONTRACTING: "contraction", Phase.EXPANDING: "expansion", Phase.CORRECTING: "correction"}


class MissionFinished(Exception):
    """Raised inside the TaskGroup to end a run on purpose (the documented sentinel recipe)."""


class MissionRefused(InputError):
    """The machine refused to start the run's mission (a row the robot does not stand at the start of):
    the mission, not the program, is at fault, so it is reported as bad input, naming the field."""


POSITION_WAIT_S = 30.0  # a mission that begins with a row waits this long for the robot's first position


class Supervisor(Intake):
    """Runs the robot: devices, the state machine, its executor, the tick and the failsafe."""

    def __init__(self, cfg: AppConfig, bus: Bus | None = None, clock: Clock | None = None) -> None:
        self.cfg = cfg
        self.bus = bus or Bus()
        self._clock = clock
        tr = cfg.traction
        self.fsm = Machine(cfg.robot, limits_for(cfg))
        self.traction = TractionMonitor(TractionLimits(tr.window_m, tr.min_follow, tr.grip_within_m))
        self.ctrl = SlideController(cfg.limits, cfg.robot.stroke_m)
        self.pose = PoseEstimator(cfg.robot, cfg.estimator)
        self.feed = MachineFeed(cfg, self.fsm, self.pose)  # the machine's observations (shared with the replay)
        self.power = PowerMonitor(cfg.power)
        self.devices: Devices | None = None
        self.last_slide: SlideTelemetry | None = None
        self.heading: float | None = None
        self.yaw_rate_dps = 0.0
        self._seen: set[str] = set()
        self._ready = asyncio.Event()
        self._idle = asyncio.Event()
        self._actuator_t0: dict[str, float] = {}
        self._stroke: tuple[float, str, float, float] | None = None
        self._last_status_t = -math.inf
        self.tick_count = 0
        self.tick_late_max = 0.0  # the worst lateness of a tick so far, s (status: control.tick_late_max_ms)
        # the worst lateness in each second of the last ten minutes: [second, late s] (RPC control.timing)
        self.tick_late_by_s: deque[list[float]] = deque(maxlen=600)
        self._source = "fsm"
        self.journal = Journal()  # the run's story, as structlog events (journald and /log)
        self._journal_source = "supervisor"
        self.on_tick: list[Callable[[Supervisor], None]] = []
        # the failsafe table (idrive.control.failsafe) and what it is fed
        self.failsafe = Failsafe(FailsafeLimits.from_config(cfg))
        self.failsafe_log: list[Decision] = []  # every decision, onsets and clears (bounded)
        self.sims: list[Any] = []  # the protocol simulators (fault injection reaches them here)
        self.resources: SharedResources | None = None
        self._last_seen: dict[str, float] = {}
        self._links_down: dict[str, str] = {}
        self._reports: list[Report] = []
        self._last_act: dict[str, ActuatorState] = {}
        self._pose_period = 1.0 / cfg.estimator.publish_hz  # /pose on the bus on this grid (Intake._publish_pose)
        self._pose_due = self._pose_prev_t = -math.inf  # the next grid time; the last IMU sample's
        self._pose_valid: bool | None = None  # validity of the last /pose published
        self._from_failsafe = False
        self._fs_source = ""
        self.recorder_state: RecorderState | None = None  # the last /recorder/state (None: no recorder)
        self._paused_by: str | None = None  # the failsafe cause of the pause in force, if it was one
        self.stops = StopLog()  # why the robot stands: the pause in force and the last stop (status)
        self._cause = ""  # the cause the caller of dispatch named, while its result is applied

    # ---- conveniences --------------------------------------------------------------------------
    @property
    def clock(self) -> Clock:
        assert self._clock is not None
        return self._clock

    @property
    def state(self) -> State:
        return self.fsm.state

    def now(self) -> float:
        return self.clock.now()

    async def wait_ready(self) -> None:
        """Every device has reported at least once: the HAL self-test has passed."""
        await self._ready.wait()

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    # ---- running -------------------------------------------------------------------------------
    async def run(self, mission: Mission | None = None, *, until_done: bool = True,
                  extra_tasks: list[Callable[[Supervisor], Any]] | None = None) -> None:
        """Start the devices, run the mission (if any), and stop safely whatever happens."""
        if self._clock is None:
            self._clock = Clock(wall_epoch=None)
        resources = self.resources = SharedResources()
        ctx = DeviceContext(self.clock, self._publish_device, self.cfg.robot, self.cfg.sim, resources)
        sims, overrides = await start_simulators(self.cfg, ctx)
        self.sims = list(sims)
        self.devices = build_devices(self.cfg, ctx, self.bus, overrides)
        self._listen()
        try:
            for dev in self.devices.all:
                await dev.start()
            async with asyncio.TaskGroup() as tg:
                for sim in sims:
                    tg.create_task(sim.run(), name=f"simulator:{sim.name}")
                for dev in self.devices.all:
                    tg.create_task(dev.run(), name=f"device:{dev.name}")
                for res in resources.runnables():
                    tg.create_task(res.run(), name=f"resource:{type(res).__name__}")
                tg.create_task(self._tick(), name="tick")
                if mission is not None or until_done:
                    tg.create_task(self._run_mission(mission, until_done), name="mission")
                for fn in extra_tasks or []:
                    tg.create_task(fn(self), name=getattr(fn, "__name__", "extra"))
        except* MissionFinished:
            pass
        finally:
            self.safe_stop("supervisor exit")
            for dev in reversed(self.devices.all):
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(dev.close(), 2.0)
            for sim in sims:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(sim.close(), 2.0)
            await resources.aclose()

    async def _run_mission(self, mission: Mission | None, until_done: bool) -> None:
        await self._ready.wait()
        if mission is not None:
            await self._position_known(mission)
            result = self.dispatch(Event.START, mission=mission)
            if result.refused:
                raise MissionRefused(mission.name, [result.refused])
        if until_done:
            await self._idle.wait()
            raise MissionFinished

    async def _position_known(self, mission: Mission) -> None:
        """A mission that begins with a row begins at the row's start, so the machine must know where the
        robot stands: the devices are up before the first prism fix has made a pose of it."""
        if not begins_with_row(mission):
            return
        t0 = self.now()
        while not position_known(self.fsm) and self.now() - t0 < POSITION_WAIT_S:
            await asyncio.sleep(0.05)

    def safe_stop(self, reason: str) -> None:
        """Slide stopped, actuators held; each step on its own so one failure cannot skip the rest."""
        if self.devices is None:
            return
        self.ctrl.cancel()
        with contextlib.suppress(Exception):
            self.devices.slide.stop()
        for act in self.devices.actuators.values():
            with contextlib.suppress(Exception):
                act.stop()

    # ---- the failsafe table ---------------------------------------------------------------------------
    def failsafe_inputs(self, tick_late_s: float = 0.0) -> Inputs:
        s = self.last_slide
        slide = SlideInput(s.motor_amps, s.command, s.encoder_count, s.fault_flags) if s is not None else None
        acts = {n: ActuatorInput(a.current_a, a.overcurrent, a.error_code) for n, a in self._last_act.items()}
        have_power = self.power.soc0 is not None
        rs = self.recorder_state
        sigma: float | None = self.pose.drift_sigma_m
        if sigma == math.inf and self.fsm.mission is None:
            sigma = None  # no fix yet, and nothing to drive: not a condition until a mission runs
        inp = Inputs(dict(self._last_seen), dict(self._links_down), slide, acts,
                     self.power.soc if have_power else None, self.power.volts if have_power else None,
                     tick_late_s, self._reports,
                     recorder_down=(rs.reason or rs.state) if rs is not None and rs.state != "recording" else None,
                     position_sigma_m=sigma)
        self._reports = []
        return inp

    def _evaluate_failsafe(self, tick_late_s: float = 0.0, *, execute: bool = True) -> None:
        decisions = self.failsafe.evaluate(self.now(), self.failsafe_inputs(tick_late_s))
        for d in decisions:
            self._failsafe_decide(d, execute)

    def _failsafe_decide(self, d: Decision, execute: bool = True) -> None:
        self.failsafe_log = [*self.failsafe_log[-999:], d]
        if d.cleared:
            self.journal.fault_cleared(d.cause, d.device, d.reason, d.action.label)
            if execute and d.cause in self.failsafe.resuming():
                self._resume_after(d)
            return
        self.bus.publish(TOPIC_FAULT, FaultRecord(d.t, d.device, d.reason, self.fsm.state.value, dict(d.values),
                                                  d.cause, d.action.label, d.onset_t, d.bound_s))
        self.journal.fault(d.cause, d.device, d.reason, d.action.label, self.fsm.state.value, d.bound_s,
                           onset_t=round(d.onset_t, 6))
        if not execute:
            return
        event = {Action.RETRY: Event.TRACTION_LOST, Action.PAUSE: Event.PAUSE, Action.SAFE_STOP: Event.FAULT,
                 Action.ESTOP: Event.ESTOP}.get(d.action)
        if event is None or (event in (Event.PAUSE, Event.TRACTION_LOST) and self.fsm.state is not State.RUNNING):
            return  # warnings are recorded only; a retry or a pause acts on a running mission only
        extra: dict[str, Any] = {}
        if event is Event.TRACTION_LOST and self.last_slide is not None:
            extra["slide_m"] = self.last_slide.position_m
        self._from_failsafe = True
        try:
            result = self.dispatch(event, source=d.device, reason=d.reason, cause=d.cause, **extra)
        finally:
            self._from_failsafe = False
        if event is Event.PAUSE and result.ok:
            self._paused_by = d.cause

    def _resume_after(self, d: Decision) -> None:
        """A pause that resumes by itself (the pose estimate converged again): resume the mission
        it paused, unless something else holds it or someone else paused it since."""
        if self.fsm.state is not State.PAUSED or self._paused_by != d.cause or self.failsafe.holding_pause():
            return
        self._paused_by = None
        self.dispatch(Event.RESUME, source="failsafe", reason=d.reason)

    # ---- the executor -------------------------------------------------------------------------------
    def dispatch(self, event: Event, source: str = "", cause: str = "", **payload: Any) -> Result:
        """Feed an event to the FSM and execute what it decides (``cause``: why, for ``status``'s
        ``pause_cause`` / ``last_stop``, when the event itself does not say: a failsafe rule, a lease).

        A reset is refused while a condition that latched a stop is still present, and a resume
        while a failsafe pause still holds; a reset clears the latched conditions that are gone."""
        held = self._failsafe_holds(event)
        if held:
            self.bus.publish(TOPIC_REJECTED, Rejected(self.now(), event.value, held, source))
            return Result(refused=held)
        self._source = source or "supervisor"
        result = self.fsm.handle(event, self.now(), **payload)
        self._source = "fsm"
        if event is Event.START and result.ok and self.fsm.mission is not None:
            m = self.fsm.mission  # before its transitions: the record knows the rows before it drives them
            self.bus.publish(TOPIC_MISSION, MissionRecord(self.now(), m.name, len(m.steps), m.model_dump_json()))
        if event is Event.RESET and result.ok:
            self.failsafe.reset()
            self._actuator_t0.clear()  # re-seeded from what is measured: nothing moves without a command
        self._journal_source = source or "supervisor"
        outer_cause, self._cause = self._cause, cause
        try:
            self._apply(result)
        finally:
            self._journal_source = "supervisor"
            self._cause = outer_cause
        if result.refused:
            self.bus.publish(TOPIC_REJECTED, Rejected(self.now(), event.value, result.refused, source))
        if result.ok and event is Event.PAUSE and not self._from_failsafe:
            self._paused_by = None  # an operator's pause is resumed by an operator
        if result.ok and event is Event.START and self.fsm.state is State.RUNNING:
            holds = self.failsafe.holding_pause()
            if holds:  # a mission started while a pause condition holds: paused at once
                d = holds[0]
                self._from_failsafe = True
                try:
                    paused = self.dispatch(Event.PAUSE, source=d.device, reason=d.reason, cause=d.cause)
                finally:
                    self._from_failsafe = False
                if paused.ok:
                    self._paused_by = d.cause
        return result

    def _failsafe_holds(self, event: Event) -> str:
        if event is Event.RESET and self.fsm.state in (State.FAULT, State.ESTOP):
            blockers = self.failsafe.reset_blockers()
        elif event is Event.RESUME and self.fsm.state is State.PAUSED:
            blockers = self.failsafe.holding_pause()
        elif event is Event.START and self.fsm.state is State.IDLE:
            blockers = self.failsafe.holding_pause()  # a mission would start straight into the pause
        else:
            return ""
        if not blockers:
            return ""
        return f"cannot {event.value}: {'; '.join(d.reason for d in blockers)} (still present)"

    def _apply(self, result: Result) -> None:
        now = self.now()
        for tr in result.transitions:
            self.bus.publish(TOPIC_TRANSITION, tr)
            if tr.table == "supervisor" and tr.event in FAULT_EVENTS and not self._from_failsafe:
                # every fault, from a device, a timer or the machine's own decisions, on the record
                cause = {Event.STROKE_TIMEOUT.value: "stroke_timeout",
                         Event.ACTUATOR_TIMEOUT.value: "actuator_not_reached"}.get(tr.event, "")
                rule = RULES.get(cause)
                action, bound = rule.action.label if rule else "safe_stop", \
                    self.failsafe.limits.bound_s(cause) if rule else 0.0
                self.bus.publish(TOPIC_FAULT, FaultRecord(
                    tr.t, self._source, tr.reason or tr.event, tr.from_state, {}, cause, action, tr.t, bound))
                self.journal.fault(cause or tr.event, self._journal_source, tr.reason or tr.event, action,
                                   tr.from_state, bound)
            if tr.table == "sequence" and tr.from_state != tr.to_state:
                self._stroke_bookkeeping(Phase(tr.from_state), Phase(tr.to_state), now)
                self._power_bookkeeping(tr.from_state, tr.to_state)
            elif tr.table == "supervisor" and tr.from_state == State.RUNNING and tr.to_state != State.PAUSED \
                    and tr.from_state != tr.to_state:
                self.power.on_maneuver(None)
                if self.power.soc0 is not None:  # the mission's final figures, not a second old
                    self.bus.publish(TOPIC_POWER_STATUS, self.power.status(now))
        for rec in result.records:
            self.bus.publish(TOPIC_LEG, rec)
        for cmd in result.commands:
            self._execute(cmd, now)
        self.journal.apply(result, self.fsm, self._journal_source)  # after the commands: they come first
        self.stops.observe(result.transitions, self._journal_source, self._cause)
        if self.fsm.state in (State.IDLE, State.FAULT, State.ESTOP) and self.fsm.mission is None:
            self._idle.set()
        else:
            self._idle.clear()

    def _power_bookkeeping(self, before: str, after: str) -> None:
        if after == Phase.PREPARE and before in (Phase.NONE, Phase.STEP_END):
            self.power.on_maneuver(self.fsm.step_index)
        elif after == Phase.CYCLE_END:
            self.power.on_cycle_end()

    def _stroke_bookkeeping(self, before: Phase, after: Phase, now: float) -> None:
        pos = self.last_slide.position_m if self.last_slide else 0.0
        heading = self.heading or 0.0
        if before in STROKE_PHASES:
            self.traction.stop()
        if after is Phase.CONTRACTING and self.fsm.plan.contraction == StrokeModes(SpikeMode.ACTIVE, SpikeMode.ACTIVE):
            self.traction.start(pos, self.pose.last)  # both spikes set: the frame must follow the slide
        if before in STROKE_PHASES and self._stroke is not None:
            t0, kind, h0, p0 = self._stroke
            self.bus.publish(TOPIC_STROKE, StrokeRecord(t0, now, kind, self.fsm.step_index, self.fsm.cycle,
                                                        heading - h0, p0, pos))
            self._stroke = None
        if after in STROKE_PHASES:
            self._stroke = (now, STROKE_PHASES[after], heading, pos)

    def _execute(self, cmd: Command, now: float) -> None:
        assert self.devices is not None
        d = self.devices
        if isinstance(cmd, SlideTo):
            pos = self.last_slide.position_m if self.last_slide else cmd.target_m
            self.ctrl.start(cmd, pos, now)
            self._control_slide(pos)
        elif isinstance(cmd, SlideHalt):
            self.ctrl.cancel()
            d.slide.stop()
        elif isinstance(cmd, SlideEstop):
            self.ctrl.cancel()
            d.slide.emergency_stop()
        elif isinstance(cmd, SlideRelease):
            d.slide.release()
        elif isinstance(cmd, SetSpike):
            self._actuator_t0[cmd.side] = now
            d.actuators[cmd.side].move_to(spike_mm(self.cfg, SpikeMode(cmd.mode)))
        elif isinstance(cmd, SetTool):
            self._actuator_t0["tool"] = now
            d.actuators["tool"].move_to(tool_mm(self.cfg, ToolMode(cmd.mode)))
        elif isinstance(cmd, HoldActuators):
            self._actuator_t0.clear()
            for act in d.actuators.values():
                act.stop()

    # ---- the tick: timeouts and status --------------------------------------------------------------
    async def _tick(self) -> None:
        period = 1.0 / self.cfg.daemon.tick_hz
        lim = self.cfg.limits
        due = self.clock.next_on_grid(period) - period  # on the loop's grid: woken with the ports' reads
        while True:
            due += period
            await self.clock.sleep_until(due)
            now = self.now()
            late = now - due
            if late > self.tick_late_max:
                self.tick_late_max = late
            sec = float(int(now))
            by_s = self.tick_late_by_s
            if by_s and by_s[-1][0] == sec:
                if late > by_s[-1][1]:
                    by_s[-1][1] = late
            else:
                by_s.append([sec, late])
            if late > period:
                due = now  # catch up: one late tick, not a burst
            self.tick_count += 1
            if self.ctrl.target is not None and now - self.ctrl.started_t > lim.stroke_timeout_s:
                pos = self.last_slide.position_m if self.last_slide else float("nan")
                self.ctrl.cancel()
                self.dispatch(Event.STROKE_TIMEOUT, reason=f"stroke timeout: slide at {pos:.3f} m after "
                                                           f"{lim.stroke_timeout_s:.0f} s", source="slide")
            for role, t0 in list(self._actuator_t0.items()):
                if now - t0 > lim.actuator_timeout_s:
                    self._actuator_t0.pop(role, None)
                    self.dispatch(Event.ACTUATOR_TIMEOUT,
                                  reason=f"{role}: position not reached in {lim.actuator_timeout_s:.0f} s",
                                  source=role)
            if self.ready:
                self._evaluate_failsafe(late)
            if now - self._last_status_t >= 1.0 - period / 2:  # 1 Hz, not every 1.1 s by rounding
                self._last_status_t = now
                if self.power.soc0 is not None:
                    self.bus.publish(TOPIC_POWER_STATUS, self.power.status(now))
                self.bus.publish(TOPIC_STATUS, self.status_record())
            for fn in self.on_tick:
                fn(self)

    def status_record(self) -> StatusRecord:
        p = self.pose.last
        return StatusRecord(
            self.now(), self.fsm.state.value, self.fsm.phase.value, self.fsm.step_index, self.fsm.cycle,
            self.last_slide.position_m if self.last_slide else float("nan"),
            p.x_m if p else float("nan"), p.y_m if p else float("nan"), self.heading or 0.0,
            self.power.power_w, self.power.energy_wh, tuple(self.fsm.reasons),
            self.power.soc if self.power.soc0 is not None else float("nan"),
            self._autonomy[0], self._autonomy[1], self.failsafe.level.label,
            self.recorder_state.state if self.recorder_state is not None else "none",
            self.recorder_state.reason if self.recorder_state is not None and
            self.recorder_state.state != "recording" else "",
            self.pose.position_sigma_m, self.pose.drift_sigma_m, self.pose.filter.heading_sigma_deg,
            self.pose.filter.bias_dps,
            self.pose.filter.used, self.pose.filter.gated, self.pose.dropped(self.now()),
        )

    @property
    def _autonomy(self) -> tuple[float, float]:
        last = self.power.last_status  # the 1 Hz record
        return (last.autonomy_h, last.autonomy_cycles) if last is not None else (float("nan"), float("nan"))
