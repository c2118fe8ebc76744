"""The field as the coordinator sees it, and the missions it sends (pure: no network, no clock).

A field is a mission file's ``[field]`` with one ``field`` step (``configs/missions/field.toml``):
``rows`` rows of ``length_m`` in the total station's grid. Rows are numbered from the field's
origin to its left; along a row, 0 is the origin's edge (*near*) and ``length_m`` the far edge.

Every job is one mission of the form the robot already drives, so the robot's own validation and
failsafes apply to it unchanged:

- a **row** job: ``field`` step of one row in a frame whose origin is where the job takes the row up
  (its edge for the travel direction, or where the part before it stopped), ``length_m`` on to the
  along-row point to stop at (a whole row: its length; an interrupted row: where the other robot
  stopped, or from there). The robot drives to that start if it stands behind it on the row's line
  (past the edge, after a headland).
- a **headland** job: one ``headland`` step (``rows`` over) in the frame of the row just driven.

Headland cells: each edge of the field is cut into cells one row wide. A turn from row a to row b
holds the cells a..b and ``margin_rows`` either side; no cell is held by two turns at once, and a
turn does not sweep the cell of a robot standing at that edge (a robot at rest holds its own cell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError

from idrive.config.fleet import BrokerLogin
from idrive.control.mission import FieldStep, Mission, parse_mission
from idrive.errors import InputError, format_validation_error, read_toml

NEAR, FAR = 0, 1


class CoordinatorSettings(BrokerLogin):
    """``[coordinator]`` of a field file: how the swarm shares it (the broker login as a robot's, TLS too)."""

    broker: str = Field("mqtt://127.0.0.1:1883", min_length=1, max_length=300,
                        description="mqtt://host:port, or mqtts://host:port for TLS")
    topic_prefix: str = Field("idrive/fleet", min_length=1, max_length=200)
    margin_rows: int = Field(1, ge=0, le=20, description="cells held either side of a headland turn")
    min_distance_m: float = Field(1.0, ge=0, le=100, description="no row is started within this of a row "
                                  "another robot is on (centre lines)")
    robots_wait_s: float = Field(2.0, ge=0, le=600, description="real seconds to wait for robots before the "
                                 "first split")
    socket: str | None = Field(None, description="JSON-RPC status socket (default: none)")
    offline_grace_s: float = Field(15.0, ge=0, le=600, description="real seconds a robot gone offline (its last "
                                   "will) keeps its job and rows: back within them, still on its job, it goes on; "
                                   "after them its rows are handed on")


@dataclass(frozen=True)
class FieldPlan:
    name: str
    origin: tuple[float, float]
    heading_deg: float
    spacing_m: float
    rows: int
    length_m: float

    @property
    def _u(self) -> tuple[float, float]:
        h = math.radians(self.heading_deg)
        return math.cos(h), math.sin(h)

    @property
    def _n(self) -> tuple[float, float]:
        h = math.radians(self.heading_deg)
        return -math.sin(h), math.cos(h)

    def point(self, row: int, along: float) -> tuple[float, float]:
        (ux, uy), (nx, ny) = self._u, self._n
        off = row * self.spacing_m
        return self.origin[0] + nx * off + ux * along, self.origin[1] + ny * off + uy * along

    def locate(self, x: float, y: float) -> tuple[float, float]:
        """(row as a fraction, along-row distance from the near edge) of a grid point."""
        (ux, uy), (nx, ny) = self._u, self._n
        dx, dy = x - self.origin[0], y - self.origin[1]
        return (dx * nx + dy * ny) / self.spacing_m, dx * ux + dy * uy

    def row_of(self, x: float, y: float) -> int:
        return round(self.locate(x, y)[0])

    def frame(self, row: int, travel: int, from_along: float | None = None) -> dict[str, Any]:
        """The mission ``[field]`` whose row 0 is ``row``, driven in ``travel`` (+1: near to far), its origin
        where the row is taken up (default: the edge it is entered from)."""
        start = self.point(row, (0.0 if travel > 0 else self.length_m) if from_along is None else from_along)
        heading = self.heading_deg if travel > 0 else _wrap(self.heading_deg + 180.0)
        return {"origin": [round(start[0], 4), round(start[1], 4)], "heading_deg": round(heading, 4),
                "row_spacing_m": self.spacing_m}

    def row_mission(self, name: str, row: int, travel: int, to_along: float, tool: str | None = None,
                    from_along: float | None = None) -> dict[str, Any]:
        """Drive ``row`` in ``travel`` from ``from_along`` (near-edge along; default: the edge it is entered
        from) to ``to_along``. The mission's row is the field's from there: the robot drives to its start
        if it stands on the row's line behind it, and is refused anywhere else (``idrive.control.legs``)."""
        edge = 0.0 if travel > 0 else self.length_m
        frame_along = travel * (to_along - (edge if from_along is None else from_along))
        step: dict[str, Any] = {"maneuver": "field", "rows": 1, "length_m": round(max(frame_along, 0.01), 4)}
        if tool is not None:
            step["tool"] = tool
        return {"name": name, "field": self.frame(row, travel, from_along), "steps": [step]}

    def headland_mission(self, name: str, row: int, travel: int, target: int) -> dict[str, Any]:
        """From the end of ``row`` (driven in ``travel``) into ``target``: one headland step."""
        s = 1 if travel > 0 else -1  # the frame's left is the field's left when it looks along the field
        k = (target - row) * s
        if k == 0:
            raise ValueError("a headland into the same row")
        return {"name": name, "field": self.frame(row, travel),
                "steps": [{"maneuver": "headland", "side": "left" if k > 0 else "right", "rows": abs(k)}]}


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def cells_for(a: int, b: int, margin: int) -> set[int]:
    return set(range(min(a, b) - margin, max(a, b) + margin + 1))


def swept(a: int, b: int) -> set[int]:
    return set(range(min(a, b), max(a, b) + 1))


def split_rows(rows: int, starts: dict[str, int]) -> dict[str, list[int]]:
    """Contiguous blocks, one per robot, each holding the robot's own starting row, as even as the
    starts allow; a robot serpentines through its block away from its neighbours."""
    order = sorted(starts, key=lambda r: (starts[r], r))
    n = len(order)
    bounds = [round(i * rows / n) for i in range(n + 1)]
    blocks = {rid: list(range(bounds[i], bounds[i + 1])) for i, rid in enumerate(order)}
    for rid in order:  # a robot placed outside its share keeps its row, so it can start without a turn
        r = starts[rid]
        if 0 <= r < rows and r not in blocks[rid]:
            for other in blocks.values():
                if r in other:
                    other.remove(r)
            blocks[rid].append(r)
            blocks[rid].sort()
    return blocks


def covered(spans: list[tuple[float, float]], length: float, tol: float) -> bool:
    """Do the spans cover [0, length], gaps no longer than ``tol``?"""
    at = 0.0
    for lo, hi in sorted(spans):
        if lo > at + tol:
            return False
        at = max(at, hi)
    return at >= length - tol


def overlap(spans: list[tuple[float, float]]) -> float:
    """Length covered more than once."""
    total, at = 0.0, -math.inf
    for lo, hi in sorted(spans):
        if lo < at:
            total += min(hi, at) - lo
        at = max(at, hi)
    return total


def load_field(path: str | Path, stroke_m: float = 1.12, geo_origin: str | None = None
               ) -> tuple[FieldPlan, CoordinatorSettings]:
    """A field file: a mission file with one ``field`` step, and an optional ``[coordinator]`` table;
    or the farm's own GeoJSON or ISOXML rows (``idrive.field``, the same fit as ``idrive field
    import``), tied to the grid by ``geo_origin`` (``LAT,LON[,ALT[,HEADING_DEG]]``), with the
    coordinator's defaults (its broker login then comes from the command line)."""
    from idrive.field.convert import import_field, is_farm_file, parse_geo_origin

    p = Path(path)
    if is_farm_file(p):
        if not geo_origin:
            raise InputError(str(p), ["a GeoJSON or ISOXML field needs --geo-origin LAT,LON[,ALT[,HEADING_DEG]]: "
                                      "where the robots' grid sits on the earth"])
        _, fitted, _ = import_field(p, parse_geo_origin(geo_origin))
        return FieldPlan(p.stem, fitted.origin, fitted.heading_deg, fitted.row_spacing_m, fitted.rows,
                         fitted.length_m), CoordinatorSettings()
    data = read_toml(p)
    raw = data.pop("coordinator", {})
    mission: Mission = parse_mission(data, stroke_m, str(p))
    steps = [s for s in mission.steps if isinstance(s, FieldStep)]
    if len(mission.steps) != 1 or not steps or mission.field is None:
        raise InputError(str(p), ["steps: a field file has exactly one step, maneuver = \"field\" (rows, length_m)"])
    if not isinstance(raw, dict):
        raise InputError(str(p), ["coordinator: a table"])
    try:
        settings = CoordinatorSettings.model_validate(raw)
    except ValidationError as exc:
        raise InputError(str(p), format_validation_error(exc, "coordinator")) from None
    f, st = mission.field, steps[0]
    return FieldPlan(mission.name, (f.origin[0], f.origin[1]), f.heading_deg, f.row_spacing_m, st.rows,
                     st.length_m), settings


def row_parts(worked: list[tuple[float, float]], length: float, travel: int, tol: float
              ) -> list[tuple[float, str | None]]:
    """A row in its travel direction as (stop at along, tool) parts: worked stretches with the tool raised."""
    edges: list[tuple[float, float, str | None]] = []
    at = 0.0
    for lo, hi in worked:
        if lo > at + tol:
            edges.append((at, lo, None))
        edges.append((max(lo, at), max(hi, at), "raised"))
        at = max(at, hi)
    if at < length - tol:
        edges.append((at, length, None))
    if travel < 0:
        edges = [(hi, lo, tool) for lo, hi, tool in reversed(edges)]
    parts = [(end, tool) for _, end, tool in edges]
    # merge neighbours with the same tool; a raised tail stays, so the robot ends on the edge
    merged: list[tuple[float, str | None]] = []
    for end, tool in parts:
        if merged and merged[-1][1] == tool:
            merged[-1] = (end, tool)
        else:
            merged.append((end, tool))
    return merged or [(length if travel > 0 else 0.0, None)]
