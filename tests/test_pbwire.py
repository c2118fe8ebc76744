"""The protobuf encoding of the recorder: valid, self-contained schemas, checked against the
``protobuf`` package's own parser, and encoders and decoders that agree with it, value for value."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.messages import ActuatorState, DeviceFault, ImuSample, PrismFix, RawFrame, SlideTelemetry
from idrive.control.records import (
    EstimateRecord,
    FaultRecord,
    LogRecord,
    PoseRecord,
    PowerRecord,
    RecorderState,
    StatusRecord,
)
from idrive.recording import foxproto, pbcodec, pbwire
from idrive.recording.codec import precision_for

descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
from google.protobuf import descriptor_pool, message_factory  # noqa: E402
from google.protobuf.json_format import MessageToDict  # noqa: E402


def message_class(schema: bytes, name: str) -> Any:
    """The message class protobuf builds from ``schema`` alone (a fresh pool: nothing else to lean on)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


TYPES = [ImuSample, RawFrame, SlideTelemetry, ActuatorState, PrismFix, EstimateRecord, PowerRecord, StatusRecord,
         PoseRecord, FaultRecord, DeviceFault, LogRecord, RecorderState]
finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e6, max_value=1e6)
any_float = st.floats(width=64)
text = st.text(max_size=20)


def _value(hint: Any, f32: bool) -> st.SearchStrategy[Any]:
    opt = pbcodec._optional(hint)
    if opt is not None:
        return st.none() | _value(opt, f32)
    if hint is float:
        return st.floats(width=32) if f32 else any_float
    if hint is int:
        return st.integers(-(2**62), 2**62)
    if hint is bool:
        return st.booleans()
    if hint is bytes:
        return st.binary(max_size=200)
    if hint is str:
        return text
    if getattr(hint, "__origin__", None) is tuple:
        (arg, _e) = hint.__args__
        return st.lists(text if arg is str else any_float, max_size=4).map(tuple)
    if getattr(hint, "__origin__", None) is dict:
        (_k, arg) = hint.__args__
        return st.dictionaries(text, text if arg is str else any_float, max_size=4)
    raise AssertionError(hint)


def instances(cls: type) -> st.SearchStrategy[Any]:
    import typing

    hints = typing.get_type_hints(cls)
    return st.builds(cls, **{f.name: _value(hints[f.name], pbcodec.is_float32(cls.__name__, f.name))
                             for f in dataclasses.fields(cls)})


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return bool(a == b)


def expected(cls: type, m: Any) -> dict[str, Any]:
    """What the encoding keeps of ``m``: float32 fields as float32, doubles on their grid (``pbcodec.quantize``)."""
    out = {}
    for f in dataclasses.fields(cls):
        v = getattr(m, f.name)
        if isinstance(v, float):
            if pbcodec.is_float32(cls.__name__, f.name):
                v = struct.unpack("<f", struct.pack("<f", v))[0]
            elif (nd := precision_for(cls.__name__, f.name)) is not None:
                v = pbcodec.quantize(v, nd)
        out[f.name] = v
    return out


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_and_the_protobuf_package_reads_the_same(cls: type, data: st.DataObject) -> None:
    m = data.draw(instances(cls))
    codec = pbcodec.proto_codec_for(cls)
    assert codec is not None
    wire = codec.dump(m)
    want = expected(cls, m)
    # our decoder, by the schema in the file, back to the dataclass
    back = pbcodec.to_dataclass(cls, pbwire.decode(pbwire.parse_descriptor_set(codec.schema), codec.schema_name, wire))
    for name, v in want.items():
        assert _same(getattr(back, name), v), (name, getattr(back, name), v)
    # protobuf's own parser, from the embedded schema only
    pm = message_class(codec.schema, codec.schema_name).FromString(wire)
    for name, v in want.items():
        if v is None:
            assert not pm.HasField(name), name
            continue
        got = getattr(pm, name)
        got = tuple(got) if isinstance(v, tuple) else dict(got) if isinstance(v, dict) else got
        assert _same(got, v), (name, got, v)


def test_the_quantization_keeps_the_json_precision() -> None:
    for nd in (1, 3, 4, 5, 6, 7):
        step = 10.0**-nd
        for x in (0.1, -123.456789, 1234.5678912, 7e-7, 1e5 + 0.123456789):
            assert abs(pbcodec.quantize(x, nd) - x) <= step / 2, (nd, x)
    assert pbcodec.quantize(1e300, 4) == 1e300  # past its grid: exact
    assert math.isnan(pbcodec.quantize(math.nan, 4)) and pbcodec.quantize(math.inf, 4) == math.inf


