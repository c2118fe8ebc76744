"""Mission files: a name and a sequence of maneuvers. The format is a contract users write by hand,
so every mistake is reported with its path (``steps.1.heading_deg: ...``)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hal.messages import ToolMode
from idrive.errors import InputError, format_validation_error


class _Step(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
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


Step = Annotated[StraightStep | TurnStep, Field(discriminator="maneuver")]


class Mission(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str = "mission"
    steps: list[Step] = Field(min_length=1)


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
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(str(p), ["file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(p), [f"cannot read: {exc}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(p), [f"not valid TOML: {exc}"]) from None
    return parse_mission(data, stroke_m, str(p))
