"""A farm's file -> a mission with one field step: the one entry point the command line and the
fleet share, so ``idrive field import`` and ``idrive fleet run FIELD.geojson`` fit the same rows."""

from __future__ import annotations

from pathlib import Path

from idrive.errors import InputError
from idrive.field.fit import FittedField, Limits, fit_field, mission_toml
from idrive.field.sources import read_lines
from idrive.recording.geo import Origin

FARM_SUFFIXES = (".geojson", ".json", ".xml", ".zip")


def is_farm_file(path: str | Path) -> bool:
    """A GeoJSON or ISOXML file (or a TaskData folder or zip), rather than a mission in TOML."""
    p = Path(path)
    return p.suffix.lower() in FARM_SUFFIXES or p.is_dir()


def parse_geo_origin(text: str, option: str = "--geo-origin") -> Origin:
    """``LAT,LON[,ALT[,HEADING_DEG]]``: the same four numbers as the config's ``[field] geo_origin``."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(option, [f"{text!r}: LAT,LON[,ALT[,HEADING_DEG]] in degrees and metres expected"]) from None
    if not 2 <= len(values) <= 4 or not all(v == v and abs(v) != float("inf") for v in values):
        raise InputError(option, [f"{text!r}: two to four finite numbers: LAT,LON[,ALT[,HEADING_DEG]]"])
    lat, lon = values[0], values[1]
    if not (-89.0 <= lat <= 89.0 and -180.0 <= lon <= 180.0):
        raise InputError(option, [f"{text!r}: latitude within ±89°, longitude within ±180°"])
    return Origin(lat, lon, values[2] if len(values) > 2 else 0.0, values[3] if len(values) > 3 else 0.0)


def import_field(path: str | Path, origin: Origin, limits: Limits | None = None) -> tuple[str, FittedField, str]:
    """The file's kind, the fitted field and the mission file's text."""
    kind, lines = read_lines(path)
    fitted = fit_field(lines, origin, str(path), limits or Limits())
    name = Path(path).stem or "field"
    return kind, fitted, mission_toml(fitted, name, f"{Path(path).name} ({kind})")
