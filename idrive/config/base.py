"""The rule every section of the configuration follows: unknown keys, wrong types (``"60"`` for a
number), NaN and infinity are errors (as ``hal.config.Strict`` is for the robot's own models)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
