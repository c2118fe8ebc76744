"""The map: ``[field] geo_origin`` ties the grid to WGS84; recordings carry LocationFix and the rows.

The conversion (``idrive.recording.geo``: the grid as the origin's tangent plane, rotated by its
heading, through ECEF on the WGS84 ellipsoid) is checked against ``pymap3d``'s own ENU conversion,
and a recording of ``configs/missions/field.toml`` is read back: one LocationFix per prism fix, each
mapping back onto the fix's grid position within 1 cm (it is micrometres).
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from idrive.bench.simulate import simulate
from idrive.config import ROOT, load_config
from idrive.control.mission import load_mission
from idrive.control.nav import row_line
from idrive.control.supervisor import MissionFinished
from idrive.errors import InputError
from idrive.recording import geo

FOXGLOVE = Path(__file__).parent / "data" / "foxglove"
ORIGIN = {"lat": 48.137, "lon": 11.575, "alt": 520.0, "heading_deg": 20.0}

lats = st.floats(-89.0, 89.0)
lons = st.floats(-180.0, 180.0)
headings = st.floats(-360.0, 360.0)
grid = st.floats(-2000.0, 2000.0)


def independent_grid(lat: float, lon: float, alt: float, o: dict[str, float]) -> tuple[float, float, float]:
    """pymap3d's ENU at the origin, turned into the grid by the origin's heading (grid +y at that bearing)."""
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, o["lat"], o["lon"], o["alt"])
    h = math.radians(o["heading_deg"])
    return e * math.cos(h) - n * math.sin(h), e * math.sin(h) + n * math.cos(h), u


@settings(max_examples=300, deadline=None)
@given(lats, lons, st.floats(-500, 9000), headings, grid, grid, st.floats(-50, 50))
def test_grid_to_geodetic_agrees_with_pymap3d_and_round_trips(lat0: float, lon0: float, alt0: float, heading: float,
                                                             x: float, y: float, z: float) -> None:
    o = geo.Origin(lat0, lon0, alt0, heading)
    lat, lon, alt = geo.grid_to_geodetic(x, y, z, o)
    back = geo.geodetic_to_grid(lat, lon, alt, o)
    assert max(abs(a - b) for a, b in zip(back, (x, y, z), strict=True)) < 1e-6  # a micrometre
    other = independent_grid(lat, lon, alt, o._asdict() | {"heading_deg": heading})
    assert max(abs(a - b) for a, b in zip(other, (x, y, z), strict=True)) < 1e-5


def test_the_heading_is_the_bearing_of_grid_north() -> None:
    # heading 0: the grid is east-north-up; 90: grid +y points east, +x south
    lat, lon, _ = geo.grid_to_geodetic(0.0, 100.0, 0.0, geo.Origin(45.0, 7.0, 0.0, 0.0))
    assert lat > 45.0 and lon == pytest.approx(7.0, abs=1e-12)
    e, n, _u = pymap3d.geodetic2enu(*geo.grid_to_geodetic(0.0, 100.0, 0.0, geo.Origin(45.0, 7.0, 0.0, 90.0)),
                                    45.0, 7.0, 0.0)
    assert (e, n) == (pytest.approx(100.0, abs=1e-6), pytest.approx(0.0, abs=1e-6))
    e, n, _u = pymap3d.geodetic2enu(*geo.grid_to_geodetic(100.0, 0.0, 0.0, geo.Origin(45.0, 7.0, 0.0, 90.0)),
                                    45.0, 7.0, 0.0)
    assert (e, n) == (pytest.approx(0.0, abs=1e-6), pytest.approx(-100.0, abs=1e-6))


@pytest.mark.parametrize(("origin", "says"), [
    ({"lat": 91.0, "lon": 0.0}, "field.geo_origin.lat"),
    ({"lat": 45.0, "lon": 200.0}, "field.geo_origin.lon"),
    ({"lat": 45.0, "lon": 7.0, "heading_deg": math.nan}, "field.geo_origin.heading_deg"),
    ({"lat": 45.0, "lon": 7.0, "alt": math.inf}, "field.geo_origin.alt"),
    ({"lat": "45", "lon": 7.0}, "field.geo_origin.lat"),
    ({"lon": 7.0}, "field.geo_origin.lat"),
    ({"lat": 45.0, "lon": 7.0, "height": 3.0}, "field.geo_origin.height"),
])
def test_a_bad_geo_origin_is_refused_naming_the_field(origin: dict[str, Any], says: str) -> None:
    with pytest.raises(InputError) as exc:
        load_config(None, {"field.geo_origin": origin})
    assert any(says in e for e in exc.value.errors), exc.value.errors


def _messages(path: Path, topics: set[str]) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, str]]:
    """(topic -> [(publish ns, the payload as JSON, whatever its encoding)], topic -> schema name)."""
    from idrive.review.payload import Decoder

    dec = Decoder()
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    schemas: dict[str, str] = {}
    with path.open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=list(topics)):
            assert schema is not None
            schemas[channel.topic] = schema.name
            out[channel.topic].append((msg.publish_time, dec.as_json(channel, msg.data, schema)))
    return out, schemas


@pytest.fixture(scope="module")
def field_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """40 simulated seconds of configs/missions/field.toml with a geo_origin (the whole field is hours)."""
    path = tmp_path_factory.mktemp("geo") / "field.mcap"
    cfg = load_config(None, {"field.geo_origin": ORIGIN})
    mission = load_mission(ROOT / "configs" / "missions" / "field.toml", cfg.robot.stroke_m)

    async def stop(_sup: Any) -> None:
        await asyncio.sleep(40.0)
        raise MissionFinished

    simulate(cfg, mission, log_path=str(path), extra_tasks=[stop])
    return path


def test_a_field_recording_holds_a_location_fix_per_prism_fix_mapping_back_within_a_cm(field_recording: Path) -> None:
    got, schemas = _messages(field_recording, {"/position/fix", "/position/location"})
    assert schemas["/position/location"] == "foxglove.LocationFix"
    fixes = {t: m for t, m in got["/position/fix"] if m["valid"]}
    locs = dict(got["/position/location"])
    assert len(fixes) >= 150  # 5 Hz for 40 s
    assert set(locs) == set(fixes)  # one for one: the prism's rate, the prism's times
    ts = sorted(locs)
    rate = (len(ts) - 1) / ((ts[-1] - ts[0]) / 1e9)
    assert rate == pytest.approx(5.0, rel=0.02)
    upstream = json.loads((FOXGLOVE / "LocationFix.json").read_text())
    worst = 0.0
    for t, loc in locs.items():
        jsonschema.validate(loc, upstream)
        x, y, z = independent_grid(loc["latitude"], loc["longitude"], loc["altitude"], ORIGIN)
        f = fixes[t]
        worst = max(worst, math.hypot(x - f["x_m"], y - f["y_m"]), abs(z - f["z_m"]))
    assert worst < 0.01, worst  # the brief: within 1 cm; fix x/y are rounded to 0.1 mm in the file
    assert worst < 2e-4


def test_the_field_rows_are_latched_geojson_on_the_grid(field_recording: Path) -> None:
    got, schemas = _messages(field_recording, {"/field/rows", "/mission"})
    assert schemas["/field/rows"] == "foxglove.GeoJSON"
    assert len(got["/field/rows"]) == 1 and len(got["/mission"]) == 1
    t_rows, msg = got["/field/rows"][0]
    assert t_rows == got["/mission"][0][0]  # as the mission starts
    jsonschema.validate(msg, json.loads((FOXGLOVE / "GeoJSON.json").read_text()))
    doc = json.loads(msg["geojson"])
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 6
    mission = load_mission(ROOT / "configs" / "missions" / "field.toml", 1.12)
    assert mission.field is not None
    for feat in doc["features"]:
        r = feat["properties"]["row"]
        (lon0, lat0), (lon1, lat1) = feat["geometry"]["coordinates"]
        line = row_line(mission.field, r, 1)
        x0, y0, _ = independent_grid(lat0, lon0, 0.0, ORIGIN)
        x1, y1, _ = independent_grid(lat1, lon1, 0.0, ORIGIN)
        assert math.hypot(x0 - line.ox, y0 - line.oy) < 0.01
        h = math.radians(line.heading_deg)
        assert math.hypot(x1 - (line.ox + 30 * math.cos(h)), y1 - (line.oy + 30 * math.sin(h))) < 0.01


def test_without_a_geo_origin_there_is_no_map(tmp_path: Path) -> None:
    cfg = load_config(None)
    mission = load_mission(ROOT / "configs" / "missions" / "field.toml", cfg.robot.stroke_m)
    path = tmp_path / "bare.mcap"

    async def stop(_sup: Any) -> None:
        await asyncio.sleep(3.0)
        raise MissionFinished

    simulate(cfg, mission, log_path=str(path), extra_tasks=[stop])
    with path.open("rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/position/fix" in topics and "/mission" in topics
    assert not {"/position/location", "/field/rows"} & topics


def test_the_rows_open_every_later_file_of_a_rotated_recording(tmp_path: Path) -> None:
    from hal.clock import Clock
    from hal.messages import PrismFix
    from idrive.bus import Bus
    from idrive.control.records import TOPIC_MISSION, MissionRecord
    from idrive.recording.recorder import Recorder

    mission = load_mission(ROOT / "configs" / "missions" / "field.toml", 1.12)

    async def main() -> list[Path]:
        rec = Recorder.for_run(tmp_path / "r.mcap", clock=Clock(wall_epoch=1.75e9), flush_s=0.01,
                               geo_origin=ORIGIN)
        bus = Bus()
        rec.attach(bus, logs=False)
        rec.start()
        try:
            bus.publish(TOPIC_MISSION, MissionRecord(0.1, mission.name, 1, mission.model_dump_json()))
            for i in range(3):
                bus.publish("/position/fix", PrismFix(0.2 + i, "position", 1.0 * i, 2.0, 0.8, 3, 0.004))
                await asyncio.sleep(0)
                rec.rotate()
        finally:
            rec.close()
        return rec.files

    files = asyncio.run(main())
    assert len(files) == 4
    for path in files:
        got, _ = _messages(path, {"/field/rows", "/position/location"})
        assert len(got["/field/rows"]) == 1, path  # once in each file, however it began
    assert sum(len(_messages(p, {"/position/location"})[0]["/position/location"]) for p in files) == 3


def test_simulate_takes_the_origin_from_its_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from idrive.cli import main

    cfg = tmp_path / "geo.toml"
    cfg.write_text((ROOT / "configs" / "sim.toml").read_text()
                   + "\n[field]\ngeo_origin = { lat = 48.137, lon = 11.575, alt = 520.0, heading_deg = 20.0 }\n")
    mission = tmp_path / "row.toml"
    mission.write_text('name = "short row"\n[field]\norigin = [0.0, 0.0]\nheading_deg = 90.0\n'
                       '[[steps]]\nmaneuver = "row"\nlength_m = 1.0\n')
    log = tmp_path / "run.mcap"
    assert main(["simulate", str(mission), "--config", str(cfg), "--log", str(log), "--json"]) == 0
    capsys.readouterr()
    got, schemas = _messages(log, {"/position/location", "/field/rows"})
    assert schemas == {"/position/location": "foxglove.LocationFix", "/field/rows": "foxglove.GeoJSON"}
    assert len(got["/position/location"]) > 20 and len(got["/field/rows"]) == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[field]\ngeo_origin = { lat = 48.1, lon = 190.0 }\n")
    assert main(["simulate", str(mission), "--config", str(bad)]) == 2
    assert "field.geo_origin.lon" in capsys.readouterr().err
