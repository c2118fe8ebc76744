"""Shared fixtures: the default config and the shipped missions."""

from __future__ import annotations

from pathlib import Path

import pytest

from idrive.config import AppConfig, load_config
from idrive.control.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "configs" / "missions"


@pytest.fixture
def cfg() -> AppConfig:
    return load_config(None)


def mission(name: str) -> Mission:
    return load_mission(MISSIONS / f"{name}.toml", 1.12)
