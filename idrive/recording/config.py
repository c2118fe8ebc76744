"""``[recorder]``: how the black box writes, what it keeps, and what the robot does when it cannot write.

The model itself is ``idrive.config.RecorderConfig`` (the shared ground imports no wing, so the
section lives with the others); ``recorder_config(cfg)`` reads ``cfg.recorder`` when the config
has one and the defaults otherwise (a test's bare namespace, a recording's own config).
"""

from __future__ import annotations

from typing import Any

from idrive.config import RecorderConfig


def recorder_config(cfg: Any) -> RecorderConfig:
    """The config's ``[recorder]`` section, or the defaults when it has none."""
    rc = getattr(cfg, "recorder", None)
    if isinstance(rc, RecorderConfig):
        return rc
    if rc is not None and hasattr(rc, "model_dump"):
        return RecorderConfig.model_validate(rc.model_dump())
    return RecorderConfig()
