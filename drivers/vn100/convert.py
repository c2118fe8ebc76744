"""VN-100 (NED, body x fwd / y right / z down) -> HAL convention (ENU-like, body x fwd / y left / z up).

The VN-100 reports 3-2-1 Euler angles of its body (FRD) with respect to North-East-Down, yaw
clockwise from (magnetic) north.  ``hal.messages.ImuSample`` wants yaw counter-clockwise from the
local grid's x axis, and the daemon rotates with R_z(yaw) R_y(pitch) R_x(roll) in a z-up frame
(``idrive.control.pose``).  With T = diag(1, -1, -1), which maps both FRD -> FLU and NED -> North-West-Up,
R_hal = T R_ned T, and T R_z(a) T = R_z(-a), T R_y(a) T = R_y(-a), T R_x(a) T = R_x(a).  So:

* yaw   = -yaw_ned + yaw_offset  (wrapped to (-180, 180]); yaw_offset turns north into the
  total station's grid x axis (and absorbs the magnetic declination / mounting yaw);
* pitch = -pitch_ned  (VN-100: nose up positive; HAL R_y about the left axis: nose down positive);
* roll  = +roll_ned   (both: right side down positive);
* rates and accelerations: (x, y, z)_hal = (x, -y, -z)_vn.  At rest the VN-100's accel reads
  z = -9.81 (specific force, up is -z); the HAL sample then reads accel_z = +9.81.
"""

from __future__ import annotations

import math


def wrap_deg(a: float) -> float:
    """Angle in degrees wrapped to (-180, 180]."""
    r = math.fmod(a, 360.0)
    if r <= -180.0:
        r += 360.0
    elif r > 180.0:
        r -= 360.0
    return r


def attitude_to_hal(yaw_ned: float, pitch_ned: float, roll_ned: float,
                    yaw_offset_deg: float = 0.0) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees, VN-100 NED -> HAL."""
    return wrap_deg(yaw_offset_deg - yaw_ned), -pitch_ned, roll_ned


def body_to_hal(v: tuple[float, ...]) -> tuple[float, float, float]:
    """A body vector (rate or acceleration) FRD -> FLU."""
    return v[0], -v[1], -v[2]
