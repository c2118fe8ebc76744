"""The paper's methods (section III-C) as data: which spike grips in which stroke.

Straight: both spikes active for the contraction (they pull the frame forward), both out for the
expansion. Turn left: right spike active and left out for the contraction, swapped for the
expansion; both strokes turn the frame counter-clockwise. Turn right is the mirror.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.config import RobotGeometry
from hal.messages import SpikeMode, ToolMode

R, A = SpikeMode.RETRACTED, SpikeMode.ACTIVE


@dataclass(frozen=True, slots=True)
class StrokeModes:
    left: SpikeMode
    right: SpikeMode


@dataclass(frozen=True, slots=True)
class CyclePlan:
    contraction: StrokeModes
    expansion: StrokeModes
    turn_sign: int  # +1 counter-clockwise (left), -1 clockwise (right), 0 straight


STRAIGHT = CyclePlan(StrokeModes(A, A), StrokeModes(R, R), 0)
REVERSE = CyclePlan(StrokeModes(R, R), StrokeModes(A, A), 0)  # spikes grip while the slide pushes forward
TURN_LEFT = CyclePlan(StrokeModes(R, A), StrokeModes(A, R), +1)
TURN_RIGHT = CyclePlan(StrokeModes(A, R), StrokeModes(R, A), -1)

DEFAULT_TOOL = {"straight": ToolMode.LOWERED, "turn": ToolMode.RAISED, "row": ToolMode.LOWERED,
                "advance": ToolMode.RAISED, "headland_turn": ToolMode.RAISED, "approach": ToolMode.RAISED}


def plan_for(maneuver: str, direction: str | None = None) -> CyclePlan:
    if maneuver in ("straight", "row", "advance", "approach"):
        return STRAIGHT
    if maneuver in ("turn", "headland_turn"):
        return TURN_LEFT if direction == "left" else TURN_RIGHT
    raise ValueError(f"unknown maneuver {maneuver!r}")


def predicted_turn_deg(geo: RobotGeometry, stroke: str, length_m: float | None = None, side: int = 1) -> float:
    """Equations (1) and (2): the model's rotation for one full (or partial, from the front) stroke,
    about the tip of the ``side`` spike (+1 left), which trails its mount by ``spike_trail_m``; z is
    in the body frame (docs/model.md §3)."""
    s = geo.spike_lateral_m
    x1, x2 = geo.x1_m - geo.spike_trail_m, geo.x2_m - geo.spike_trail_m
    length = geo.stroke_m if length_m is None else length_m
    if stroke == "contraction":
        xa, xb = x1, x1 - length
        return math.degrees(math.atan(s / xb) - math.atan(s / xa))
    # expansion from the back: x4 = x2 - y2 .. x3 = x1 - y1, s4 = s - side z2 .. s3 = s - side z1
    x3, x4 = x1 - geo.y1_m, x2 - geo.y2_m
    s3, s4 = s - side * geo.z1_m, s - side * geo.z2_m
    f = length / geo.stroke_m
    xe, se = x4 + (x3 - x4) * f, s4 + (s3 - s4) * f
    return math.degrees(math.atan(s4 / x4) - math.atan(se / xe))
