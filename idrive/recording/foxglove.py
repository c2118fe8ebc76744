"""Small pydantic models of the Foxglove well-known schemas the recorder writes.

Foxglove recognises a JSON channel as a Log, pose or fix only by the schema *name*
(``foxglove.Log``...), so the names here are exact. No Python package ships these as JSON Schemas
(libraries.md §1), so the models are written here and their output is checked against Foxglove's
published schemas in ``tests/test_recorder_foxglove.py`` (copies in ``tests/data/foxglove``).

Conventions: time is ``{"sec", "nsec"}``; enums are integers; the local grid is ENU with the
robot's ``base_link`` x forward, y left, z up, so the quaternion is the usual yaw-pitch-roll one.
"""

from __future__ import annotations

import json
import math
from typing import Any

from pydantic import BaseModel, Field

from idrive.control.records import LogRecord, PoseRecord
from idrive.recording import geo

WORLD_FRAME = "world"  # the total station's local grid
ROBOT_FRAME = "base_link"  # the frame's reference point


class Time(BaseModel):
    sec: int = Field(ge=0)
    nsec: int = Field(ge=0, le=999_999_999)

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


class Vector3(BaseModel):
    x: float
    y: float
    z: float


class Quaternion(BaseModel):
    x: float
    y: float
    z: float
    w: float

    @classmethod
    def from_euler_deg(cls, yaw: float, pitch: float, roll: float) -> Quaternion:
        """Z-Y-X (yaw, pitch, roll) intrinsic rotation, as the pose estimator applies it."""
        cy, sy = math.cos(math.radians(yaw) / 2), math.sin(math.radians(yaw) / 2)
        cp, sp = math.cos(math.radians(pitch) / 2), math.sin(math.radians(pitch) / 2)
        cr, sr = math.cos(math.radians(roll) / 2), math.sin(math.radians(roll) / 2)
        return cls(
            x=sr * cp * cy - cr * sp * sy,
            y=cr * sp * cy + sr * cp * sy,
            z=cr * cp * sy - sr * sp * cy,
            w=cr * cp * cy + sr * sp * sy,
        )

    def yaw_deg(self) -> float:
        return math.degrees(math.atan2(2 * (self.w * self.z + self.x * self.y), 1 - 2 * (self.y**2 + self.z**2)))


class Pose(BaseModel):
    position: Vector3
    orientation: Quaternion


class Log(BaseModel):
    """foxglove.Log: level 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL (0 unknown)."""

    timestamp: Time
    level: int = Field(ge=0, le=5)
    message: str
    name: str
    file: str
    line: int = Field(ge=0)


class PoseInFrame(BaseModel):
    timestamp: Time
    frame_id: str
    pose: Pose


class FrameTransform(BaseModel):
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class LocationFix(BaseModel):
    """foxglove.LocationFix. Covariance is ENU, row-major; type 2 = diagonal known."""

    timestamp: Time
    frame_id: str
    latitude: float
    longitude: float
    altitude: float
    position_covariance: list[float] = Field(min_length=9, max_length=9)
    position_covariance_type: int = Field(ge=0, le=3)


class GeoJSON(BaseModel):
    """foxglove.GeoJSON: a GeoJSON document as a string (coordinates ``[lon, lat]``, WGS84)."""

    geojson: str


MODELS: dict[str, type[BaseModel]] = {
    "foxglove.Log": Log,
    "foxglove.PoseInFrame": PoseInFrame,
    "foxglove.FrameTransform": FrameTransform,
    "foxglove.LocationFix": LocationFix,
    "foxglove.GeoJSON": GeoJSON,
}


def schema_bytes(name: str) -> bytes:
    """The JSON Schema registered in the MCAP file under the exact Foxglove name."""
    schema: dict[str, Any] = MODELS[name].model_json_schema()
    schema["title"] = name
    return json.dumps(schema, separators=(",", ":")).encode()


