"""The fused pose: prism fixes corrected for the prism's height with the IMU's attitude.

The prism sits high on the frame, so roll and pitch move it sideways (0.8 m up and 5° of roll is
7 cm). The reference point is the prism minus the mount offset rotated by yaw, pitch and roll.
"""

from __future__ import annotations

import math

from hal.config import PrismMount
from hal.messages import ImuSample, PrismFix
from idrive.records import PoseRecord


class YawUnwrapper:
    def __init__(self) -> None:
        self.value: float | None = None
        self._last: float | None = None

    def update(self, yaw_deg: float) -> float:
        if self._last is None or self.value is None:
            self.value = yaw_deg
        else:
            d = (yaw_deg - self._last + 180.0) % 360.0 - 180.0
            self.value += d
        self._last = yaw_deg
        return self.value


def mount_offset_world(m: PrismMount, yaw: float, pitch: float, roll: float) -> tuple[float, float, float]:
    """The mount vector in the local grid: R_z(yaw) R_y(pitch) R_x(roll) (radians)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    y1 = cr * m.y_m - sr * m.z_m
    z1 = sr * m.y_m + cr * m.z_m
    x2 = cp * m.x_m + sp * z1
    z2 = -sp * m.x_m + cp * z1
    cy, sy = math.cos(yaw), math.sin(yaw)
    return cy * x2 - sy * y1, sy * x2 + cy * y1, z2


class PoseEstimator:
    def __init__(self, mount: PrismMount, yaw_offset_deg: float = 0.0) -> None:
        self.mount = mount
        self.yaw_offset_deg = yaw_offset_deg
        self.heading = YawUnwrapper()
        self.roll_deg = 0.0
        self.pitch_deg = 0.0
        self.last: PoseRecord | None = None

    def on_imu(self, msg: ImuSample) -> float:
        self.roll_deg, self.pitch_deg = msg.roll_deg, msg.pitch_deg
        return self.heading.update(msg.yaw_deg + self.yaw_offset_deg)

    def on_fix(self, msg: PrismFix) -> PoseRecord | None:
        if self.heading.value is None:
            return None
        if not msg.valid or msg.quality == 0:
            last = self.last
            self.last = PoseRecord(msg.t, last.x_m if last else 0.0, last.y_m if last else 0.0,
                                   last.z_m if last else 0.0, self.heading.value, self.roll_deg,
                                   self.pitch_deg, valid=False)
            return self.last
        ox, oy, oz = mount_offset_world(
            self.mount, math.radians(self.heading.value), math.radians(self.pitch_deg), math.radians(self.roll_deg)
        )
        self.last = PoseRecord(msg.t, msg.x_m - ox, msg.y_m - oy, msg.z_m - oz, self.heading.value,
                               self.roll_deg, self.pitch_deg)
        return self.last
