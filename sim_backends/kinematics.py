"""Push-pull kinematics of the interlock-drive frame, as pure functions.

The paper's turning model (section II-B) says: with one spike anchored, the main frame's centre of
resistance A is pulled towards (contraction) or pushed away from (expansion) the spike, along the
line through both. Integrating that gives equations (1) and (2) at the stroke ends. We evaluate
the pose *in closed form* from the slide position, so the simulator reproduces the equations
exactly at the ends of every stroke, at any tick rate, with no integration error.

Frames: world x/y (local grid, metres), heading theta counter-clockwise from world x. Body frame
at the frame's reference point F: x forward along the frame axis, y to the left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.messages import quick_init


@quick_init  # a pose every tick: built through its slots
@dataclass(frozen=True, slots=True)
class Pose:
    x: float
    y: float
    theta: float  # radians, counter-clockwise

    def to_world(self, bx: float, by: float) -> tuple[float, float]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return self.x + c * bx - s * by, self.y + s * bx + c * by


@quick_init  # a pose every tick: built through its slots
@dataclass(frozen=True, slots=True)
class Anchor:
    """One spike gripping the soil at a world point, with the stroke's reference direction.

    ``psi`` is the world direction of the line from A to the spike, fixed while the spike grips;
    ``theta0``/``phi0`` is where the frame stood when it gripped, so a castor factor can scale the
    rotation relative to that start.
    """

    side: int  # +1 left spike, -1 right spike
    sx: float
    sy: float
    psi: float
    theta0: float
    phi0: float


def phi(side: int, s_eff: float, x_eff: float) -> float:
    """Angle of the spike seen from A in the body frame (paper: atan(s/x), signed by side)."""
    return math.atan2(side * s_eff, x_eff)


def grip(pose: Pose, side: int, spike_bx: float, s_lateral: float, s_eff: float, x_eff: float) -> Anchor:
    """Anchor one spike where it stands now."""
    sx, sy = pose.to_world(spike_bx, side * s_lateral)
    p = phi(side, s_eff, x_eff)
    return Anchor(side, sx, sy, pose.theta + p, pose.theta, p)


def pose_about(sx: float, sy: float, spike_bx: float, spike_by: float, theta: float) -> Pose:
    """The frame's pose at heading ``theta`` with the body point (spike_bx, spike_by) at the world
    point (sx, sy): an anchored spike stays where it is in the soil, whatever the frame does."""
    c, s = math.cos(theta), math.sin(theta)
    return Pose(sx - (c * spike_bx - s * spike_by), sy - (s * spike_bx + c * spike_by), theta)


def single_spike_pose(
    anchor: Anchor, spike_bx: float, s_lateral: float, s_eff: float, x_eff: float, gain: float
) -> Pose:
    """Pose of the frame with one spike anchored and the slide at ``spike_bx``.

    theta = psi - phi(u) is the paper's model; ``gain`` < 1 scales the rotation since the grip (the
    castor wheels first have to swivel, so the frame skids round less than the model says). The
    spike stays where it is in the soil either way.
    """
    theta_model = anchor.psi - phi(anchor.side, s_eff, x_eff)
    theta = anchor.theta0 + gain * (theta_model - anchor.theta0)
    return pose_about(anchor.sx, anchor.sy, spike_bx, anchor.side * s_lateral, theta)


def both_spikes_pose(pose_at_grip: Pose, spike_bx_at_grip: float, spike_bx: float) -> Pose:
    """Both spikes anchored: the frame translates along its axis, opposite to the slide."""
    d = spike_bx_at_grip - spike_bx
    return Pose(
        pose_at_grip.x + d * math.cos(pose_at_grip.theta),
        pose_at_grip.y + d * math.sin(pose_at_grip.theta),
        pose_at_grip.theta,
    )


def turn_angle(s_start: float, x_start: float, s_end: float, x_end: float) -> float:
    """Equations (1)/(2): rotation of the frame over a stroke with one spike (rad, magnitude)."""
    return math.atan(s_end / x_end) - math.atan(s_start / x_start)
