"""What the state machine is told of each sensor message: one code path for the control loop and the replay.

The machine decides on what it observes (the slide's position, each spike's and the tool's mode, the
pose, the heading, how much dead reckoning the pose carries since the last prism fix) as much as on the
events it is handed. The supervisor's intake (``idrive.control.intake``) and ``idrive log replay``
(``idrive.review.replay``) both feed it through ``MachineFeed``, so a replay cannot miss an
observation the control loop made: a row's end that waits for a fresh fix once diverged in replay
because the replay never told the machine the estimate's drift, and the machine waited where the
robot had not. The machine's limits come from the config through ``limits_for`` for the same reason.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from idrive.control.devices import mode_at
from idrive.control.limits import Limits
from idrive.control.row import NavGains

if TYPE_CHECKING:
    from hal.messages import ActuatorState, ImuSample, PrismFix, SlideTelemetry
    from idrive.config import AppConfig
    from idrive.control.fsm import Machine
    from idrive.control.pose import PoseEstimator
    from idrive.control.records import EstimateRecord, PoseRecord


def limits_for(cfg: AppConfig) -> Limits:
    """The machine's limits as the config sets them (the row controller's gains, the tear-out retries)."""
    n, tr = cfg.nav, cfg.traction
    gains = NavGains(n.row_control, n.lookahead_m, n.deadband_deg, n.max_correction_deg, n.turn_efficiency,
                     end_overshoot_m=n.end_overshoot_m, end_fresh_sigma_m=n.end_fresh_sigma_m, end_wait_s=n.end_wait_s,
                     start_tolerance_m=n.start_tolerance_m, approach_max_m=n.approach_max_m)
    return Limits(cfg.limits.stroke_end_margin_m, cfg.limits.max_heading_cycles, gains, tr.max_retries,
                  tr.retry_scale)


class MachineFeed:
    """Sensor messages into the pose estimator and the machine's observations, in bus order.

    Nothing here raises an event: the events the control loop derives (a stroke's end, a heading or a
    distance reached, a fix while a row's end waits for one) go through the machine's entry points,
    which the recorder taps (``/fsm/input``) and the replay calls again."""

    def __init__(self, cfg: AppConfig, machine: Machine, pose: PoseEstimator) -> None:
        self.cfg = cfg
        self.machine = machine
        self.pose = pose
        self.spike_out = {"left": False, "right": False}  # measured fully retracted (unknown: in the soil)

    def slide(self, msg: SlideTelemetry) -> None:
        self.pose.on_slide(msg)
        self.machine.observe_slide(msg.position_m)

    def actuator(self, role: str, msg: ActuatorState) -> str | None:
        """The actuator's mode at its measured position (None: between two), told to the machine."""
        mode = mode_at(self.cfg, role, msg.position_mm)
        self.machine.observe_actuator(role, mode)
        out = self.spike_out
        if role in out:
            # both spikes out of the soil: the slide moves alone, the frame stands (the estimator's model)
            out[role] = mode == "retracted"
            self.pose.on_spikes(not (out["left"] and out["right"]))
        return mode

    def imu(self, msg: ImuSample) -> PoseRecord:
        """The pose now; the machine steers on it and on the drift it carries."""
        pose = self.pose.on_imu(msg)
        m = self.machine
        m.observe_heading(pose.heading_deg)
        m.observe_pose(pose)
        m.observe_drift(self.pose.drift_sigma_m)
        return pose

    def fix(self, msg: PrismFix) -> EstimateRecord:
        """A prism epoch into the estimate. While a row's end waits for a fix, the machine gets the pose the
        fix corrected at once (the caller then hands it ``Event.FIX``: ``awaiting_fix``)."""
        est = self.pose.on_fix(msg)
        m = self.machine
        m.observe_drift(self.pose.drift_sigma_m)
        last = self.pose.last
        if m.awaiting_fix and last is not None:
            m.observe_pose(self.pose.current(last.t))
        return est

    @property
    def awaiting_fix(self) -> bool:
        """The machine waits for a fix to decide (a row's end, a headland advance's): hand it ``Event.FIX``."""
        return self.machine.awaiting_fix and self.pose.last is not None