def test_float32_fields_are_the_sensor_values() -> None:
    v = struct.unpack("<f", struct.pack("<f", 0.123456789))[0]
    m = ImuSample(1.0, "imu", 350.0, v, -v, v, -v, v, 9.80665, -v, v)
    codec = pbcodec.proto_codec_for(ImuSample)
    assert codec is not None
    pm = message_class(codec.schema, codec.schema_name).FromString(codec.dump(m))
    assert pm.pitch_deg == v and pm.rate_y == -v and pm.yaw_deg == 350.0
    assert len(codec.dump(m)) == 9 + 5 + 9 * 5  # t, "imu", nine float32 with their tags


def test_a_dict_of_floats_is_a_map_protobuf_reads_as_one() -> None:
    """A fault's measured values: ``map<string, double>`` as protoc writes it (a ``ValuesEntry`` marked
    map_entry), so protobuf (and Foxglove) read a map, values exact and in the dict's order."""
    codec = pbcodec.proto_codec_for(FaultRecord)
    assert codec is not None
    m = FaultRecord(12.5, "imu", "imu: no data for 0.30 s", "RUNNING", {"age_s": 0.30000000000000004, "bound_s": 0.2},
                    "stale_imu", "pause", 12.2, 0.25)  # 0.25: on the 1 µs grid, so it comes back equal
    wire = codec.dump(m)
    cls = message_class(codec.schema, codec.schema_name)
    assert cls.DESCRIPTOR.fields_by_name["values"].message_type.GetOptions().map_entry
    pm = cls.FromString(wire)
    assert dict(pm.values) == {"age_s": 0.30000000000000004, "bound_s": 0.2} and pm.cause == "stale_imu"
    ours = pbwire.decode(pbwire.parse_descriptor_set(codec.schema), codec.schema_name, wire)
    assert list(ours["values"].items()) == [("age_s", 0.30000000000000004), ("bound_s", 0.2)]
    assert pbcodec.to_dataclass(FaultRecord, ours) == m
    empty = pbcodec.to_dataclass(FaultRecord, pbwire.decode(pbwire.parse_descriptor_set(codec.schema),
                                                            codec.schema_name, codec.dump(FaultRecord(1.0, "a", "b",
                                                                                                      "IDLE"))))
    assert empty.values == {}


def test_a_map_entry_without_its_key_or_value_reads_as_their_defaults() -> None:
    """Another writer may leave out a zero value (proto3 does): the entry reads as protobuf reads it."""
    codec = pbcodec.proto_codec_for(FaultRecord)
    assert codec is not None
    entry = pbwire.length_delimited(1, b"k")  # key "k", value 0.0 left out
    wire = codec.dump(FaultRecord(1.0, "a", "b", "IDLE")) + pbwire.length_delimited(5, entry)
    assert dict(message_class(codec.schema, codec.schema_name).FromString(wire).values) == {"k": 0.0}
    assert pbwire.decode(pbwire.parse_descriptor_set(codec.schema), codec.schema_name, wire)["values"] == {"k": 0.0}


def test_a_dict_of_another_kind_has_no_protobuf_form() -> None:
    @dataclasses.dataclass(frozen=True)
    class Odd:
        t: float
        counts: dict[str, int]

    assert pbcodec.proto_codec_for(Odd) is None


FOXGLOVE = ["PoseInFrame", "FrameTransform", "LocationFix", "Log", "GeoJSON"]


@pytest.mark.parametrize("name", FOXGLOVE)
def test_foxglove_schemas_match_foxglove_schemas_protobuf(name: str) -> None:
    """Same message names, field numbers, types and nested types as Foxglove's own .proto files."""
    fsp = pytest.importorskip("foxglove_schemas_protobuf")
    import importlib

    official = importlib.import_module(f"{fsp.__name__}.{name}_pb2")
    ours = pbwire.parse_descriptor_set(foxproto.schema_bytes(f"foxglove.{name}"))

    def walk(desc: Any) -> None:
        mine = ours[desc.full_name]
        for f in desc.fields:
            if f.number not in mine.fields:
                assert name == "LocationFix" and f.number > 7, (desc.full_name, f.name)  # the fields we fill: 1-7
                continue
            g = mine.fields[f.number]
            assert (g.name, g.type) == (f.name, f.type), (desc.full_name, f.name)
            if f.message_type is not None:
                assert g.type_name == "." + f.message_type.full_name
                walk(f.message_type)
            if f.enum_type is not None:
                assert g.type_name == "." + f.enum_type.full_name

    walk(getattr(official, name).DESCRIPTOR)


