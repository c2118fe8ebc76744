"""The field half of the stroke sequence: taking each leg of a row, headland or field step, and where
the robot must stand to begin it (pure; a mixin of ``idrive.control.sequence.Sequencer``).

A row is the field's (``idrive.control.nav``): it begins at its start, wherever the robot stands. So
before a row begins, where the robot stands is held against the row's start (``nav.row_start``): at
the start (``nav.start_tolerance_m``) the row begins; on the row's line behind it, the robot first
drives there, straight along the line with the tool raised (an ``approach`` leg, stopped closed loop
on the pose as a row's end is, on a fresh fix); anywhere else it cannot get there without turning
or reversing, and the row is refused with the distance: at the mission's start (``start_refusal``:
``mission.start`` answers the error, nothing moves), or as a fault where a straight or turn step
left the robot. A headland aims at the next row's line and lands past its start (each turn on the
spot moves the frame about a metre): the approach takes the robot back onto the row's start, and
the row controller whatever is left across the line.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Any

from idrive.control._state import Event
from idrive.control.mission import FieldStep, HeadlandStep, Mission, RowStep, StraightStep, TurnStep
from idrive.control.nav import (
    AdvanceLeg,
    HeadlandTurnLeg,
    Leg,
    RowLeg,
    advance_distance,
    approach_leg,
    expand,
    mission_rows,
    row_line,
    row_start,
    turn_target_deg,
)
from idrive.control.records import LegRecord, PoseRecord
from idrive.control.row import RowController, wrap_deg

if TYPE_CHECKING:
    from hal.config import RobotGeometry
    from idrive.control.cycle import CyclePlan
    from idrive.control.limits import Limits

NAV_LEGS = (RowLeg, HeadlandTurnLeg, AdvanceLeg)
HINT = "stand the robot at the row's start or on its line behind it, or set field.origin to where the row starts"


def begins_with_row(mission: Mission) -> bool:
    """A mission that begins with a row begins at that row's start: the machine must know where the robot
    stands before it can start it (the devices are up before the first prism fix has made a pose)."""
    return mission.field is not None and isinstance(mission.steps[0], RowStep | FieldStep)


def position_known(machine: FieldLegs) -> bool:
    return machine.pose is not None and machine.pose.valid


class FieldLegs:
    """The legs of the mission and the row controller; what it needs of the ``Sequencer`` is declared here."""

    geo: RobotGeometry
    limits: Limits
    mission: Mission | None
    step_index: int
    legs: deque[Any]
    leg: StraightStep | TurnStep | Leg | None
    leg_index: int
    nav_row: int
    nav_dir: int
    nav_along: float
    pose: PoseRecord | None
    row: RowController | None
    heading_deg: float | None
    _turn_start: tuple[PoseRecord, float] | None
    _advance: tuple[float, float, float, float, float, bool] | None
    _records: list[LegRecord]
    _queue: deque[tuple[Event, dict[str, Any]]]
    _t: float
    _await_since: float | None
    drift_sigma_m: float

    @property
    def front_m(self) -> float:
        raise NotImplementedError  # Sequencer's

    @property
    def back_m(self) -> float:
        raise NotImplementedError  # Sequencer's

    @property
    def plan(self) -> CyclePlan:
        raise NotImplementedError  # Sequencer's

    def grid_heading(self) -> float:
        raise NotImplementedError  # Sequencer's

    def _decide_cycle(self) -> None:
        raise NotImplementedError  # Sequencer's

    # ---- where a row begins ------------------------------------------------------------------------
    def start_refusal(self, mission: Mission) -> str | None:
        """Why ``mission`` cannot start from where the robot stands, or None. A mission that begins
        with a row begins at the field's origin (its first row's start), so the error names it."""
        f, pose = mission.field, self.pose
        if f is None or not begins_with_row(mission):
            return None
        if pose is None or not pose.valid:
            return ("field.origin: the robot's position is not known yet (no prism fix): a row begins at its "
                    "start on the field, so the robot must know where it stands; wait for the total station's "
                    "lock on the prism, then start again")
        g = self.limits.nav
        start = row_start(f, mission_rows(mission)[0], pose.x_m, pose.y_m, g.start_tolerance_m, g.approach_max_m)
        return f"field.origin: {start.refused}; {HINT}" if start.refused else None

    def _next_leg(self) -> Any:
        """The next leg: the step itself, or the next of the legs a field step expands into; a row the robot
        does not stand at the start of, the drive to it first (None: it cannot get there, a fault queued)."""
        assert self.mission is not None
        if not self.legs:
            step = self.mission.steps[self.step_index]
            if isinstance(step, RowStep | HeadlandStep | FieldStep):
                self.legs.extend(expand(step, self.nav_row, self.nav_dir, self.nav_along))
            else:
                self.legs.append(step)
        leg = self.legs.popleft()
        f, pose = self.mission.field, self.pose
        if not isinstance(leg, RowLeg) or leg.maneuver != "row" or f is None or pose is None or not pose.valid:
            return leg
        g = self.limits.nav
        start = row_start(f, leg, pose.x_m, pose.y_m, g.start_tolerance_m, g.approach_max_m,
                          check_line=not isinstance(self.leg, NAV_LEGS))
        if start.refused:
            step = self.mission.steps[self.step_index]
            self._queue.append((Event.FAULT, {"reason": f"steps.{self.step_index} ({step.maneuver}): "
                                                        f"{start.refused}"}))
            return None
        if start.approach_m > 0:
            self.legs.appendleft(leg)
            return approach_leg(leg, start)
        return leg

    def _begin_leg(self) -> bool:
        """Take the next leg (False: the robot cannot begin it, a fault is queued)."""
        leg = self._next_leg()
        if leg is None:
            return False
        assert self.mission is not None
        self.leg = leg
        self.leg_index += 1
        self.row = None
        f = self.mission.field
        rec = LegRecord(self._t, self.step_index, self.leg_index, leg.maneuver, "begin")
        if isinstance(leg, RowLeg) and f is not None:
            self.row = RowController(row_line(f, leg.row, leg.travel), leg.length_m, self.geo, self.back_m,
                                     self.front_m, self.limits.nav, end_along=leg.end_along())
            if self.pose is not None:
                self.row.on_pose(self.pose)
            rec = self._row_record("begin")
            if leg.maneuver == "row":
                self.nav_along = leg.end_m
        elif isinstance(leg, HeadlandTurnLeg) and f is not None:
            if leg.which == 1 and self.pose is not None:
                self._turn_start = (self.pose, self.grid_heading())
        elif isinstance(leg, AdvanceLeg):
            self.nav_row, self.nav_dir = leg.target_row, leg.travel
        self._records.append(rec)
        return True

    def _row_record(self, event: str) -> LegRecord:
        """A row leg's begin or end, with its line (the cross-track figures') and where on it it ends."""
        assert self.row is not None and isinstance(self.leg, RowLeg)
        line, leg = self.row.line, self.leg
        end = self.row.end_along if self.row.end_along is not None else math.nan
        return LegRecord(self._t, self.step_index, self.leg_index, leg.maneuver, event, leg.row, line.ox, line.oy,
                         line.heading_deg, self.row.length_m, end)

    # ---- headlands ---------------------------------------------------------------------------------
    def _heading_goal(self) -> float | None:
        """The IMU heading this leg's turn must reach, if it is a closed-loop turn."""
        step = self.leg
        if self.heading_deg is None:
            return None
        if isinstance(step, HeadlandTurnLeg) and self.mission is not None and self.mission.field is not None:
            rel = wrap_deg(turn_target_deg(self.mission.field, step) - self.grid_heading())
            sign = 1 if step.side == "left" else -1
            if sign * rel < 0:
                rel += sign * 360.0
            return self.heading_deg + rel
        heading = getattr(step, "heading_deg", None)
        if heading is not None:
            return self.heading_deg + self.plan.turn_sign * heading
        return None

    def _plan_advance(self, step: AdvanceLeg) -> bool:
        """Where the headland's advance goes from here (``_advance``); False: it is there already."""
        self._advance = None
        if self._turn_start is None or self.pose is None:
            return True
        assert self.mission is not None and self.mission.field is not None
        start, start_heading = self._turn_start
        heading = self.grid_heading()
        dist = advance_distance(self.mission.field, step, self.pose, heading, start, start_heading)
        if abs(dist) <= 0.01:
            return False
        h = math.radians(heading) + (math.pi if dist < 0 else 0.0)
        self._advance = (self.pose.x_m, self.pose.y_m, math.cos(h), math.sin(h), abs(dist), dist < 0)
        return True

    # ---- deciding on a fresh fix ---------------------------------------------------------------------
    def _fix_fresh(self) -> bool:
        return self.drift_sigma_m <= self.limits.nav.end_fresh_sigma_m

    def _s_await_fix(self, result: object, resumed: bool = False) -> None:
        """Near a row's end (or its start, driving to it), or where a headland advance stopped, standing:
        each prism epoch, is the estimate fresh again? Then the cycle's decision on it (an advance:
        planned again); a dropout that outlasts ``end_wait_s`` pauses (resume waits again)."""
        if resumed or self._await_since is None:
            self._await_since = self._t
        if self._fix_fresh():
            self._await_since = None
            self._decide_cycle()
        elif self._t - self._await_since > self.limits.nav.end_wait_s:
            leg = self.leg
            what = ("headland advance", "the next row's line is found") if isinstance(leg, AdvanceLeg) \
                else ("row start", "where the row begins is decided") if getattr(leg, "maneuver", "") == "approach" \
                else ("row end", "the row's end is decided")
            self._queue.append((Event.PAUSE, {"reason": (
                f"{what[0]}: no usable prism fix for {self.limits.nav.end_wait_s:.0f} s; {what[1]} "
                f"on a fix (check the total station's lock on the prism), then resume")}))
