"""Guidance lines in the grid -> the one field step the robot drives, with the figures of the fit.

The robot follows straight rows (``idrive.control.row``: a row is a line, origin and heading), and a
field step is parallel rows at one spacing, row r+1 on the left of row r along the field's heading
(``idrive.control.nav.row_line``). So the lines are taken through the daemon's geodesy into the grid
(``idrive.recording.geo``, the map's own conversion, not a second one that could disagree with it),
each fitted with a straight line (total least squares), and refused, line and figure named, when:

- a line bends off its fit by more than ``straight_tol_m`` (a curved row: the row follower cannot
  follow it, and driving its chord would cut the crop);
- a line's heading differs from the field's by more than ``parallel_tol_deg`` (not parallel, or
  crossing: two rows that meet are not a field the robot can serpentine);
- the lines' offsets are not one spacing apart within ``spacing_tol_m`` (a missing or doubled row);
- a point lies farther than ``max_distance_m`` from the grid's origin (the wrong origin, or a line of
  another field: a total station does not reach that far).

The figures of the fit (the largest bend, angle and offset residual) are reported with the field,
so a field engineer sees how well the file's lines fit before the robot drives them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from idrive.errors import InputError
from idrive.field.sources import GeoLine
from idrive.recording.geo import Origin, geodetic_to_grid


@dataclass(frozen=True)
class Limits:
    """How far a file's lines may be from ideal rows before they are refused."""

    straight_tol_m: float = 0.05
    parallel_tol_deg: float = 1.0
    spacing_tol_m: float = 0.05
    max_distance_m: float = 5000.0


@dataclass(frozen=True)
class FittedField:
    """The field step, in the grid, and how well the lines fit it."""

    origin: tuple[float, float]
    heading_deg: float
    row_spacing_m: float
    rows: int
    length_m: float
    names: list[str]  # the file's line of each row, row 0 first
    straight_residual_m: float  # the largest distance of a point from its line's fit
    angle_residual_deg: float  # the largest angle between a line and the field's heading
    spacing_residual_m: float  # the largest offset of a line from its row of the uniform spacing
    end_spread_m: float  # how far the lines' starts and ends differ from the field's edges
    per_line: list[dict[str, float | str]] = field(default_factory=list)

    def figures(self) -> dict[str, object]:
        return {"rows": self.rows, "origin": [round(v, 4) for v in self.origin],
                "heading_deg": round(self.heading_deg, 6), "row_spacing_m": round(self.row_spacing_m, 5),
                "length_m": round(self.length_m, 4), "straight_residual_m": round(self.straight_residual_m, 5),
                "angle_residual_deg": round(self.angle_residual_deg, 5),
                "spacing_residual_m": round(self.spacing_residual_m, 5), "end_spread_m": round(self.end_spread_m, 4),
                "lines": self.per_line}


