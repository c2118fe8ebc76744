"""Shared fixtures: the default config and the shipped missions."""

from __future__ import annotations

from collections.abc import Iterator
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


@pytest.fixture(scope="session", autouse=True)
def _state_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The daemon records by default under $XDG_STATE_HOME (else ~/.local/state): every daemon a test
    starts, in this process or a child, records into a temporary directory, never into the real home."""
    state = tmp_path_factory.mktemp("xdg-state")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_STATE_HOME", str(state))
        mp.delenv("STATE_DIRECTORY", raising=False)
        yield state


@pytest.fixture
def cfg() -> AppConfig:
    return load_config(None)


def mission(name: str) -> Mission:
    return load_mission(MISSIONS / f"{name}.toml", 1.12)
