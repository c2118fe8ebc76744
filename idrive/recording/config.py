"""``[recorder]``: how the black box writes, what it keeps, and what the robot does when it cannot write.

Pure pydantic and nothing of idrive, so that ``idrive.config.AppConfig`` can carry it as its
``recorder`` section (the shared ground imports no wing: the class moves there verbatim, or is
copied). Until it does, ``recorder_config(cfg)`` reads ``cfg.recorder`` when the config has one and
these defaults otherwise, so the daemon and the tests run the same either way.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

FaultAction = Literal["warn", "pause", "safe_stop"]


class RecorderConfig(BaseModel):
    """``[recorder]`` of the daemon's config (``idrive run`` records to ``daemon.log_dir``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rotate_mb: float = Field(256.0, ge=1.0, le=100_000.0, description="start a new file at this size (MB)")
    rotate_s: float = Field(3600.0, ge=10.0, le=7 * 86400.0, description="... or at this age (s)")
    min_free_mb: float = Field(200.0, ge=0.0, le=1e7, description=(
        "free-space floor of log_dir's filesystem (MB): under it, recording stops (a fault) until "
        "the free space is back over the floor plus a tenth"))
    fsync: bool = Field(True, description="fsync each closed chunk (about once a second)")
    keep_gb: float = Field(0.0, ge=0.0, le=1e6, description=(
        "retention: delete the oldest closed recordings while all of log_dir's recordings take more "
        "than this (GB); 0 = no size limit"))
    keep_days: float = Field(0.0, ge=0.0, le=36500.0, description=(
        "retention: delete closed recordings older than this (days); 0 = no age limit"))
    fault_action: FaultAction = Field("pause", description=(
        "what the failsafe does while the recorder cannot write (failsafe cause recorder_down): "
        "warn | pause | safe_stop; default pause, because a field run must be recorded"))
    retry_s: float = Field(5.0, ge=0.01, le=600.0, description="while down: try to write again this often (s)")
    hold_mb: float = Field(32.0, ge=0.0, le=4096.0, description=(
        "while down: keep up to this much of the messages from the fault on in memory (later ones "
        "are dropped and counted), and write them to the next file when the disk is back (MB)"))

    @field_validator("*", mode="before")
    @classmethod
    def _finite(cls, v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"must be a finite number (got {v})")
        return v


def recorder_config(cfg: Any) -> RecorderConfig:
    """The config's ``[recorder]`` section, or the defaults when it has none."""
    rc = getattr(cfg, "recorder", None)
    if isinstance(rc, RecorderConfig):
        return rc
    if rc is not None and hasattr(rc, "model_dump"):
        return RecorderConfig.model_validate(rc.model_dump())
    return RecorderConfig()
