"""Mission files: a name and a sequence of maneuvers. The format is a contract users write by hand,
so every mistake is reported with its path (``steps.1.heading_deg: ...``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hal.config import GRID_MAX_M
from hal.messages import ToolMode
from idrive.errors import InputError, format_validation_error, read_toml

# NaN and infinity are never a length, a count or a heading (they pass every bound unnoticed).
_MODEL = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
GridM = Annotated[float, Field(ge=-GRID_MAX_M, le=GRID_MAX_M)]


class _Step(BaseModel):
    model_config = _MODEL
    stroke_m: float | None = Field(None, gt=0, description="default: the full stroke")
    tool: ToolMode | None = Field(None, description="default: lowered for straight, raised for turn")


class StraightStep(_Step):
    maneuver: Literal["straight"]
    cycles: int = Field(ge=1, le=10_000)


class TurnStep(_Step):
    maneuver: Literal["turn"]
    direction: Literal["left", "right"]
    cycles: int | None = Field(None, ge=1, le=10_000)
    heading_deg: float | None = Field(
        None, gt=0, le=3600, description="size of the heading change; direction gives its sign"
    )

    @model_validator(mode="after")
    def _one_of(self) -> TurnStep:
        if (self.cycles is None) == (self.heading_deg is None):
            raise ValueError("give either cycles or heading_deg, not both and not neither")
        return self


class RowStep(_Step):
    """Follow the current row line for ``length_m`` (tool lowered unless ``tool`` says otherwise)."""

    maneuver: Literal["row"]
    length_m: float = Field(gt=0, le=10_000)


class HeadlandStep(_Step):
    """Turn into the next row on ``side``: 90°, advance by the row spacing, 90°; tool raised."""

    maneuver: Literal["headland"]
    side: Literal["left", "right"]
    rows: int = Field(1, ge=1, le=1000, description="how many rows over the next row lies (a fleet's robot may "
                      "skip rows others work)")


class FieldStep(_Step):
    """Rows back and forth with headland turns between."""

    maneuver: Literal["field"]
    rows: int = Field(ge=1, le=1000)
    length_m: float = Field(gt=0, le=10_000)
    first_turn: Literal["left", "right"] = "left"


class FieldSpec(BaseModel):
    """Rows in the total station's local grid."""

    model_config = _MODEL
    origin: tuple[GridM, GridM] = (0.0, 0.0)
    heading_deg: float = Field(0.0, ge=-360, le=360, description="direction of the rows")
    row_spacing_m: float = Field(0.75, gt=0, le=20)


Step = Annotated[StraightStep | TurnStep | RowStep | HeadlandStep | FieldStep, Field(discriminator="maneuver")]
NAV_MANEUVERS = ("row", "headland", "field")


class Mission(BaseModel):
    model_config = _MODEL
    name: str = Field("mission", max_length=200)
    field: FieldSpec | None = None
    steps: list[Step] = Field(min_length=1, max_length=10_000)

    @model_validator(mode="after")
    def _field_for_rows(self) -> Mission:
        if self.field is None:
            for i, st in enumerate(self.steps):
                if st.maneuver in NAV_MANEUVERS:
                    raise ValueError(f"steps.{i} ({st.maneuver}) needs a [field] table: origin, heading_deg, "
                                     "row_spacing_m")
        return self


def parse_mission(data: dict[str, Any], stroke_m: float, source: str = "mission") -> Mission:
    """Validate a mission dict (from TOML or an RPC request) against the robot's stroke."""
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise InputError(source, format_validation_error(exc)) from None
    errors = [
        f"steps.{i}.stroke_m: {s.stroke_m} m is longer than the robot's stroke ({stroke_m} m)"
        for i, s in enumerate(mission.steps)
        if s.stroke_m is not None and s.stroke_m > stroke_m + 1e-9
    ]
    if errors:
        raise InputError(source, errors)
    return mission


def load_mission(path: str | Path, stroke_m: float) -> Mission:
    p = Path(path)
    data = read_toml(p)
    return parse_mission(data, stroke_m, str(p))
