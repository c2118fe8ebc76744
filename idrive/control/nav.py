"""Whole-field work as legs the state machine can drive (pure).

A mission step of the field kinds expands, when it begins, into legs: a row is one leg; a headland
is a 90° turn, an advance to the next row line, and another 90° turn. Where a leg's figures depend
on where the robot is (the advance's length, the turns' targets), they are computed when the leg
starts, from the measured pose — so the headland ends on the next row's line even though each turn
on the spot moves the frame by about a metre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.messages import ToolMode
from idrive.control.mission import FieldSpec, FieldStep, HeadlandStep, RowStep
from idrive.control.records import PoseRecord
from idrive.control.row import Line, wrap_deg

SIDE_SIGN = {"left": 1, "right": -1}


@dataclass(frozen=True, slots=True)
class RowLeg:
    row: int
    travel: int  # +1 along the field's heading, -1 back
    length_m: float
    tool: ToolMode | None = None
    stroke_m: float | None = None
    maneuver: str = "row"
    cycles: int | None = None
    to_edge: bool = False  # a field's row: ends on the field's edge, not length_m from where it began


@dataclass(frozen=True, slots=True)
class HeadlandTurnLeg:
    side: str
    which: int  # 1: towards the headland, 2: into the next row
    row: int  # the row being left
    travel: int
    tool: ToolMode | None = ToolMode.RAISED
    stroke_m: float | None = None
    maneuver: str = "headland_turn"


@dataclass(frozen=True, slots=True)
class AdvanceLeg:
    """Straight, tool raised, stopped closed loop on the estimated pose where the second turn will land
    the robot on ``target_row``."""

    target_row: int
    travel: int  # travel direction of the *next* row
    side: str
    tool: ToolMode | None = ToolMode.RAISED
    stroke_m: float | None = None
    maneuver: str = "advance"
    cycles: int | None = None


Leg = RowLeg | HeadlandTurnLeg | AdvanceLeg


def row_line(f: FieldSpec, row: int, direction: int) -> Line:
    h = math.radians(f.heading_deg)
    ox = f.origin[0] - math.sin(h) * f.row_spacing_m * row
    oy = f.origin[1] + math.cos(h) * f.row_spacing_m * row
    return Line(ox, oy, f.heading_deg if direction > 0 else wrap_deg(f.heading_deg + 180.0))


def next_row(row: int, direction: int, side: str, rows: int = 1) -> int:
    """The robot's left is the field's left when it travels along the field's heading."""
    return row + SIDE_SIGN[side] * direction * rows


def expand(step: RowStep | HeadlandStep | FieldStep, row: int, direction: int) -> list[Leg]:
    if isinstance(step, RowStep):
        return [RowLeg(row, direction, step.length_m, step.tool, step.stroke_m)]
    if isinstance(step, HeadlandStep):
        return headland(step.side, row, direction, step.rows)
    legs: list[Leg] = []
    side = step.first_turn
    for i in range(step.rows):
        legs.append(RowLeg(row, direction, step.length_m, step.tool, step.stroke_m, to_edge=True))
        if i < step.rows - 1:
            legs += headland(side, row, direction)
            row, direction = next_row(row, direction, side), -direction
            side = "right" if side == "left" else "left"
    return legs


def headland(side: str, row: int, direction: int, rows: int = 1) -> list[Leg]:
    target = next_row(row, direction, side, rows)
    return [HeadlandTurnLeg(side, 1, row, direction), AdvanceLeg(target, -direction, side),
            HeadlandTurnLeg(side, 2, row, direction)]


def turn_target_deg(f: FieldSpec, leg: HeadlandTurnLeg) -> float:
    """The grid heading a headland turn must end on."""
    travel = row_line(f, leg.row, leg.travel).heading_deg
    return wrap_deg(travel + SIDE_SIGN[leg.side] * 90.0 * leg.which)


def advance_distance(f: FieldSpec, leg: AdvanceLeg, now: PoseRecord, heading_deg: float,
                     turn_start: PoseRecord, turn_start_heading: float) -> float:
    """How far to go straight so that the second turn — moving the frame as the first one did, in its
    own start frame — ends on the target row's line."""
    dx, dy = now.x_m - turn_start.x_m, now.y_m - turn_start.y_m
    h1 = math.radians(turn_start_heading)
    fwd = math.cos(h1) * dx + math.sin(h1) * dy  # first turn's displacement in its start frame
    left = -math.sin(h1) * dx + math.cos(h1) * dy
    h2 = math.radians(heading_deg)  # the second turn starts with the heading we have now
    d2x = math.cos(h2) * fwd - math.sin(h2) * left
    d2y = math.sin(h2) * fwd + math.cos(h2) * left
    line = row_line(f, leg.target_row, leg.travel)
    # the advance runs along the current heading; the line's normal measures the offset
    hn = math.radians(line.heading_deg)
    nx, ny = -math.sin(hn), math.cos(hn)
    ux, uy = math.cos(h2), math.sin(h2)
    offset = line.cross_track(now.x_m + d2x, now.y_m + d2y)
    along_normal = nx * ux + ny * uy
    if abs(along_normal) < 0.3:
        return 0.0
    return -offset / along_normal
