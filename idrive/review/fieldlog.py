"""What the robot did on a field, from its recording: the worked spans per row, for the farm's files.

A worked span is where the prism track ran along a row with the tool down. The track is the prism's
epochs as the estimator took them (``/nav/estimate``, one record per fix: the fix through the prism's
lever arm, which stands high and off the frame's axis, so the raw ``/position/fix`` is 20 cm beside
the row; only the fixes it used, not the ones it gated out) (``/tool/state``, the actuator's reported
position, so a commanded but unreached "lowered" does not count). Rows come from the mission the
robot accepted (``/mission``) and its row legs (``/nav/leg``), so a span belongs to the row the robot
was told to work, and its ends are the track's projection onto that row's line. Each span carries its
time, its energy (``/power``'s integral, difference of its ends) and the faults raised inside it.

The spans go out as GeoJSON (``geojson_text``: the rows as planned, ``kind = "row"``, and the worked
spans, ``kind = "worked"``) and as ISOXML (``idrive.field.isoxml_out``).
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from idrive.control.mission import Mission
from idrive.control.nav import row_line
from idrive.control.records import TOPIC_ESTIMATE, TOPIC_FAULT, TOPIC_LEG, TOPIC_MISSION, TOPIC_POWER
from idrive.errors import InputError
from idrive.recording.geo import Origin, field_rows, grid_to_geodetic
from idrive.review.logs import read_messages

TOPIC_TOOL = "/tool/state"
MIN_SPAN_M = 0.05  # shorter than this with the tool down is a dip at a row's end, not worked ground
JOIN_M = 0.05  # the tool rises with a steering spike (docs/model.md §5); spans this close are one


@dataclass
class Span:
    """One stretch of a row worked with the tool down."""

    row: int
    from_m: float  # along the row's line from the field's edge
    to_m: float
    t_start: float
    t_end: float
    energy_wh: float
    cross_track_rms_m: float
    cross_track_max_m: float
    faults: list[str] = field(default_factory=list)
    track: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t, x, y, energy Wh), decimated


@dataclass
class FieldLog:
    name: str
    mission: Mission
    spans: list[Span]
    duration_s: float
    energy_wh: float
    faults: list[str]
    wall_start_unix: float
    rows: list[tuple[int, tuple[float, float], tuple[float, float]]]


def _mission(messages: list[tuple[str, float, Any]], src: str) -> Mission:
    from idrive.control.mission import parse_mission

    recs = [m for topic, _, m in messages if topic == TOPIC_MISSION]
    if not recs:
        raise InputError(src, ["no /mission record: not the recording of a field mission"])
    mission = parse_mission(json.loads(recs[-1].mission_json), 1.12, src)
    if mission.field is None:
        raise InputError(src, [f"mission {mission.name!r} has no [field]: no rows to report"])
    return mission


def read_field_log(path: str | Path) -> FieldLog:
    """The worked spans of a recording (one pass over it, damaged spans skipped)."""
    src = str(path)
    topics = {TOPIC_MISSION, TOPIC_LEG, TOPIC_ESTIMATE, TOPIC_TOOL, TOPIC_POWER, TOPIC_FAULT}
    rec, messages = read_messages(path, topics)
    mission = _mission(messages, src)
    f = mission.field
    assert f is not None
    h = math.radians(f.heading_deg)
    hx, hy = math.cos(h), math.sin(h)
    tool = [(t, m.position_mm) for topic, t, m in messages if topic == TOPIC_TOOL]
    down_mm = 0.5 * max((p for _, p in tool), default=0.0)
    power = [(t, m.energy_wh) for topic, t, m in messages if topic == TOPIC_POWER]
    p_times = [t for t, _ in power]
    faults = [(t, f"{m.cause or m.source}: {m.reason}") for topic, t, m in messages if topic == TOPIC_FAULT]

    def energy_at(t: float) -> float:
        i = bisect.bisect_left(p_times, t)
        return power[min(i, len(power) - 1)][1] if power else 0.0

    legs: list[tuple[float, float, int]] = []
    open_leg: dict[tuple[int, int], tuple[float, int]] = {}
    for topic, t, m in messages:
        if topic == TOPIC_LEG and m.kind == "row":
            if m.event == "begin":
                open_leg[(m.step, m.leg)] = (t, m.row)
            elif (m.step, m.leg) in open_leg:
                t0, row = open_leg.pop((m.step, m.leg))
                legs.append((t0, t, row))
    end_t = messages[-1][1] if messages else 0.0
    legs += [(t0, end_t, row) for t0, row in open_leg.values()]  # cut short by the end of the file
    legs.sort()
    spans: list[Span] = []
    tool_pos = 0.0
    li = 0
    cur: list[tuple[float, float, float, float, float]] | None = None  # (t, along, cross, x, y)
    cur_row = -1

    def close() -> None:
        nonlocal cur
        if cur and len(cur) >= 2:
            al = [c[1] for c in cur]
            xt = [c[2] for c in cur]
            if max(al) - min(al) >= MIN_SPAN_M:
                t0, t1 = cur[0][0], cur[-1][0]
                step = max(1, len(cur) // 200)
                spans.append(Span(cur_row, min(al), max(al), t0, t1, energy_at(t1) - energy_at(t0),
                                  math.sqrt(sum(v * v for v in xt) / len(xt)), max(abs(v) for v in xt),
                                  [r for tf, r in faults if t0 <= tf <= t1],
                                  [(c[0], c[3], c[4], energy_at(c[0])) for c in cur[::step]]
                                  + [(t1, cur[-1][3], cur[-1][4], energy_at(t1))]))
        cur = None

    for topic, t, m in messages:
        if topic == TOPIC_TOOL:
            tool_pos = m.position_mm
            continue
        if topic != TOPIC_ESTIMATE or m.outcome != "used":
            continue
        while li < len(legs) and legs[li][1] < t:
            li += 1
        in_leg = li < len(legs) and legs[li][0] <= t <= legs[li][1]
        down = down_mm > 1.0 and tool_pos >= down_mm
        if not (in_leg and down):
            close()
            continue
        row = legs[li][2]
        if row != cur_row:
            close()
            cur_row = row
        line = row_line(f, row, 1)
        dx, dy = m.x_m - line.ox, m.y_m - line.oy
        along = dx * hx + dy * hy  # a row's line starts on the field's edge (nav.row_line)
        cross = -dx * hy + dy * hx
        if cur is None:
            cur = []
        cur.append((t, along, cross, m.x_m, m.y_m))
    close()
    spans = _joined(spans)
    meta = rec.metadata.get("idrive", {})
    return FieldLog(mission.name, mission, spans, end_t - (messages[0][1] if messages else 0.0),
                    (power[-1][1] - power[0][1]) if power else 0.0, [r for _, r in faults],
                    float(meta.get("wall_start_unix", 0.0)), field_rows(mission))


def _joined(spans: list[Span]) -> list[Span]:
    """Spans of one row that overlap or nearly touch, as one: the tool's short lifts for a steering
    stroke leave the ground worked (the frame barely moves meanwhile)."""
    out: list[Span] = []
    for s in sorted(spans, key=lambda s: (s.row, s.from_m)):
        last = out[-1] if out and out[-1].row == s.row else None
        if last is not None and s.from_m <= last.to_m + JOIN_M:
            n0, n1 = len(last.track), len(s.track)
            last.cross_track_rms_m = math.sqrt((last.cross_track_rms_m ** 2 * n0 + s.cross_track_rms_m ** 2 * n1)
                                               / max(1, n0 + n1))
            last.to_m = max(last.to_m, s.to_m)
            last.t_start, last.t_end = min(last.t_start, s.t_start), max(last.t_end, s.t_end)
            last.energy_wh += s.energy_wh
            last.cross_track_max_m = max(last.cross_track_max_m, s.cross_track_max_m)
            last.faults += [f for f in s.faults if f not in last.faults]
            last.track += s.track
        else:
            out.append(s)
    return out


def span_ends(log: FieldLog, s: Span) -> tuple[tuple[float, float], tuple[float, float]]:
    """A span's ends on its row's line, in the grid."""
    f = log.mission.field
    assert f is not None
    h = math.radians(f.heading_deg)
    line = row_line(f, s.row, 1)
    return ((line.ox + s.from_m * math.cos(h), line.oy + s.from_m * math.sin(h)),
            (line.ox + s.to_m * math.cos(h), line.oy + s.to_m * math.sin(h)))


def _lonlat(x: float, y: float, o: Origin) -> list[float]:
    lat, lon, _ = grid_to_geodetic(x, y, 0.0, o)
    return [round(lon, 9), round(lat, 9)]


def geojson_text(log: FieldLog, o: Origin) -> str:
    """The rows (``kind = "row"``, what ``idrive field import`` reads back) and the worked spans."""
    feats: list[dict[str, Any]] = []
    for r, start, end in log.rows:
        worked = [s for s in log.spans if s.row == r]
        feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [
            _lonlat(*start, o), _lonlat(*end, o)]}, "properties": {
                "name": f"row {r}", "kind": "row", "row": r,
                "worked_m": round(sum(s.to_m - s.from_m for s in worked), 3),
                "time_s": round(sum(s.t_end - s.t_start for s in worked), 2),
                "energy_wh": round(sum(s.energy_wh for s in worked), 4),
                "faults": sorted({x for s in worked for x in s.faults})}})
    for s in log.spans:
        a, b = span_ends(log, s)
        feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [
            _lonlat(*a, o), _lonlat(*b, o)]}, "properties": {
                "name": f"row {s.row} worked {s.from_m:.2f}-{s.to_m:.2f} m", "kind": "worked", "row": s.row,
                "from_m": round(s.from_m, 4), "to_m": round(s.to_m, 4), "t_start_s": round(s.t_start, 3),
                "t_end_s": round(s.t_end, 3), "duration_s": round(s.t_end - s.t_start, 3),
                "energy_wh": round(s.energy_wh, 4), "cross_track_rms_m": round(s.cross_track_rms_m, 4),
                "cross_track_max_m": round(s.cross_track_max_m, 4), "faults": s.faults,
                "track": [_lonlat(x, y, o) for _, x, y, _ in s.track]}})
    return json.dumps({"type": "FeatureCollection", "name": log.name,
                       "properties": {"mission": log.name, "duration_s": round(log.duration_s, 2),
                                      "energy_wh": round(log.energy_wh, 4), "faults": log.faults},
                       "features": feats}, separators=(",", ":"))


def write_isoxml(log: FieldLog, o: Origin, out_dir: str | Path) -> list[Path]:
    """The task as ISOXML TaskData with its time log (``idrive.field.isoxml_out``)."""
    from importlib.metadata import version

    from idrive.field.isoxml_out import LogRecord, TaskRow, TaskSpan, write_taskdata

    def latlon(x: float, y: float) -> tuple[float, float]:
        lat, lon, _ = grid_to_geodetic(x, y, 0.0, o)
        return lat, lon

    t0 = log.wall_start_unix
    rows = [TaskRow(r, latlon(*a), latlon(*b)) for r, a, b in log.rows]
    spans = [TaskSpan(s.row, t0 + s.t_start, t0 + s.t_end, s.energy_wh) for s in log.spans]
    e0 = log.spans[0].track[0][3] if log.spans and log.spans[0].track else 0.0
    records = [LogRecord(t0 + t, *latlon(x, y), True, e - e0) for s in log.spans for t, x, y, e in s.track]
    return write_taskdata(out_dir, log.name, rows, spans, records, version("idrive"))
