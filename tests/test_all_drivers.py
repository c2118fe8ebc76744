"""Every device on its real driver against its protocol simulator (configs/sim-drivers.toml): the
paper's figures still come out, so the drivers add no error of their own to the control loop."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from typing import Any

import pytest

from drivers.la25.backend import La25Actuator
from drivers.roboteq.backend import RoboteqSlide
from drivers.trimble.backend import TrimblePosition
from drivers.vn100.backend import Vn100Imu
from idrive.config import DEVICES, load_config, resolve_backend
from idrive.errors import InputError
from tests.daemon_helpers import ROOT

CONFIG = ROOT / "configs" / "sim-drivers.toml"
MISSIONS = ("paper-straight", "paper-turn")


@functools.cache
def results() -> dict[str, dict[str, Any]]:
    """``idrive simulate MISSION --config configs/sim-drivers.toml --json`` for both missions, in parallel."""
    procs = {
        m: subprocess.Popen(
            [sys.executable, "-m", "idrive.cli", "simulate", str(ROOT / "configs" / "missions" / f"{m}.toml"),
             "--config", str(CONFIG), "--json"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for m in MISSIONS
    }
    out: dict[str, dict[str, Any]] = {}
    try:
        for m, p in procs.items():
            stdout, stderr = p.communicate(timeout=300)
            assert p.returncode == 0, f"{m}: exit {p.returncode}: {stderr}"
            out[m] = json.loads(stdout)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    return out


def test_config_selects_every_real_driver_with_its_simulator() -> None:
    cfg = load_config(CONFIG)
    want = {"slide": (RoboteqSlide, "roboteq"), "spike_left": (La25Actuator, "la25"),
            "spike_right": (La25Actuator, "la25"), "tool": (La25Actuator, "la25"),
            "imu": (Vn100Imu, "vn100"), "position": (TrimblePosition, "trimble")}
    assert set(want) == set(DEVICES)
    for name, (cls, sim) in want.items():
        dev = getattr(cfg.devices, name)
        got, _settings = resolve_backend(name, dev)
        assert (got, dev.simulator) == (cls, sim)
    # the endpoint is left to the simulator; without one the same file is an error naming the field
    with pytest.raises(InputError) as info:
        load_config(CONFIG, {"devices.slide.simulator": None})
    assert info.value.errors == ["devices.slide.settings.port: Field required"]


def test_straight_on_real_drivers_reproduces_the_paper() -> None:
    r = results()["paper-straight"]
    assert r["final_state"] == "IDLE" and r["faults"] == []
    assert r["cycles"] == 5
    assert r["distance_m"] == pytest.approx(4.98, rel=0.05)
    assert abs(r["heading_change_deg"]) < 2.0
    assert r["duration_s"] / r["cycles"] == pytest.approx(70.0, rel=0.15)
    assert 45.0 <= r["mean_power_w"] <= 70.0  # the whole run; 75 W is while pulling (docs/model.md §6)


def test_turn_on_real_drivers_reproduces_the_paper() -> None:
    r = results()["paper-turn"]
    assert r["final_state"] == "IDLE" and r["faults"] == []
    assert r["cycles"] == 3
    assert r["heading_change_deg"] == pytest.approx(180.0, rel=0.10)
    assert r["duration_s"] == pytest.approx(220.0, rel=0.15)
