"""The total station's local grid on the earth: grid metres <-> WGS84 latitude, longitude, height.

Method: the grid is a local tangent plane at the origin (``[field] geo_origin``), rotated by the
origin's ``heading_deg`` (the bearing of the grid's +y axis, clockwise from true north). A grid point
is turned into east-north-up metres at the origin, the ENU vector is rotated into earth-centred
earth-fixed (ECEF) coordinates and added to the origin's ECEF position on the WGS84 ellipsoid, and
the sum is turned back into geodetic coordinates (Bowring's iteration, converged to well under a
micrometre at field heights). No flat-earth shortcut: the round trip grid -> geodetic -> grid is
exact to micrometres anywhere a field can be (``tests/test_geo.py`` checks it, and against
``pymap3d``).

Heights are ellipsoidal; a total station's z is along the origin's plumb line, which over a field
differs from the tangent plane's "up" by far less than the prism's ±4 mm.

Pure functions; the field's rows as GeoJSON (``field_geojson``) for Foxglove's Map panel.
"""

from __future__ import annotations

import json
import math
from typing import Any, NamedTuple

A = 6_378_137.0  # WGS84 semi-major axis, m
F = 1 / 298.257223563  # WGS84 flattening
E2 = F * (2 - F)  # first eccentricity squared


class Origin(NamedTuple):
    """The grid's origin: latitude and longitude (degrees), ellipsoidal height (m), and the bearing
    of the grid's +y axis (degrees clockwise from true north)."""

    lat: float
    lon: float
    alt: float = 0.0
    heading_deg: float = 0.0


def origin_of(value: Any) -> Origin | None:
    """An ``Origin`` from the config's ``GeoOrigin``, a mapping, a 3- or 4-tuple, or None."""
    if value is None or isinstance(value, Origin):
        return value
    if isinstance(value, dict):
        return Origin(value["lat"], value["lon"], value.get("alt", 0.0), value.get("heading_deg", 0.0))
    if hasattr(value, "lat"):
        return Origin(value.lat, value.lon, value.alt, value.heading_deg)
    return Origin(*value)


def geodetic_to_ecef(lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    la, lo = math.radians(lat), math.radians(lon)
    n = A / math.sqrt(1 - E2 * math.sin(la) ** 2)
    return ((n + alt) * math.cos(la) * math.cos(lo), (n + alt) * math.cos(la) * math.sin(lo),
            (n * (1 - E2) + alt) * math.sin(la))


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Bowring's iteration from the parametric latitude; five rounds are far more than enough near the surface."""
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    lat = math.atan2(z, p * (1 - E2))
    for _ in range(5):
        n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
        h = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1 - E2 * n / (n + h)))
    n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    h = p / math.cos(lat) - n
    return math.degrees(lat), math.degrees(lon), h


def _enu_axes(o: Origin) -> tuple[tuple[float, float, float], ...]:
    """ECEF unit vectors of east, north and up at the origin."""
    la, lo = math.radians(o.lat), math.radians(o.lon)
    sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    return (-so, co, 0.0), (-sl * co, -sl * so, cl), (cl * co, cl * so, sl)


def grid_to_enu(x: float, y: float, heading_deg: float) -> tuple[float, float]:
    """Grid metres to east, north: the grid's +y is at bearing ``heading_deg``, its +x 90° clockwise of it."""
    h = math.radians(heading_deg)
    return x * math.cos(h) + y * math.sin(h), -x * math.sin(h) + y * math.cos(h)


def enu_to_grid(e: float, n: float, heading_deg: float) -> tuple[float, float]:
    h = math.radians(heading_deg)
    return e * math.cos(h) - n * math.sin(h), e * math.sin(h) + n * math.cos(h)


def grid_to_geodetic(x: float, y: float, z: float, o: Origin) -> tuple[float, float, float]:
    """A grid point (m) as latitude, longitude (degrees) and ellipsoidal height (m)."""
    e, n = grid_to_enu(x, y, o.heading_deg)
    ex, ey, ez = _enu_axes(o)
    x0, y0, z0 = geodetic_to_ecef(o.lat, o.lon, o.alt)
    return ecef_to_geodetic(x0 + e * ex[0] + n * ey[0] + z * ez[0],
                            y0 + e * ex[1] + n * ey[1] + z * ez[1],
                            z0 + e * ex[2] + n * ey[2] + z * ez[2])


def geodetic_to_grid(lat: float, lon: float, alt: float, o: Origin) -> tuple[float, float, float]:
    """The inverse of ``grid_to_geodetic``."""
    x0, y0, z0 = geodetic_to_ecef(o.lat, o.lon, o.alt)
    x1, y1, z1 = geodetic_to_ecef(lat, lon, alt)
    d = (x1 - x0, y1 - y0, z1 - z0)
    ex, ey, ez = _enu_axes(o)
    e, n, u = (sum(a * b for a, b in zip(axis, d, strict=True)) for axis in (ex, ey, ez))
    gx, gy = enu_to_grid(e, n, o.heading_deg)
    return gx, gy, u


def field_rows(mission: Any) -> list[tuple[int, tuple[float, float], tuple[float, float]]]:
    """(row, one end, the other) in the grid for every row a mission drives, in the order it first drives
    them, the ends in the field's heading (the near edge first).

    The rows are the state machine's own (``idrive.control.nav.mission_rows``): each starts and ends
    where the row controller starts and ends it, so the map shows the rows the robot drives."""
    from idrive.control.nav import row_point, row_spans

    f = getattr(mission, "field", None)
    if f is None:
        return []
    return [(r, row_point(f, r, a), row_point(f, r, b)) for r, a, b in row_spans(mission)]


def field_geojson(mission: Any, o: Origin) -> str | None:
    """The mission's rows as a GeoJSON FeatureCollection of LineStrings (``[lon, lat]``), or None: no rows."""
    rows = field_rows(mission)
    if not rows:
        return None
    features = []
    for r, start, end in rows:
        coords = []
        for x, y in (start, end):
            lat, lon, _ = grid_to_geodetic(x, y, 0.0, o)
            coords.append([round(lon, 9), round(lat, 9)])
        features.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                         "properties": {"name": f"row {r}", "row": r,
                                        "grid": [[round(v, 4) for v in start], [round(v, 4) for v in end]]}})
    return json.dumps({"type": "FeatureCollection", "features": features}, separators=(",", ":"))
