"""Shared fixtures: the default config and the shipped missions."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

from idrive.config import AppConfig, load_config
from idrive.control.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "configs" / "missions"

# No per-example deadline: on a loaded CI machine (or beside a second `make test`) one example can take
# 300 ms where it takes 20 ms alone, and Hypothesis then reports a "flaky" failure that is only the
# machine's load. Speed belongs in the benchmarks; the properties are about what the code does.
settings.register_profile("idrive", deadline=None)
settings.load_profile("idrive")


@pytest.fixture
def cfg() -> AppConfig:
    return load_config(None)


def mission(name: str) -> Mission:
    return load_mission(MISSIONS / f"{name}.toml", 1.12)