def _fit_line(pts: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    """Centroid and unit direction of the total-least-squares line, oriented first point -> last."""
    n = len(pts)
    cx, cy = sum(p[0] for p in pts) / n, sum(p[1] for p in pts) / n
    sxx = sum((p[0] - cx) ** 2 for p in pts)
    syy = sum((p[1] - cy) ** 2 for p in pts)
    sxy = sum((p[0] - cx) * (p[1] - cy) for p in pts)
    theta = 0.5 * math.atan2(2 * sxy, sxx - syy)
    ux, uy = math.cos(theta), math.sin(theta)
    if (pts[-1][0] - pts[0][0]) * ux + (pts[-1][1] - pts[0][1]) * uy < 0:
        ux, uy = -ux, -uy
    return cx, cy, ux, uy


def _cross(p: list[tuple[float, float]], q: list[tuple[float, float]]) -> bool:
    """Whether the chords (first point to last) of two lines cross."""
    (a, b), (c, d) = (p[0], p[-1]), (q[0], q[-1])

    def side(o: tuple[float, float], u: tuple[float, float], v: tuple[float, float]) -> float:
        return (u[0] - o[0]) * (v[1] - o[1]) - (u[1] - o[1]) * (v[0] - o[0])

    return side(a, b, c) * side(a, b, d) < 0 and side(c, d, a) * side(c, d, b) < 0


def to_grid(lines: list[GeoLine], origin: Origin, src: str, max_distance_m: float) -> list[list[tuple[float, float]]]:
    out = []
    for ln in lines:
        pts = []
        for k, (lat, lon, h) in enumerate(ln.points):
            x, y, _ = geodetic_to_grid(lat, lon, origin.alt if h is None else h, origin)
            d = math.hypot(x, y)
            if d > max_distance_m:
                raise InputError(src, [f"{ln.name}: point {k} lies {d / 1000:.1f} km from the grid's origin "
                                       f"(at most {max_distance_m / 1000:g} km): the wrong --geo-origin, or "
                                       "another field's line"])
            pts.append((x, y))
        out.append(pts)
    return out


def fit_field(lines: list[GeoLine], origin: Origin, src: str, limits: Limits | None = None) -> FittedField:
    """The field step these lines make, or an ``InputError`` naming the line and the figure at fault."""
    limits = limits or Limits()
    grid = to_grid(lines, origin, src, limits.max_distance_m)
    fits = []
    for ln, pts in zip(lines, grid, strict=True):
        cx, cy, ux, uy = _fit_line(pts)
        if math.hypot(pts[-1][0] - pts[0][0], pts[-1][1] - pts[0][1]) < 0.5:
            raise InputError(src, [f"{ln.name}: shorter than 0.5 m: not a row"])
        bend = max(abs(-(p[0] - cx) * uy + (p[1] - cy) * ux) for p in pts)
        if bend > limits.straight_tol_m:
            raise InputError(src, [f"{ln.name}: not straight: a point lies {bend:.3f} m off the line's fit "
                                   f"(at most {limits.straight_tol_m} m); the row follower drives straight rows "
                                   "only, so curved rows are refused (split the curve into straight rows)"])
        fits.append((cx, cy, ux, uy, bend))
    if len(fits) < 2:
        raise InputError(src, ["one line: a field needs two rows or more to give its spacing"])
    # the field's direction: the first line's, the others turned to agree with it
    rx, ry = fits[0][2], fits[0][3]
    sx = sy = 0.0
    oriented = []
    for cx, cy, ux, uy, bend in fits:
        if ux * rx + uy * ry < 0:
            ux, uy = -ux, -uy
        oriented.append((cx, cy, ux, uy, bend))
        sx, sy = sx + ux, sy + uy
    # a line off the others is judged against the median direction, so one bad line cannot pull the
    # heading far enough to make its good neighbours look wrong
    rel = sorted(math.atan2(uy * rx - ux * ry, ux * rx + uy * ry) for _, _, ux, uy, _ in oriented)
    med = math.atan2(ry, rx) + rel[len(rel) // 2]
    mx, my = math.cos(med), math.sin(med)
    angles = []
    for ln, (_, _, ux, uy, _) in zip(lines, oriented, strict=True):
        a = math.degrees(math.atan2(ux * my - uy * mx, ux * mx + uy * my))
        if abs(a) > limits.parallel_tol_deg:
            k = lines.index(ln)
            crossed = [o.name for j, o in enumerate(lines) if j != k and _cross(grid[k], grid[j])]
            what = f"it crosses {', '.join(crossed[:3])}" if crossed else "fanned lines are not rows"
            raise InputError(src, [f"{ln.name}: not parallel to the others: {abs(a):.2f}° off the field's heading "
                                   f"(at most {limits.parallel_tol_deg}°); {what}"])
    h = math.atan2(sy, sx)  # every line within the tolerance: their mean direction
    hx, hy = math.cos(h), math.sin(h)
    nx, ny = -hy, hx  # left of the heading: where row r+1 lies
    for _, _, ux, uy, _ in oriented:
        angles.append(abs(math.degrees(math.atan2(ux * hy - uy * hx, ux * hx + uy * hy))))
    offsets = [cx * nx + cy * ny for cx, cy, *_ in oriented]
    order = sorted(range(len(lines)), key=lambda i: offsets[i])
    n = len(order)
    off = [offsets[i] for i in order]
    # least squares offset_i = o0 + i * s
    mi = (n - 1) / 2
    mo = sum(off) / n
    s = sum((i - mi) * (o - mo) for i, o in enumerate(off)) / sum((i - mi) ** 2 for i in range(n))
    o0 = mo - s * mi
    if s < 0.05:
        a, b = order[0], order[1]
        raise InputError(src, [f"{lines[a].name}, {lines[b].name}: rows {s:.3f} m apart: lines on top of each other"])
    resid = []
    for i, o in enumerate(off):
        r = o - (o0 + i * s)
        if abs(r) > limits.spacing_tol_m:
            raise InputError(src, [f"{lines[order[i]].name}: {abs(r):.3f} m off its place at a spacing of {s:.3f} m "
                                   f"(at most {limits.spacing_tol_m} m): a missing, doubled or shifted row"])
        resid.append(abs(r))
    # the field's edges along the heading: the union of the lines' extents
    starts, ends = [], []
    for i in order:
        along = [p[0] * hx + p[1] * hy for p in grid[i]]
        starts.append(min(along))
        ends.append(max(along))
    a0, a1 = min(starts), max(ends)
    spread = max(max(st - a0 for st in starts), max(a1 - e for e in ends))
    per_line: list[dict[str, float | str]] = [
        {"row": k, "name": lines[i].name, "bend_m": round(oriented[i][4], 5), "angle_deg": round(angles[i], 5),
         "offset_residual_m": round(resid[k], 5), "from_m": round(starts[k] - a0, 4), "to_m": round(ends[k] - a0, 4)}
        for k, i in enumerate(order)]
    return FittedField(origin=(o0 * nx + a0 * hx, o0 * ny + a0 * hy), heading_deg=math.degrees(h), row_spacing_m=s,
                       rows=n, length_m=a1 - a0, names=[lines[i].name for i in order],
                       straight_residual_m=max(f[4] for f in oriented), angle_residual_deg=max(angles),
                       spacing_residual_m=max(resid), end_spread_m=spread, per_line=per_line)


def mission_toml(f: FittedField, name: str, source: str) -> str:
    """The field as a mission file (the form ``idrive simulate`` and ``idrive fleet run`` read)."""
    def q(text: str) -> str:
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'

    return "\n".join([
        f"# From {source}: {f.rows} rows; fit residuals: straightness {f.straight_residual_m:.4f} m, "
        f"angle {f.angle_residual_deg:.4f}°, spacing {f.spacing_residual_m:.4f} m; row ends differ by up to "
        f"{f.end_spread_m:.3f} m",
        f"name = {q(name)}", "", "[field]",
        f"origin = [{f.origin[0]:.4f}, {f.origin[1]:.4f}]",
        f"heading_deg = {f.heading_deg:.6f}",
        f"row_spacing_m = {f.row_spacing_m:.5f}", "", "[[steps]]", 'maneuver = "field"',
        f"rows = {f.rows}", f"length_m = {f.length_m:.4f}", 'first_turn = "left"', ""])
