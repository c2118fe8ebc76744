"""Guidance lines from a farm's files: GeoJSON (RFC 7946) and ISO 11783-10 TaskData (ISOXML).

Both come from outside the project, so each is bounded and checked before anything is fitted: the
size, the XML (no document type, so no entity expansion), the coordinate system (GeoJSON is WGS84
longitude, latitude by definition; a file that names another CRS is refused, not guessed at), every
coordinate's range. A bad file is an ``InputError`` naming the file and the line (feature or
guidance pattern) at fault.

ISOXML is read through the ``isoxml`` package (the ISO 11783-10 schema as xsdata classes, v3 and v4),
so attribute names and enumerations come from the schema and not from a hand-kept table. Guidance
patterns (``GGP``/``GPN``) of type AB (1) and curve (3) give their ``LSG`` line string's points; an
A+ pattern (a point and a heading, no end) and pivots and spirals are refused by name, because a row
needs both ends.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from idrive.errors import InputError

MAX_BYTES = 16 * 1024 * 1024  # a farm's TaskData with its guidance lines is kB to a few MB
MAX_LINES = 1000  # rows in one field step (its bound); more is not a field the robot works
MAX_POINTS = 100_000  # points in one line
WGS84_CRS = ("urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:OGC::CRS84", "EPSG:4326", "urn:ogc:def:crs:EPSG::4326")


@dataclass(frozen=True)
class GeoLine:
    """One line from the file: its name (as the file calls it), WGS84 points (lat, lon, height or
    None) in the file's order."""

    name: str
    points: tuple[tuple[float, float, float | None], ...]


