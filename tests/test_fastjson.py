"""The compiled JSON encoders write what the pydantic serializers write, value for value."""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import typing
import warnings
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal import messages as hm
from idrive.control import records as rc
from idrive.control.records import PoseRecord
from idrive.recording import foxglove, foxjson
from idrive.recording.codec import codec_for
from idrive.recording.fastjson import NonFinite

TYPES = [hm.SlideTelemetry, hm.ActuatorState, hm.ImuSample, hm.PrismFix, hm.LinkState, hm.SlideCommand,
         hm.ActuatorCommand, hm.RawFrame, hm.SimTruth, rc.PoseRecord, rc.EstimateRecord, rc.PowerRecord,
         rc.StrokeRecord, rc.StatusRecord, rc.RecorderState, rc.LegRecord]
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.floats(-1e4, 1e4)
TEXT = st.text(max_size=12)


def _strategy(hint: Any) -> st.SearchStrategy[Any]:
    if hint is float:
        return FLOATS
    if hint is int:
        return st.integers(-(2**40), 2**40)
    if hint is bool:
        return st.booleans()
    if hint is str:
        return TEXT
    if hint is bytes:
        return st.binary(max_size=40)
    args = typing.get_args(hint)
    if type(None) in args:
        return st.none() | _strategy(next(a for a in args if a is not type(None)))
    if typing.get_origin(hint) is tuple:
        return st.lists(_strategy(args[0]), max_size=4).map(tuple)
    raise AssertionError(hint)


def _instances(cls: type) -> st.SearchStrategy[Any]:
    hints = typing.get_type_hints(cls)
    return st.builds(cls, **{f.name: _strategy(hints[f.name]) for f in dataclasses.fields(cls)})


def _refuse(name: str) -> Any:
    raise AssertionError(f"{name} is not JSON")


def _bytes(v: str) -> bytes:
    return base64.b64decode(v.replace("-", "+").replace("_", "/"))  # pydantic writes the URL-safe alphabet


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return (bool(a == b) and type(a) is type(b)) or (isinstance(a, int | float) and isinstance(b, int | float)
                                                    and float(a) == float(b))


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_every_plain_type_is_compiled(cls: type) -> None:
    assert hasattr(codec_for(cls).dump, "fast"), f"{cls.__name__} fell back to pydantic"


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60)
@given(data=st.data())
def test_compiled_matches_pydantic(cls: type, data: st.DataObject) -> None:
    m = data.draw(_instances(cls))
    dump = codec_for(cls).dump
    try:
        fast = dump.fast(m)  # type: ignore[attr-defined]
    except NonFinite:  # a NaN or an infinity: the message goes to pydantic, which writes null
        fast = dump(m)
        assert fast == dump.reference(m)  # type: ignore[attr-defined]
    ref = dump.reference(m)  # type: ignore[attr-defined]
    a, b = json.loads(fast, parse_constant=_refuse), json.loads(ref)  # strict JSON: NaN and infinities are null
    if cls is hm.RawFrame:
        assert _bytes(a.pop("data")) == _bytes(b.pop("data")) == m.data
    assert list(a) == list(b) and _same(a, b), (fast, ref)


def test_odd_values_fall_back_to_pydantic() -> None:
    m = hm.SlideTelemetry(1.0, "slide", 2.0, 0.5, 0.0, 1.0, 1.0, 24.0)  # type: ignore[arg-type]  # a float count
    codec = codec_for(hm.SlideTelemetry)
    with pytest.raises(TypeError):
        codec.dump.fast(m)  # type: ignore[attr-defined]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pydantic warns about the float, and writes it
        assert codec.dump(m) == codec.dump.reference(m)  # type: ignore[attr-defined]


def test_bytes_are_standard_base64_and_load_back() -> None:
    m = hm.RawFrame(1.0, "imu", "rx", b"\xf8\xff\xfe\x00")
    codec = codec_for(hm.RawFrame)
    data = codec.dump(m)
    assert json.loads(data)["data"] == base64.b64encode(m.data).decode() == "+P/+AA=="
    assert codec.load(data) == m


@settings(max_examples=200)
@given(x=st.floats(-1e5, 1e5), y=st.floats(-1e5, 1e5), z=st.floats(-100, 100), h=st.floats(-1e4, 1e4),
       r=st.floats(-90, 90), p=st.floats(-90, 90), ns=st.integers(0, 2**62))
def test_pose_json_matches_the_models(x: float, y: float, z: float, h: float, r: float, p: float, ns: int) -> None:
    rec = PoseRecord(1.0, x, y, z, h, r, p)
    v = foxjson.pose_values(rec)
    model = foxglove.pose_in_frame(rec, ns).model_dump_json()
    assert json.loads(foxjson.pose_in_frame_json(ns, v)) == json.loads(model)
    assert json.loads(foxjson.frame_transform_json(ns, v)) == json.loads(
        foxglove.frame_transform(rec, ns).model_dump_json())
