"""The supervisor's intake: HAL messages turned into what the state machine knows and the events it gets.

Each listener runs on the bus's publish (the device's own task), updates the observations
(slide position, spike and tool modes, heading, pose, link and device faults), closes the fast
loops that cannot wait for a tick (a stroke's end, a heading or a distance reached, an
over-current), and hands the machine's decisions to the supervisor's executor. A mixin of
``Supervisor``: the state it reads is the supervisor's own, declared below for the type checker.
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Any

import structlog

from hal.messages import ActuatorState, DeviceFault, ImuSample, LinkState, Message, PrismFix, SlideTelemetry, topic_for
from idrive.config import DEVICES
from idrive.control._state import Event
from idrive.control.devices import ROLE_OF
from idrive.control.failsafe import Report
from idrive.control.records import TOPIC_ESTIMATE, TOPIC_POSE, TOPIC_POWER, TOPIC_RECORDER, PoseRecord, RecorderState

if TYPE_CHECKING:
    from idrive.bus import Bus
    from idrive.config import AppConfig
    from idrive.control.devices import Devices
    from idrive.control.feed import MachineFeed
    from idrive.control.fsm import Machine
    from idrive.control.pose import PoseEstimator
    from idrive.control.power import PowerMonitor
    from idrive.control.sequence import Result
    from idrive.control.slide import SlideController
    from idrive.control.traction import TractionMonitor

log = structlog.get_logger("idrive.supervisor")


class Intake:
    if TYPE_CHECKING:  # the supervisor's state and methods this half uses
        cfg: AppConfig
        bus: Bus
        fsm: Machine
        ctrl: SlideController
        traction: TractionMonitor
        pose: PoseEstimator
        power: PowerMonitor
        devices: Devices | None
        last_slide: SlideTelemetry | None
        heading: float | None
        yaw_rate_dps: float
        _seen: set[str]
        _ready: asyncio.Event
        _actuator_t0: dict[str, float]
        _last_seen: dict[str, float]
        _links_down: dict[str, str]
        _reports: list[Report]
        _last_act: dict[str, ActuatorState]
        recorder_state: RecorderState | None
        feed: MachineFeed
        _pose_period: float
        _pose_due: float
        _pose_prev_t: float
        _pose_valid: bool | None

        def now(self) -> float: ...
        def dispatch(self, event: Event, source: str = "", **payload: Any) -> Result: ...
        def _apply(self, result: Result) -> None: ...
        def _evaluate_failsafe(self, tick_late_s: float = 0.0, *, execute: bool = True) -> None: ...

    # ---- bus wiring ----------------------------------------------------------------------------------
    def _publish_device(self, msg: Message) -> None:
        self.bus.publish(topic_for(msg), msg)

    def _listen(self) -> None:
        assert self.devices is not None
        self.bus.listen(self._on_slide, [f"/{self.devices.slide.name}/telemetry"])
        self.bus.listen(self._on_actuator, [f"/{n}/state" for n in ROLE_OF])
        self.bus.listen(self._on_imu, [f"/{self.devices.imu.name}/imu"])
        self.bus.listen(self._on_fix, [f"/{self.devices.position.name}/fix"])
        self.bus.listen(self._on_link, [f"/{n}/link" for n in DEVICES])
        self.bus.listen(self._on_device_fault, [f"/{n}/fault" for n in DEVICES])
        self.bus.on_error = self._on_listener_error
        self.bus.listen(self._on_rpc_client, ["/rpc/client"])
        self.bus.listen(self._on_recorder, [TOPIC_RECORDER])

    def _on_listener_error(self, exc: BaseException, topic: str) -> None:
        log.error("listener_failed", topic=topic, error=repr(exc))
        self.dispatch(Event.FAULT, reason=f"internal error handling {topic}: {exc!r}", source="supervisor")

    def _mark_seen(self, what: str) -> None:
        if what not in self._seen:
            self._seen.add(what)
            if {"slide", "imu", "position", *ROLE_OF.values()} <= self._seen:
                self._ready.set()

    def _on_slide(self, topic: str, msg: SlideTelemetry) -> None:
        self.last_slide = msg
        self.feed.slide(msg)
        self._mark_seen("slide")
        self._last_seen["slide"] = msg.t
        self.bus.publish(TOPIC_POWER, self.power.on_slide(msg))
        self.traction.on_slide(msg.position_m)
        if self.ctrl.target is not None:
            self._control_slide(msg.position_m)

    def _control_slide(self, position_m: float) -> None:
        assert self.devices is not None
        setpoint, where = self.ctrl.update(position_m)
        if where is None:
            self.devices.slide.drive(setpoint)
            return
        self.ctrl.cancel()
        self.devices.slide.stop()
        self._apply(self.fsm.slide_arrived(where, self.now()))

    def _on_actuator(self, topic: str, msg: ActuatorState) -> None:
        role = ROLE_OF[msg.device]
        self.power.on_actuator(msg)
        self._mark_seen(role)
        self.feed.actuator(role, msg)
        self._last_seen[msg.device] = msg.t
        self._last_act[msg.device] = msg
        if msg.current_a > self.cfg.limits.actuator_current_limit_a:
            self._evaluate_failsafe()  # over-current stops at once, not on the next tick
        assert self.devices is not None
        act = self.devices.actuators[role]
        if act.target_mm is None or role not in self._actuator_t0:
            return
        if abs(msg.position_mm - act.target_mm) <= self.cfg.robot.actuators.tolerance_mm and not msg.moving:
            del self._actuator_t0[role]
            self._apply(self.fsm.actuator_reached(role, self.now()))

    def _on_imu(self, topic: str, msg: ImuSample) -> None:
        """Every IMU sample steps the pose estimator and gives the machine the pose now; the bus gets
        it at ``estimator.publish_hz`` (a 200 Hz IMU's every sample on the record costs more than the
        whole control loop, and nothing reads /pose faster than a person or a plot does)."""
        pose = self.feed.imu(msg)
        t = pose.t
        early = min(t - self._pose_prev_t, self._pose_period) * 0.5  # half a sample: an IMU at the rate
        self._pose_prev_t = t
        if t + early >= self._pose_due:
            self._publish_pose(pose, True)
        elif pose.valid is not self._pose_valid:
            self._publish_pose(pose, False)
        heading = pose.heading_deg
        self.yaw_rate_dps = self.pose.yaw_rate_dps
        self.heading = heading
        self._mark_seen("imu")
        self._last_seen[msg.device] = msg.t
        tgt = self.ctrl.target
        if tgt is not None and tgt.distance is not None and pose.valid:
            self._check_distance(pose, tgt.distance)
            tgt = self.ctrl.target
        if tgt is not None and tgt.heading_target_deg is not None and tgt.turn_sign:
            lead = self.yaw_rate_dps * self.cfg.limits.heading_lead_s
            if tgt.turn_sign * (heading + lead - tgt.heading_target_deg) >= 0.0:
                assert self.devices is not None
                self.ctrl.cancel()
                self.devices.slide.stop()
                self._apply(self.fsm.handle(Event.HEADING_REACHED, self.now()))

    def _publish_pose(self, pose: PoseRecord, on_grid: bool) -> None:
        """On a fixed grid of ``1 / publish_hz`` (jitter does not lower the rate), taken half a sample
        early at most: an IMU at exactly ``publish_hz`` publishes every sample in spite of rounding
        and jitter. The first pose, or one after a gap, starts the grid again; a change of validity
        is published at once, off the grid."""
        if on_grid:
            period = self._pose_period
            grid = self._pose_due
            if pose.t - grid > period:
                grid = pose.t
            self._pose_due = grid + period
        self._pose_valid = pose.valid
        self.bus.publish(TOPIC_POSE, pose)

    def _on_fix(self, topic: str, msg: PrismFix) -> None:
        """A prism epoch corrects the estimate (or is gated, or counted missing): on the record."""
        self._mark_seen("position")
        if msg.valid:
            self._last_seen[msg.device] = msg.t
        self.bus.publish(TOPIC_ESTIMATE, self.feed.fix(msg))
        if self.feed.awaiting_fix:  # an end waits for this: decided on the pose the fix corrected (``feed.fix``)
            self._apply(self.fsm.handle(Event.FIX, self.now()))
        pose = self.pose.last
        if msg.valid and pose is not None:  # the frame's follow of the slide, judged on corrected poses
            lost = self.traction.on_pose(pose)
            if lost is not None:  # the spikes tore out: the failsafe decides (retry), the sequence acts
                self._reports.append(lost)
                self._evaluate_failsafe()

    def _check_distance(self, pose: PoseRecord, goal: tuple[float, float, float, float, float]) -> None:
        """Closed loop on the estimated pose: stop once the frame has advanced far enough (the pose
        is the estimate now; lead by what the slide covers if it is older)."""
        x0, y0, ux, uy, dist = goal
        progress = (pose.x_m - x0) * ux + (pose.y_m - y0) * uy
        speed = abs(self.last_slide.speed_mps) if self.last_slide else 0.0
        if progress + speed * max(0.0, self.now() - pose.t) >= dist:
            assert self.devices is not None
            self.ctrl.cancel()
            self.devices.slide.stop()
            self._apply(self.fsm.handle(Event.DISTANCE_REACHED, self.now()))

    def _on_link(self, topic: str, msg: LinkState) -> None:
        if msg.up:
            self._links_down.pop(msg.device, None)
            self._last_seen.pop(msg.device, None)  # staleness re-arms with the first new message
            return
        self._links_down[msg.device] = msg.reason
        self._evaluate_failsafe()

    def _on_device_fault(self, topic: str, msg: DeviceFault) -> None:
        self._reports.append(Report(msg.device, msg.kind, msg.detail, dict(msg.values)))
        self._evaluate_failsafe()

    def _on_recorder(self, topic: str, msg: Any) -> None:
        """The black box stopped writing, or writes again: a failsafe condition (``recorder_down``)."""
        if not isinstance(msg, RecorderState):
            return
        self.recorder_state = msg
        if msg.state != "recording":
            self._evaluate_failsafe()  # at once: the field run must be recorded

    def _on_rpc_client(self, topic: str, msg: Any) -> None:
        if getattr(msg, "event", "") == "lease_expired":
            # the RPC server pauses the motion itself; the table records why
            self._reports.append(Report(f"rpc:{msg.client}", "lease_expired", "lease expired"))
            self._evaluate_failsafe(execute=False)
