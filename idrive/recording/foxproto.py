"""Foxglove's own schemas in protobuf, and the Foxglove messages the recorder writes in that encoding.

``/pose`` (foxglove.PoseInFrame) and ``/tf`` (foxglove.FrameTransform) in the protobuf encoding
(``[recorder] encoding = "protobuf"``): the same messages as ``idrive.recording.foxjson`` writes in
JSON, with the same precision (position 0.01 mm, quaternion 1e-7, here on binary grids of 2^-17 m
and 2^-24, finer than those), in one ``struct.pack`` each; ``/log`` (foxglove.Log, the journal) and
``/field/rows`` (foxglove.GeoJSON, the rows on the map) with the same values as their JSON models in
``idrive.recording.foxglove``. The schemas are Foxglove's (``foxglove/PoseInFrame.proto`` ... as the
``foxglove-schemas-protobuf`` package has them; ``tests/test_pbwire.py`` compares field by field) with
``google/protobuf/timestamp.proto``, each set self-contained. ``foxglove.LocationFix`` carries the fields
this recorder fills (1-7).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from idrive.recording import pbwire as pw
from idrive.recording.foxglove import ROBOT_FRAME, WORLD_FRAME
from idrive.recording.pbcodec import grid

_F = pw.Field
TIMESTAMP = pw.ProtoFile("google/protobuf/timestamp.proto", "google.protobuf", (
    pw.Msg("Timestamp", (_F("seconds", 1, pw.INT64), _F("nanos", 2, pw.INT32))),))
VECTOR3 = pw.ProtoFile("foxglove/Vector3.proto", "foxglove", (
    pw.Msg("Vector3", (_F("x", 1, pw.DOUBLE), _F("y", 2, pw.DOUBLE), _F("z", 3, pw.DOUBLE))),))
QUATERNION = pw.ProtoFile("foxglove/Quaternion.proto", "foxglove", (
    pw.Msg("Quaternion", (_F("x", 1, pw.DOUBLE), _F("y", 2, pw.DOUBLE), _F("z", 3, pw.DOUBLE),
                          _F("w", 4, pw.DOUBLE))),))
POSE = pw.ProtoFile("foxglove/Pose.proto", "foxglove", (
    pw.Msg("Pose", (_F("position", 1, pw.MESSAGE, ".foxglove.Vector3"),
                    _F("orientation", 2, pw.MESSAGE, ".foxglove.Quaternion"))),), (QUATERNION, VECTOR3))
POSE_IN_FRAME = pw.ProtoFile("foxglove/PoseInFrame.proto", "foxglove", (
    pw.Msg("PoseInFrame", (_F("timestamp", 1, pw.MESSAGE, ".google.protobuf.Timestamp"),
                           _F("frame_id", 2, pw.STRING), _F("pose", 3, pw.MESSAGE, ".foxglove.Pose"))),),
    (POSE, TIMESTAMP))
FRAME_TRANSFORM = pw.ProtoFile("foxglove/FrameTransform.proto", "foxglove", (
    pw.Msg("FrameTransform", (_F("timestamp", 1, pw.MESSAGE, ".google.protobuf.Timestamp"),
                              _F("parent_frame_id", 2, pw.STRING), _F("child_frame_id", 3, pw.STRING),
                              _F("translation", 4, pw.MESSAGE, ".foxglove.Vector3"),
                              _F("rotation", 5, pw.MESSAGE, ".foxglove.Quaternion"))),),
    (QUATERNION, VECTOR3, TIMESTAMP))
LOCATION_FIX = pw.ProtoFile("foxglove/LocationFix.proto", "foxglove", (
    pw.Msg("LocationFix", (_F("latitude", 1, pw.DOUBLE), _F("longitude", 2, pw.DOUBLE), _F("altitude", 3, pw.DOUBLE),
                           _F("position_covariance", 4, pw.DOUBLE, repeated=True, packed=True),
                           _F("position_covariance_type", 5, pw.ENUM, ".foxglove.LocationFix.PositionCovarianceType"),
                           _F("timestamp", 6, pw.MESSAGE, ".google.protobuf.Timestamp"),
                           _F("frame_id", 7, pw.STRING)),
           (pw.Enum("PositionCovarianceType", (("UNKNOWN", 0), ("APPROXIMATED", 1), ("DIAGONAL_KNOWN", 2),
                                               ("KNOWN", 3))),)),), (TIMESTAMP,))

LOG = pw.ProtoFile("foxglove/Log.proto", "foxglove", (
    pw.Msg("Log", (_F("timestamp", 1, pw.MESSAGE, ".google.protobuf.Timestamp"),
                   _F("level", 2, pw.ENUM, ".foxglove.Log.Level"), _F("message", 3, pw.STRING),
                   _F("name", 4, pw.STRING), _F("file", 5, pw.STRING), _F("line", 6, pw.FIXED32)),
           (pw.Enum("Level", (("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4),
                              ("FATAL", 5))),)),), (TIMESTAMP,))
GEOJSON = pw.ProtoFile("foxglove/GeoJSON.proto", "foxglove", (pw.Msg("GeoJSON", (_F("geojson", 1, pw.STRING),)),))

SCHEMAS: dict[str, pw.ProtoFile] = {"foxglove.PoseInFrame": POSE_IN_FRAME, "foxglove.FrameTransform": FRAME_TRANSFORM,
                                    "foxglove.LocationFix": LOCATION_FIX, "foxglove.Log": LOG,
                                    "foxglove.GeoJSON": GEOJSON}
_SETS: dict[str, bytes] = {}


def schema_bytes(name: str) -> bytes:
    """The FileDescriptorSet of Foxglove's ``name`` (``foxglove.PoseInFrame``...)."""
    b = _SETS.get(name)
    if b is None:
        b = _SETS[name] = pw.descriptor_set(SCHEMAS[name])
    return b