def _read_bytes(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise InputError(str(path), ["file not found"]) from None
    except OSError as exc:
        raise InputError(str(path), [f"cannot read: {exc}"]) from None
    if len(raw) > MAX_BYTES:
        raise InputError(str(path), [f"larger than {MAX_BYTES // (1024 * 1024)} MiB: not a field's lines"])
    return raw


def _point(src: str, where: str, lat: Any, lon: Any, alt: Any = None) -> tuple[float, float, float | None]:
    try:
        la, lo = float(lat), float(lon)
        h = None if alt is None else float(alt)
    except (TypeError, ValueError):
        raise InputError(src, [f"{where}: a coordinate is not a number (got {lat!r}, {lon!r})"]) from None
    if not (math.isfinite(la) and math.isfinite(lo) and (h is None or math.isfinite(h))):
        raise InputError(src, [f"{where}: a coordinate is not finite"])
    if not (-90.0 <= la <= 90.0 and -180.0 <= lo <= 180.0):
        raise InputError(src, [f"{where}: latitude {la} / longitude {lo} out of range: not WGS84 degrees "
                               "(a projected CRS's metres?)"])
    return la, lo, h


def read_lines(path: str | Path) -> tuple[str, list[GeoLine]]:
    """The file's kind (``geojson`` or ``isoxml``) and its lines. A folder is a TaskData folder
    (``TASKDATA.XML`` inside, as a terminal's USB stick has it); a ``.zip`` is one zipped, as farm
    software exports it."""
    p = Path(path)
    if p.suffix.lower() == ".zip":
        return "isoxml", read_isoxml(_from_zip(p), f"{p}:TASKDATA.XML")
    if p.is_dir():
        found = [c for c in p.iterdir() if c.name.upper() == "TASKDATA.XML"]
        if not found:
            raise InputError(str(p), ["a folder without TASKDATA.XML: not an ISOXML TaskData folder"])
        p = found[0]
    raw = _read_bytes(p)
    head = raw.lstrip()[:1]
    if head in (b"{", b"["):
        return "geojson", read_geojson(raw, str(p))
    if head == b"<":
        return "isoxml", read_isoxml(raw, str(p))
    raise InputError(str(p), ["neither GeoJSON (a JSON object) nor ISOXML (XML): not a field's lines"])


def _from_zip(p: Path) -> bytes:
    """``TASKDATA.XML`` from a zip (at its top or in one folder), read no further than ``MAX_BYTES``."""
    import zipfile

    try:
        with zipfile.ZipFile(p) as z:
            names = [n for n in z.namelist() if n.upper().rsplit("/", 1)[-1] == "TASKDATA.XML" and n.count("/") <= 1]
            if not names:
                raise InputError(str(p), ["a zip without TASKDATA.XML: not an ISOXML TaskData export"])
            with z.open(sorted(names, key=len)[0]) as f:
                raw = f.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise InputError(str(p), ["file not found"]) from None
    except (zipfile.BadZipFile, OSError, RuntimeError) as exc:
        raise InputError(str(p), [f"not a readable zip: {exc}"]) from None
    if len(raw) > MAX_BYTES:
        raise InputError(str(p), [f"TASKDATA.XML larger than {MAX_BYTES // (1024 * 1024)} MiB: not a field's lines"])
    return raw


# ---- GeoJSON -------------------------------------------------------------------------------------
def _crs_name(doc: dict[str, Any]) -> str | None:
    crs = doc.get("crs")
    if crs is None:
        return None
    props = crs.get("properties", {}) if isinstance(crs, dict) else {}
    return str(props.get("name", crs)) if isinstance(props, dict) else str(crs)


def read_geojson(raw: bytes, src: str) -> list[GeoLine]:
    """LineStrings of a FeatureCollection (or one Feature, or a bare LineString), WGS84 [lon, lat(, h)]."""
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(src, [f"not JSON: {exc}"]) from None
    if not isinstance(doc, dict) or "type" not in doc:
        raise InputError(src, ["not GeoJSON: a JSON object with a \"type\" expected"])
    crs = _crs_name(doc)
    if crs is not None and not any(crs.upper().endswith(c.upper()) for c in WGS84_CRS):
        raise InputError(src, [f"crs: {crs} is not WGS84; RFC 7946 GeoJSON is WGS84 longitude, latitude "
                               "(re-export it as EPSG:4326)"])
    kind = doc["type"]
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise InputError(src, ["features: a list expected"])
    elif kind == "Feature":
        features = [doc]
    else:
        features = [{"type": "Feature", "geometry": doc, "properties": {}}]
    if any(isinstance(f, dict) and (f.get("properties") or {}).get("kind") == "row" for f in features):
        # our own export: its rows, not the worked spans beside them
        features = [f for f in features if (f.get("properties") or {}).get("kind") == "row"]
    lines: list[GeoLine] = []
    for i, f in enumerate(features):
        if not isinstance(f, dict):
            raise InputError(src, [f"features.{i}: an object expected"])
        props = f.get("properties") or {}
        name = str(props.get("name") or props.get("id") or f.get("id") or f"features.{i}")
        geom = f.get("geometry") or {}
        gtype = geom.get("type") if isinstance(geom, dict) else None
        if gtype in ("Point", "MultiPoint", "Polygon", "MultiPolygon"):
            continue  # a boundary or a marker beside the rows: not a row
        if gtype != "LineString":
            raise InputError(src, [f"features.{i} ({name}): geometry {gtype!r}: only LineString rows are read "
                                   "(split a MultiLineString into one feature per row)"])
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or len(coords) < 2 or len(coords) > MAX_POINTS:
            raise InputError(src, [f"features.{i} ({name}): coordinates: 2 to {MAX_POINTS} positions expected"])
        pts = []
        for k, c in enumerate(coords):
            if not isinstance(c, list) or not 2 <= len(c) <= 3:
                raise InputError(src, [f"features.{i} ({name}): coordinates.{k}: [lon, lat] or [lon, lat, h]"])
            pts.append(_point(src, f"features.{i} ({name}) coordinates.{k}", c[1], c[0], c[2] if len(c) > 2 else None))
        lines.append(GeoLine(name, tuple(pts)))
        if len(lines) > MAX_LINES:
            raise InputError(src, [f"more than {MAX_LINES} lines: not one field"])
    if not lines:
        raise InputError(src, ["no LineString features: no rows in this file"])
    return lines


# ---- ISOXML --------------------------------------------------------------------------------------
GPN_TYPES = {1: "AB", 2: "A+", 3: "curve", 4: "pivot", 5: "spiral"}


def _enum_int(value: Any) -> int | None:
    v = getattr(value, "value", value)
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def read_isoxml(raw: bytes, src: str) -> list[GeoLine]:
    """The guidance lines of every partfield's guidance groups (``PFD``/``GGP``/``GPN``/``LSG``/``PNT``)."""
    head = raw[:4096].upper()
    if b"<!DOCTYPE" in head or b"<!ENTITY" in raw.upper():
        raise InputError(src, ["XML with a document type or entities: refused (TaskData has none)"])
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(src, ["not UTF-8 XML: ISOXML TaskData is UTF-8"]) from None
    if "ISO11783_TaskData" not in text[:4096]:
        raise InputError(src, ["not ISOXML: no ISO11783_TaskData root element"])
    from isoxml.util.isoxml_io import isoxml_from_text  # the schema's classes: loaded only for ISOXML

    try:
        task_data = isoxml_from_text(text)
    except Exception as exc:  # xsdata raises its own parser errors and lxml's, with the place
        raise InputError(src, [f"not valid ISOXML TaskData: {str(exc)[:200]}"]) from None
    lines: list[GeoLine] = []
    for pfd in getattr(task_data, "partfields", None) or []:
        for ggp in getattr(pfd, "guidance_groups", None) or []:
            for gpn in getattr(ggp, "guidance_patterns", None) or []:
                lines.append(_pattern_line(src, pfd, gpn))
                if len(lines) > MAX_LINES:
                    raise InputError(src, [f"more than {MAX_LINES} guidance lines: not one field"])
    if not lines:
        raise InputError(src, ["no guidance lines (no PFD/GGP/GPN in the TaskData): nothing to make rows of"])
    return lines


def _pattern_line(src: str, pfd: Any, gpn: Any) -> GeoLine:
    name = str(gpn.designator or gpn.id)
    where = f"{pfd.id}/{gpn.id} ({name})"
    kind = _enum_int(gpn.type)
    label = GPN_TYPES.get(kind or 0, str(kind))
    if kind not in (1, 3):
        raise InputError(src, [f"{where}: a guidance pattern of type {label}: only AB lines and straight "
                               "curves make rows (a row needs both of its ends)"])
    lsgs = gpn.line_strings or []
    if not lsgs:
        raise InputError(src, [f"{where}: no line string (LSG)"])
    pts = []
    for k, pnt in enumerate(lsgs[0].points or []):
        pts.append(_point(src, f"{where} PNT {k}", pnt.north, pnt.east, getattr(pnt, "up", None)))
    if len(pts) < 2 or len(pts) > MAX_POINTS:
        raise InputError(src, [f"{where}: 2 to {MAX_POINTS} points expected, got {len(pts)}"])
    return GeoLine(name, tuple((la, lo, None if h is None else h / 1000.0) for la, lo, h in pts))