@settings(max_examples=80, deadline=None)
@given(ns=st.integers(0, 2**62), v=st.tuples(*[finite] * 7))
def test_pose_and_transform_read_by_protobuf(ns: int, v: tuple[float, ...]) -> None:
    for fn, name in ((foxproto.pose_in_frame, "foxglove.PoseInFrame"), (foxproto.frame_transform,
                                                                        "foxglove.FrameTransform")):
        wire = fn(ns, v)
        pm = message_class(foxproto.schema_bytes(name), name).FromString(wire)
        d = MessageToDict(pm, preserving_proto_field_name=True)
        assert pm.timestamp.seconds == ns // 10**9 and pm.timestamp.nanos == ns % 10**9
        pos = pm.pose.position if name.endswith("PoseInFrame") else pm.translation
        rot = pm.pose.orientation if name.endswith("PoseInFrame") else pm.rotation
        for got, want, nd in ((pos.x, v[0], 5), (pos.y, v[1], 5), (pos.z, v[2], 5), (rot.x, v[3], 7),
                              (rot.w, v[6], 7)):
            assert got == pbcodec.quantize(want, nd) and abs(got - want) <= 0.5 * 10.0**-nd
        ours = pbwire.decode(pbwire.parse_descriptor_set(foxproto.schema_bytes(name)), name, wire)
        assert ours["timestamp"] == {"seconds": ns // 10**9, "nanos": ns % 10**9}
        assert d["timestamp"]  # protobuf's JSON view has it too


def test_log_and_geojson_read_by_protobuf() -> None:
    wire = foxproto.log(1_750_000_000_123_456_789, 3, 'operator_note note="soil wet"', "idrive.test", "", 0)
    pm = message_class(foxproto.schema_bytes("foxglove.Log"), "foxglove.Log").FromString(wire)
    assert (pm.timestamp.seconds, pm.timestamp.nanos) == (1_750_000_000, 123_456_789)
    assert (pm.level, pm.message, pm.name, pm.file, pm.line) == (3, 'operator_note note="soil wet"', "idrive.test",
                                                                 "", 0)
    assert pm.DESCRIPTOR.fields_by_name["level"].enum_type.values_by_number[3].name == "WARNING"
    ours = pbwire.decode(pbwire.parse_descriptor_set(foxproto.schema_bytes("foxglove.Log")), "foxglove.Log", wire)
    assert set(ours) == {"timestamp", "level", "message", "name", "file", "line"}  # the empty ones too, as in JSON
    line = message_class(foxproto.schema_bytes("foxglove.Log"), "foxglove.Log").FromString(
        foxproto.log(0, 4, "x", "n", "/a/b.py", 2**32 - 1))
    assert line.line == 2**32 - 1 and line.file == "/a/b.py"
    doc = '{"type":"FeatureCollection","features":[]}'
    g = message_class(foxproto.schema_bytes("foxglove.GeoJSON"), "foxglove.GeoJSON").FromString(foxproto.geojson(doc))
    assert g.geojson == doc


def test_location_fix_read_by_protobuf() -> None:
    wire = foxproto.location_fix(1_750_000_000_123_456_789, 50.1, 8.2, 101.5, 4e-6, "prism")
    pm = message_class(foxproto.schema_bytes("foxglove.LocationFix"), "foxglove.LocationFix").FromString(wire)
    assert (pm.latitude, pm.longitude, pm.altitude, pm.frame_id) == (50.1, 8.2, 101.5, "prism")
    assert list(pm.position_covariance) == [4e-6, 0, 0, 0, 4e-6, 0, 0, 0, 4e-6] and pm.position_covariance_type == 2


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=64))
def test_bad_bytes_are_a_wire_error_never_a_crash(data: bytes) -> None:
    codec = pbcodec.proto_codec_for(ImuSample)
    assert codec is not None
    schemas = pbwire.parse_descriptor_set(codec.schema)
    try:
        pbwire.decode(schemas, codec.schema_name, data)
    except pbwire.WireError:
        pass
    except UnicodeDecodeError:
        pass
