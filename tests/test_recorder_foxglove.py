"""idrive.recording.foxglove's models against Foxglove's published JSON Schemas (tests/data/foxglove)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from idrive.control.records import LogRecord, PoseRecord
from idrive.recording import foxglove

jsonschema = pytest.importorskip("jsonschema")
DATA = Path(__file__).parent / "data" / "foxglove"
NS = 1_750_000_012_345_678_901


def upstream(name: str) -> dict:
    return json.loads((DATA / f"{name}.json").read_text())


def valid(name: str, obj: foxglove.BaseModel) -> None:
    jsonschema.validate(json.loads(obj.model_dump_json()), upstream(name))


def test_messages_validate_against_the_published_schemas() -> None:
    pose = PoseRecord(12.3, 1.5, -0.25, 0.01, 135.0, 1.2, -0.4)
    valid("PoseInFrame", foxglove.pose_in_frame(pose, NS))
    valid("FrameTransform", foxglove.frame_transform(pose, NS))
    valid("Log", foxglove.log_message(LogRecord(1.0, "warning", "listener_failed", {"topic": "/x"}), NS))
    valid("LocationFix", foxglove.location_fix(3.0, 4.0, 0.5, 0.004, (52.0, 4.9, 10.0), NS))
    valid("GeoJSON", foxglove.GeoJSON(geojson='{"type":"FeatureCollection","features":[]}'))


def test_names_are_exact_and_invalid_values_are_caught() -> None:
    for name in foxglove.MODELS:
        assert json.loads(foxglove.schema_bytes(name))["title"] == name
        assert upstream(name.split(".")[1])["title"] == name
    bad = json.loads(foxglove.log_message(LogRecord(1.0, "info", "x"), NS).model_dump_json())
    bad["level"] = 9
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, upstream("Log"))


def test_quaternion_and_geo_conversion() -> None:
    q = foxglove.Quaternion.from_euler_deg(135.0, 0.0, 0.0)
    assert q.yaw_deg() == pytest.approx(135.0)
    assert q.x**2 + q.y**2 + q.z**2 + q.w**2 == pytest.approx(1.0)
    # a thousandth of a degree of latitude at the equator is 110.574 m on WGS84 (not the sphere's 111.32 m)
    fix = foxglove.location_fix(0.0, 110.574, 0.0, 0.004, (0.0, 0.0, 0.0), NS)
    assert fix.latitude == pytest.approx(0.001, abs=2e-8) and fix.longitude == pytest.approx(0.0, abs=1e-12)
    assert foxglove.log_message(LogRecord(1.0, "error", "boom"), NS).level == 4


def test_log_fields_parse_back_from_the_message() -> None:
    """foxglove.Log has one message string: ``event k=v k="v w"``; every value comes back whole."""
    import re

    from hypothesis import given, settings
    from hypothesis import strategies as st

    keys = st.from_regex(r"[a-z][a-z_]{0,11}", fullmatch=True).filter(lambda k: k not in ("logger", "file", "line"))

    @settings(max_examples=300, deadline=None)
    @given(st.dictionaries(keys, st.text(max_size=40), max_size=6))
    def check(fields: dict[str, str]) -> None:
        msg = foxglove.log_message(LogRecord(1.0, "info", "estop", fields), NS).message
        assert msg.split(" ")[0] == "estop"
        back = {k: json.loads(v) if v.startswith('"') else v
                for k, v in re.findall(r'(\w+)=("(?:[^"\\]|\\.)*"|\S*)', msg[len("estop"):])}
        assert back == fields

    check()


def test_a_recordings_own_schemas_say_nan_is_written_as_null() -> None:
    """The codec writes NaN as null (JSON has no NaN); the schema in the file says so, so a checker accepts it."""
    from idrive.control.records import PowerStatus
    from idrive.recording.codec import codec_for

    codec = codec_for(PowerStatus)
    schema = json.loads(codec.schema)
    nan = float("nan")
    msg = PowerStatus(1.0, 24.9, 0.8, 19.9, 0.0, 0.0, nan, False, nan, nan, 0.0, nan, nan, nan, 0)
    data = json.loads(codec.dump(msg))
    assert data["soc"] is None and data["autonomy_h"] is None
    jsonschema.Draft202012Validator(schema).validate(data)
    assert schema["properties"]["soc"]["type"] == ["number", "null"]
    back = codec.load(codec.dump(msg))
    assert back.volts == 24.9 and back.soc != back.soc  # NaN again
