"""The fused pose: prism fixes (5–20 Hz) interpolated to IMU time (50–400 Hz), with the IMU's yaw,
and the lever arm of the high prism corrected with roll and pitch — what the paper did offline in
Matlab, online.

The prism sits high on the frame (0.8 m): 5° of roll moves it 7 cm sideways. The reference point
is the prism minus the mount vector rotated by yaw, pitch and roll. IMU samples wait for the next
fix so the prism position at each IMU time is interpolated, not extrapolated: the pose topic runs
at the IMU's rate, one prism period behind.
"""

from __future__ import annotations

import math
from collections import deque

from hal.config import PrismMount
from hal.messages import ImuSample, PrismFix
from idrive.control.records import PoseRecord

MAX_BUFFER = 2000  # IMU samples held while waiting for a fix (10 s at 200 Hz)


class YawUnwrapper:
    def __init__(self) -> None:
        self.value: float | None = None
        self._last: float | None = None

    def update(self, yaw_deg: float) -> float:
        if self._last is None or self.value is None:
            self.value = yaw_deg
        else:
            self.value += (yaw_deg - self._last + 180.0) % 360.0 - 180.0
        self._last = yaw_deg
        return self.value


class PoseEstimator:
    """Feed IMU samples and prism fixes in time order; both return the poses that became ready."""

    def __init__(self, mount: PrismMount, yaw_offset_deg: float = 0.0, max_gap_s: float = 1.0) -> None:
        self.mount = mount
        self.yaw_offset_deg = yaw_offset_deg
        self.max_gap_s = max_gap_s
        self.heading = YawUnwrapper()
        self.roll_deg = 0.0
        self.pitch_deg = 0.0
        self.last: PoseRecord | None = None
        self._fix: PrismFix | None = None  # the last valid fix
        self._pending: deque[tuple[float, float, float, float]] = deque(maxlen=MAX_BUFFER)

    def on_imu(self, msg: ImuSample) -> float:
        """Returns the unwrapped heading now (for control); the pose for this sample comes later."""
        heading = self.heading.update(msg.yaw_deg + self.yaw_offset_deg)
        self.roll_deg, self.pitch_deg = msg.roll_deg, msg.pitch_deg
        self._pending.append((msg.t, heading, msg.pitch_deg, msg.roll_deg))
        return heading

    def _pose(self, t: float, x: float, y: float, z: float, heading: float, pitch: float, roll: float,
              valid: bool = True) -> PoseRecord:
        ox, oy, oz = self.mount.offset_world(math.radians(heading), math.radians(pitch), math.radians(roll))
        return PoseRecord(t, x - ox, y - oy, z - oz, heading, roll, pitch, valid)

    def on_fix(self, msg: PrismFix) -> list[PoseRecord]:
        """Poses for every IMU sample up to this fix, interpolated between the last two fixes."""
        out: list[PoseRecord] = []
        prev = self._fix
        if not msg.valid or msg.quality == 0:
            # no position: the samples get an invalid pose holding the last one, never a stale "fresh" one
            last = self.last
            while self._pending and self._pending[0][0] <= msg.t:
                t, h, p, r = self._pending.popleft()
                out.append(PoseRecord(t, last.x_m if last else math.nan, last.y_m if last else math.nan,
                                      last.z_m if last else math.nan, h, r, p, valid=False))
            self._fix = None
        else:
            gap_ok = prev is not None and msg.t - prev.t <= self.max_gap_s and msg.t > prev.t
            while self._pending and self._pending[0][0] <= msg.t:
                t, h, p, r = self._pending.popleft()
                if gap_ok and prev is not None and t >= prev.t:
                    f = (t - prev.t) / (msg.t - prev.t)
                    x = prev.x_m + f * (msg.x_m - prev.x_m)
                    y = prev.y_m + f * (msg.y_m - prev.y_m)
                    z = prev.z_m + f * (msg.z_m - prev.z_m)
                    out.append(self._pose(t, x, y, z, h, p, r))
                else:  # no usable previous fix (start, or after a gap): hold this one
                    out.append(self._pose(t, msg.x_m, msg.y_m, msg.z_m, h, p, r))
            self._fix = msg
        if out:
            self.last = out[-1]
        return out