LEVELS = {"debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "critical": 5, "fatal": 5, "exception": 4}


def _kv(value: Any) -> str:
    """A field's value in the message: bare when it is one word, else JSON-quoted, so ``k=v`` pairs parse back."""
    text = str(value)
    if text and not any(c.isspace() or c in '="' for c in text):
        return text
    return json.dumps(text, ensure_ascii=False)


LINE_MAX = 2**32 - 1  # foxglove.Log's line is a uint32 (a fixed32 in protobuf)


def _line(value: Any) -> int:
    """A source line number, 0 when there is none that fits (a field called ``line`` that is not one)."""
    try:
        n = int(value or 0)
    except (TypeError, ValueError):
        return 0
    return n if 0 <= n <= LINE_MAX else 0


def log_fields(rec: LogRecord, name: str = "idrive") -> tuple[int, str, str, str, int]:
    """(level, message, name, file, line) of the event as foxglove.Log has them, in either encoding: the
    event, then its fields as ``key=value`` (a value with spaces in double quotes, JSON-escaped)."""
    extra = " ".join(f"{k}={_kv(v)}" for k, v in rec.fields.items() if k not in ("logger", "file", "line"))
    return (LEVELS.get(rec.level.lower(), 0), f"{rec.event} {extra}".strip(), str(rec.fields.get("logger", name)),
            str(rec.fields.get("file", "")), _line(rec.fields.get("line", 0)))


def log_message(rec: LogRecord, unix_ns: int, name: str = "idrive") -> Log:
    """foxglove.Log of the event, for the JSON encoding and the live view (``log_fields``)."""
    level, message, logger, file, line = log_fields(rec, name)
    return Log(timestamp=Time.from_ns(unix_ns), level=level, message=message, name=logger, file=file, line=line)


def _pose(p: PoseRecord) -> Pose:
    """Rounded to 0.01 mm and 1e-7 (a thousandth of a degree's worth): far below the prism's ±4 mm,
    and it halves the size of the two busiest topics (this is display data; the raw IMU and
    prism messages are recorded at full precision)."""
    q = Quaternion.from_euler_deg(p.heading_deg, p.pitch_deg, p.roll_deg)
    return Pose(position=Vector3(x=round(p.x_m, 5), y=round(p.y_m, 5), z=round(p.z_m, 5)),
                orientation=Quaternion(x=round(q.x, 7), y=round(q.y, 7), z=round(q.z, 7), w=round(q.w, 7)))


def pose_in_frame(p: PoseRecord, unix_ns: int) -> PoseInFrame:
    return PoseInFrame(timestamp=Time.from_ns(unix_ns), frame_id=WORLD_FRAME, pose=_pose(p))


def frame_transform(p: PoseRecord, unix_ns: int) -> FrameTransform:
    pose = _pose(p)
    return FrameTransform(timestamp=Time.from_ns(unix_ns), parent_frame_id=WORLD_FRAME, child_frame_id=ROBOT_FRAME,
                          translation=pose.position, rotation=pose.orientation)


def location_fix(x_m: float, y_m: float, z_m: float, sigma_m: float, origin: geo.Origin | tuple[float, ...],
                 unix_ns: int, frame_id: str = "prism") -> LocationFix:
    """A local-grid fix as a geo fix, through the grid's ``geo_origin`` (``idrive.recording.geo``: the
    grid as the origin's tangent plane, rotated by its heading, on the WGS84 ellipsoid).

    Only used when the grid is geo-referenced; a bare local grid has no latitude to give. The
    covariance is isotropic, so it is the same in the grid and in ENU."""
    o = geo.origin_of(origin)
    assert o is not None
    lat, lon, alt = geo.grid_to_geodetic(x_m, y_m, z_m, o)
    var = sigma_m * sigma_m
    return LocationFix(timestamp=Time.from_ns(unix_ns), frame_id=frame_id, latitude=lat, longitude=lon,
                       altitude=alt, position_covariance=[var, 0, 0, 0, var, 0, 0, 0, var],
                       position_covariance_type=2)
