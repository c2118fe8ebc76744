"""Whole-field work as legs the state machine can drive (pure).

A mission step of the field kinds expands, when it begins, into legs: a row is one leg; a headland
is a 90° turn, an advance to the next row line, and another 90° turn. Where a leg's figures depend
on where the robot is (the advance's length, the turns' targets), they are computed when the leg
starts, from the measured pose — so the headland ends on the next row's line even though each turn
on the spot moves the frame by about a metre.

The rows are the field's, not the robot's: each row leg starts and ends at fixed points on its line
(``RowLeg.start_m``, ``end_m``), so the map (``/field/rows``, the operator page) draws the rows the
robot drives (``mission_rows``). A field's rows span its edges; a lone row step starts where the last
row ended (the field's origin edge for the first) and runs ``length_m`` on. Where the robot stands
when a row begins decides whether it can start it (``row_start``): at the start, it does; on the
line behind it, it drives to it first; anywhere else the row is refused, the distance named.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hal.messages import ToolMode
from idrive.control.mission import FieldSpec, FieldStep, HeadlandStep, RowStep
from idrive.control.records import PoseRecord
from idrive.control.row import Line, wrap_deg

SIDE_SIGN = {"left": 1, "right": -1}


@dataclass(frozen=True, slots=True)
class RowLeg:
    """A row, or the drive to its start (``maneuver`` "approach", tool raised): from ``start_m`` to
    ``end_m``, measured along the row's line in the field's heading from the line's origin (the field's
    origin edge), whichever way it is driven."""

    row: int
    travel: int  # +1 along the field's heading, -1 back
    length_m: float
    tool: ToolMode | None = None
    stroke_m: float | None = None
    maneuver: str = "row"
    cycles: int | None = None
    start_m: float = 0.0
    end_m: float = 0.0

    def start_along(self) -> float:
        """The start on the travel line (``row_line(f, row, travel)``), as ``Line.along`` measures it."""
        return self.travel * self.start_m

    def end_along(self) -> float:
        return self.travel * self.end_m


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


def expand(step: RowStep | HeadlandStep | FieldStep, row: int, direction: int, along: float = 0.0) -> list[Leg]:
    """The legs of a step begun on ``row`` in ``direction``, the last row having ended ``along`` its line."""
    if isinstance(step, RowStep):
        return [RowLeg(row, direction, step.length_m, step.tool, step.stroke_m, start_m=along,
                       end_m=along + direction * step.length_m)]
    if isinstance(step, HeadlandStep):
        return headland(step.side, row, direction, step.rows)
    legs: list[Leg] = []
    side = step.first_turn
    for i in range(step.rows):
        edges = (0.0, step.length_m) if direction > 0 else (step.length_m, 0.0)
        legs.append(RowLeg(row, direction, step.length_m, step.tool, step.stroke_m, start_m=edges[0],
                           end_m=edges[1]))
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


def mission_rows(mission: Any) -> list[RowLeg]:
    """Every row leg of a mission, in the order it drives them, where each starts and ends: the legs the
    state machine expands (``expand``), so the map and the row controller hold the same numbers."""
    f = getattr(mission, "field", None)
    if f is None:
        return []
    row, direction, along = 0, 1, 0.0
    out: list[RowLeg] = []
    for step in mission.steps:
        if not isinstance(step, RowStep | HeadlandStep | FieldStep):
            continue
        for leg in expand(step, row, direction, along):
            if isinstance(leg, RowLeg):
                out.append(leg)
                row, direction, along = leg.row, leg.travel, leg.end_m
            elif isinstance(leg, AdvanceLeg):
                row, direction = leg.target_row, leg.travel
    return out


def row_spans(mission: Any) -> list[tuple[int, float, float]]:
    """(row, near end, far end) along each row's line for every row a mission drives, in the order it
    first drives them: what the map draws (``/field/rows``, the operator page). A row driven twice (in
    parts) is given once, over all of it."""
    spans: dict[int, tuple[float, float]] = {}
    for leg in mission_rows(mission):
        lo, hi = sorted((leg.start_m, leg.end_m))
        a, b = spans.get(leg.row, (lo, hi))
        spans[leg.row] = (min(a, lo), max(b, hi))
    return [(r, a, b) for r, (a, b) in spans.items()]


def row_point(f: FieldSpec, row: int, along_m: float) -> tuple[float, float]:
    """The grid point ``along_m`` along ``row``'s line in the field's heading (``RowLeg.start_m``, ``end_m``)."""
    line = row_line(f, row, 1)
    h = math.radians(line.heading_deg)
    return line.ox + along_m * math.cos(h), line.oy + along_m * math.sin(h)


@dataclass(frozen=True, slots=True)
class RowStart:
    """Where the robot stands against a row's start, and what it can do about it."""

    ahead_m: float  # along the row from its start, in its direction of travel (negative: behind it)
    left_m: float  # off the row's line, to the left of the direction of travel (negative: right)
    approach_m: float = 0.0  # > 0: drive this far along the line to the start first
    refused: str | None = None  # why the robot cannot start this row from where it stands


def row_start(f: FieldSpec, leg: RowLeg, x: float, y: float, tolerance_m: float, approach_max_m: float,
              check_line: bool = True) -> RowStart:
    """Can the robot, standing at (x, y), start ``leg``? Within ``tolerance_m`` of the start (along the
    line and across it) it starts there. On the line behind the start it drives to it, straight along
    the line, up to ``approach_max_m``: the only way the interlock drive gets somewhere without
    turning. Past the start it would have to drive back, off the line it would have to turn: refused.
    ``check_line`` False: the mission's own driving put it there (a headland aims at the line), and
    the row controller takes in what is left across the line."""
    line = row_line(f, leg.row, leg.travel)
    ahead = line.along(x, y) - leg.start_along()
    left = line.cross_track(x, y)
    sx, sy = row_point(f, leg.row, leg.start_m)
    where = f"row {leg.row} starts at ({sx:.3f}, {sy:.3f}), heading {line.heading_deg:.1f}°"
    if check_line and abs(left) > tolerance_m:
        side = "left" if left > 0 else "right"
        return RowStart(ahead, left, refused=f"{where}; the robot stands {abs(left):.2f} m to the {side} of the "
                                             f"row's line ({_along_words(ahead)}): it cannot get onto the line "
                                             f"without turning")
    if ahead > tolerance_m:
        return RowStart(ahead, left, refused=f"{where}; the robot stands {ahead:.2f} m past the start, into the "
                                             f"row: it cannot drive back to it")
    if ahead >= -tolerance_m:
        return RowStart(ahead, left)
    if -ahead > approach_max_m:
        return RowStart(ahead, left, refused=f"{where}; the robot stands {-ahead:.2f} m behind the start on the "
                                             f"row's line, farther than nav.approach_max_m ({approach_max_m:g} m) "
                                             f"to drive to it")
    return RowStart(ahead, left, approach_m=-ahead)


def _along_words(ahead: float) -> str:
    return f"{ahead:.2f} m past the start" if ahead >= 0 else f"{-ahead:.2f} m behind the start"


def approach_leg(leg: RowLeg, start: RowStart) -> RowLeg:
    """The drive to ``leg``'s start from where the robot stands: straight along the row's line, tool raised."""
    return RowLeg(leg.row, leg.travel, start.approach_m, ToolMode.RAISED, leg.stroke_m, "approach",
                  start_m=leg.start_m + leg.travel * start.ahead_m, end_m=leg.start_m)
