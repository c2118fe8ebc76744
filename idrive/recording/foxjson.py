"""The Foxglove pose and transform JSON the recorder writes at the IMU's rate, without pydantic.

``/pose`` (foxglove.PoseInFrame) comes with every IMU sample, 200 a second at full rates, and
``/tf`` with a tenth of them: building the pydantic models of ``idrive.recording.foxglove`` and
dumping them took about a tenth of the daemon's time. These functions write the same
JSON text (the models' field order, the same rounding, ``tests/test_foxjson.py`` compares them)
with one format each. The models stay the schema's source and the reference.
"""

from __future__ import annotations

import math

from idrive.control.records import PoseRecord
from idrive.recording.foxglove import ROBOT_FRAME, WORLD_FRAME

_RAD = math.pi / 360.0  # degrees to half-angle radians

# Position to 0.01 mm, the quaternion to 1e-7, as ``foxglove._pose`` rounds them (``%.Nf`` rounds
# correctly, as ``round`` does: the same values, in one format call).
_POSE = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"' + WORLD_FRAME + '","pose":{"position":'
         '{"x":%.5f,"y":%.5f,"z":%.5f},"orientation":{"x":%.7f,"y":%.7f,"z":%.7f,"w":%.7f}}}')
_TF = ('{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"' + WORLD_FRAME + '","child_frame_id":"'
       + ROBOT_FRAME + '","translation":{"x":%.5f,"y":%.5f,"z":%.5f},"rotation":{"x":%.7f,"y":%.7f,"z":%.7f,'
       '"w":%.7f}}')


def pose_values(p: PoseRecord) -> tuple[float, float, float, float, float, float, float]:
    """Position and the Z-Y-X quaternion (``foxglove.Quaternion.from_euler_deg``), not yet rounded."""
    hy, hp, hr = p.heading_deg * _RAD, p.pitch_deg * _RAD, p.roll_deg * _RAD
    cy, sy = math.cos(hy), math.sin(hy)
    cp, sp = math.cos(hp), math.sin(hp)
    cr, sr = math.cos(hr), math.sin(hr)
    return (p.x_m, p.y_m, p.z_m, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def pose_in_frame_json(ns: int, v: tuple[float, ...]) -> bytes:
    return (_POSE % (ns // 1_000_000_000, ns % 1_000_000_000, *v)).encode()


def frame_transform_json(ns: int, v: tuple[float, ...]) -> bytes:
    return (_TF % (ns // 1_000_000_000, ns % 1_000_000_000, *v)).encode()
