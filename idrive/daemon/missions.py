"""The mission files the operator page offers (``mission.list``), and the rows a mission drives.

The page starts a mission by sending the file's own steps to ``mission.start``: the daemon lists,
the page never names a path, so no request can make the daemon read a file outside the directory.
Each file is validated here as ``mission.start`` would (against the robot's stroke): a broken
file is listed with its error instead of a button that can only fail.

The rows come from the state machine's own expansion of field steps (``idrive.control.nav``), so
the plan view draws the rows the row controller drives, from their starts to their ends.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from idrive.config import ROOT
from idrive.control.mission import Mission, parse_mission
from idrive.control.nav import row_point, row_spans
from idrive.errors import InputError, read_toml

DEFAULT_DIR = ROOT / "configs" / "missions"
MAX_FILES = 200
MAX_ROWS = 500  # drawn; a bigger field is cut (the page is a sketch, not the record)


def missions_dir(configured: str | None) -> Path:
    return Path(configured) if configured else DEFAULT_DIR


def field_rows(mission: Mission) -> list[list[float]]:
    """Each row the mission drives as ``[x0, y0, x1, y1]`` in the grid, in the order first driven: where
    the row controller starts and ends it (``idrive.control.nav.row_spans``, as ``/field/rows`` draws it)."""
    f = mission.field
    if f is None:
        return []
    return [[round(v, 4) for v in (*row_point(f, r, a), *row_point(f, r, b))]
            for r, a, b in row_spans(mission)[:MAX_ROWS]]


def summary(mission: Mission) -> str:
    """One line a field engineer reads off the button: ``straight ×5 · turn left 180° · straight ×5``."""
    parts = []
    for s in mission.steps:
        if s.maneuver == "straight":
            parts.append(f"straight ×{s.cycles}")
        elif s.maneuver == "turn":
            size = f"{s.heading_deg:g}°" if s.heading_deg is not None else f"×{s.cycles}"
            parts.append(f"turn {s.direction} {size}")
        elif s.maneuver == "row":
            parts.append(f"row {s.length_m:g} m")
        elif s.maneuver == "headland":
            parts.append(f"headland {s.side}")
        else:
            parts.append(f"field {s.rows} × {s.length_m:g} m")
    return " · ".join(parts)


def list_missions(directory: Path, stroke_m: float) -> dict[str, Any]:
    """Every ``*.toml`` in ``directory``: parsed, validated, with its steps as written (blocking I/O:
    run it off the loop)."""
    out: dict[str, Any] = {"dir": str(directory), "missions": [], "errors": []}
    try:
        files = sorted(p for p in directory.iterdir() if p.suffix == ".toml" and p.is_file())
    except OSError as exc:
        out["errors"].append({"file": str(directory), "error": exc.strerror or str(exc)})
        return out
    if len(files) > MAX_FILES:
        out["errors"].append({"file": str(directory), "error": f"{len(files)} files: only the first "
                                                               f"{MAX_FILES} are listed"})
    for p in files[:MAX_FILES]:
        try:
            data = read_toml(p)
            mission = parse_mission(data, stroke_m, p.name)
        except InputError as exc:
            out["errors"].append({"file": p.name, "error": "; ".join(exc.errors)})
            continue
        entry: dict[str, Any] = {"file": p.name, "name": mission.name, "summary": summary(mission),
                                 "steps": data.get("steps"), "rows": field_rows(mission)}
        if "field" in data:
            entry["field"] = data["field"]
        out["missions"].append(entry)
    return out