_PC = grid(5)[0]  # position: 0.01 mm -> 2^-17 m
_QC = grid(7)[0]  # quaternion: 1e-7 -> 2^-24


_SECONDS: dict[int, bytes] = {}


def _varint(n: int) -> bytes:
    """A varint of ``0 <= n < 2**35`` (nanoseconds of a second, Unix seconds), without a loop."""
    if n < 1 << 14:
        return bytes((n,)) if n < 0x80 else bytes(((n & 0x7F) | 0x80, n >> 7))
    if n < 1 << 21:
        return bytes(((n & 0x7F) | 0x80, ((n >> 7) & 0x7F) | 0x80, n >> 14))
    if n < 1 << 28:
        return bytes(((n & 0x7F) | 0x80, ((n >> 7) & 0x7F) | 0x80, ((n >> 14) & 0x7F) | 0x80, n >> 21))
    if n < 1 << 35:
        return bytes(((n & 0x7F) | 0x80, ((n >> 7) & 0x7F) | 0x80, ((n >> 14) & 0x7F) | 0x80,
                      ((n >> 21) & 0x7F) | 0x80, n >> 28))
    return pw.varint(n)


def _time(ns: int) -> bytes:
    """google.protobuf.Timestamp as field 1 (seconds' varint cached: it changes once a second)."""
    sec, nsec = divmod(ns, 1_000_000_000)
    head = _SECONDS.get(sec)
    if head is None:
        if len(_SECONDS) > 64:
            _SECONDS.clear()
        head = _SECONDS[sec] = b"\x08" + pw.varint(sec) + b"\x10"
    body = head + _varint(nsec)
    return b"\x0a" + bytes((len(body),)) + body


# Position and quaternion on their grids, ``(v + C) - C``: positions under 10^10 m, quaternion components
# under 1 (NaN and infinities pass through the arithmetic unchanged).
_WORLD = pw.length_delimited(2, WORLD_FRAME.encode())
_PARENT_CHILD = _WORLD + pw.length_delimited(3, ROBOT_FRAME.encode())
_POSE = struct.Struct("<BBBdBdBdBBBdBdBdBd")  # Pose: position (27 bytes), orientation (36 bytes)
_TF = struct.Struct("<BBBdBdBdBBBdBdBdBd")


def pose_in_frame(ns: int, v: tuple[float, ...]) -> bytes:
    """foxglove.PoseInFrame of ``foxjson.pose_values``' position and quaternion at ``ns`` (Unix ns)."""
    x, y, z, qx, qy, qz, qw = v
    pc, qc = _PC, _QC
    return _time(ns) + _WORLD + b"\x1a\x43" + _POSE.pack(
        0x0a, 27, 0x09, (x + pc) - pc, 0x11, (y + pc) - pc, 0x19, (z + pc) - pc,
        0x12, 36, 0x09, (qx + qc) - qc, 0x11, (qy + qc) - qc, 0x19, (qz + qc) - qc, 0x21, (qw + qc) - qc)


def frame_transform(ns: int, v: tuple[float, ...]) -> bytes:
    """foxglove.FrameTransform world -> robot, the same values."""
    x, y, z, qx, qy, qz, qw = v
    pc, qc = _PC, _QC
    return _time(ns) + _PARENT_CHILD + _TF.pack(
        0x22, 27, 0x09, (x + pc) - pc, 0x11, (y + pc) - pc, 0x19, (z + pc) - pc,
        0x2a, 36, 0x09, (qx + qc) - qc, 0x11, (qy + qc) - qc, 0x19, (qz + qc) - qc, 0x21, (qw + qc) - qc)


def location_fix(ns: int, lat: float, lon: float, alt: float, var: float, frame_id: str) -> bytes:
    """foxglove.LocationFix with an isotropic covariance (type DIAGONAL_KNOWN), as ``foxglove.location_fix``."""
    cov = (var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var)
    return (struct.pack("<BdBdBd", 0x09, lat, 0x11, lon, 0x19, alt) + b"\x22\x48" + struct.pack("<9d", *cov)
            + b"\x28\x02" + b"\x32" + _time(ns)[1:] + pw.length_delimited(7, frame_id.encode()))


_LINE = struct.Struct("<BI")


def log(ns: int, level: int, message: str, name: str, file: str, line: int) -> bytes:
    """foxglove.Log (``foxglove.log_fields``' values). Every field is written, the empty ones too, so that a
    reader gets the same keys as from a JSON recording (proto3 would let it leave them out)."""
    return (_time(ns) + b"\x10" + pw.varint(level) + pw.length_delimited(3, message.encode("utf-8", "replace"))
            + pw.length_delimited(4, name.encode("utf-8", "replace"))
            + pw.length_delimited(5, file.encode("utf-8", "replace"))
            + _LINE.pack(0x35, line))


def geojson(doc: str) -> bytes:
    """foxglove.GeoJSON: the document as its one string."""
    return pw.length_delimited(1, doc.encode("utf-8"))


@dataclass(frozen=True)
class FoxProto:
    """A Foxglove schema in protobuf, as the recorder's queue names it (the JSON ones are plain names)."""

    name: str


POSE_PB = FoxProto("foxglove.PoseInFrame")
TF_PB = FoxProto("foxglove.FrameTransform")
LOCATION_PB = FoxProto("foxglove.LocationFix")
LOG_PB = FoxProto("foxglove.Log")
GEOJSON_PB = FoxProto("foxglove.GeoJSON")
