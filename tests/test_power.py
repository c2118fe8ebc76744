"""The power monitor: energy per cycle and maneuver, state of charge by coulomb counting corrected
by the rested voltage, autonomy; and low battery: warn, then stop, each once, in the status."""

from __future__ import annotations

import asyncio
import itertools
import math
from typing import Any

import pytest

from hal.messages import SlideTelemetry
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import PowerConfig, load_config
from idrive.control.power import PACK_RESISTANCE_OHM, REST_S, PowerMonitor, soc_from_rested_volts
from idrive.control.records import TOPIC_POWER_STATUS, PowerStatus
from idrive.control.supervisor import Supervisor
from sim_backends.battery import open_circuit_volts
from tests.conftest import mission


def telemetry(t: float, amps: float, volts: float) -> SlideTelemetry:
    return SlideTelemetry(t, "slide", 0, 0.0, 0.0, amps, amps, volts)


def test_rested_voltage_corrects_a_drifting_coulomb_count() -> None:
    pm = PowerMonitor(PowerConfig(base_load_a=0.0))
    true_soc = 0.8
    # the current sensor reads 0.3 A high: coulomb counting alone drifts down
    t = 0.0
    pm.on_slide(telemetry(t, 0.5, open_circuit_volts(true_soc)))
    for _ in range(7200):
        t += 1.0
        pm.on_slide(telemetry(t, 0.5, open_circuit_volts(true_soc)))  # resting: no real current
    drift_only = true_soc - 7200 * 0.5 / 3600 / 17.0
    assert pm.rested and pm.charge_ah == pytest.approx(1.0, rel=1e-3)
    # the offset also skews the sag compensation (0.5 A x 0.1 ohm = 0.05 V, 3 %), far less than the drift
    assert abs(pm.soc - true_soc) < 0.035 < 0.055 < abs(drift_only - true_soc)
    # under load the voltage is sag, not charge: no correction, coulombs only
    soc0 = pm.soc
    for _ in range(600):
        t += 1.0
        pm.on_slide(telemetry(t, 5.0, open_circuit_volts(0.2) - 5.0 * PACK_RESISTANCE_OHM))
    assert not pm.rested and pm.soc == pytest.approx(soc0 - 600 * 5.0 / 3600 / 17.0, abs=1e-4)
    assert soc_from_rested_volts(25.4) == pytest.approx(1.0) and soc_from_rested_volts(23.0) == 0.0
    assert REST_S <= 60.0


def test_energy_per_cycle_and_maneuver_and_autonomy() -> None:
    statuses: list[PowerStatus] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        bus.listen(lambda t, m: statuses.append(m), [TOPIC_POWER_STATUS])

    r = simulate(load_config(None), mission("demo"), setup=setup)
    p = r["power"]
    assert r["final_state"] == "IDLE" and p["cycles"] == r["cycles"] == 13
    # 1 Hz on the bus
    ts = [s.t for s in statuses]
    assert len(ts) == pytest.approx(r["duration_s"], abs=3) and max(b - a for a, b in itertools.pairwise(ts)) <= 1.01
    # per cycle: the straight cycles of the demo, ~1.3 Wh each (paper section IV's order)
    assert 0.8 < p["wh_per_cycle"] < 2.0 and p["energy_wh"] == pytest.approx(r["energy_wh"], rel=0.02)
    # the maneuver energies add up to the mission's
    assert sum(s["energy_wh"] for s in r["steps"]) == pytest.approx(r["energy_wh"], rel=0.02)
    last = statuses[-1]
    usable = (last.soc - 0.10) * 17.0 * 24.0
    assert last.autonomy_h == pytest.approx(usable / last.mean_power_w, rel=1e-6)
    assert last.autonomy_cycles == pytest.approx(usable / last.wh_per_cycle, rel=1e-6)
    assert 3.0 < last.autonomy_h < 8.0 and 150 < last.autonomy_cycles < 400
    # coulomb counting from 95 %: the drop matches the charge drawn
    assert p["soc_start"] - p["soc_end"] == pytest.approx(p["charge_ah"] / 17.0, abs=0.003)


def test_low_battery_warns_then_stops_each_once_with_the_figures_in_the_status() -> None:
    cfg = load_config(None, {"sim.battery_soc": 0.28, "sim.battery_ah": 1.0, "power.battery_ah": 1.0})
    seen: dict[str, Any] = {}

    async def watch(sup: Supervisor) -> None:
        while not sup.failsafe_log:
            await asyncio.sleep(0.5)
        seen["at_warn"] = sup.status_record()
        seen["state_at_warn"] = sup.state.value

    r = simulate(cfg, mission("paper-straight"), extra_tasks=[watch])
    battery = [f for f in r["faults"] if f["source"] == "battery"]
    assert [(f["cause"], f["action"]) for f in battery] == [("battery_low", "warn"),
                                                           ("battery_critical", "safe_stop")]
    assert r["faults"] == battery  # nothing else went wrong
    low, crit = battery
    assert low["latency_s"] == pytest.approx(5.0, abs=0.11) and crit["latency_s"] == pytest.approx(10.0, abs=0.11)
    assert "soc 2" in low["reason"] and "soc 9%" in crit["reason"]  # the figures, in the record
    # the warning did not stop the mission; the critical level did
    assert seen["state_at_warn"] == "RUNNING" and r["final_state"] == "FAULT"
    st = seen["at_warn"]
    assert 0.20 < st.soc < 0.25 and st.failsafe == "warn"
    assert math.isfinite(st.autonomy_h) and 0.0 < st.autonomy_h < 0.2  # ~150 Wh... of a 1 Ah pack: minutes
    assert r["power"]["soc_end"] < 0.10 and r["power"]["autonomy_h"] == 0.0


def test_status_rpc_carries_power(tmp_path: Any) -> None:
    from idrive.daemon.methods import power_of

    pm = PowerMonitor(PowerConfig())
    pm.on_slide(telemetry(0.0, 2.0, 25.0))
    pm.on_slide(telemetry(1.0, 2.0, 25.0))
    pm.status(1.0)
    d = power_of(pm)
    assert d["volts"] == 25.0 and 0.0 < d["soc"] <= 1.0 and d["battery_ah"] == 17.0
    assert set(d) >= {"power_w", "energy_wh", "soc", "autonomy_h", "autonomy_cycles", "wh_per_cycle", "rested"}


def test_monitor_energy_agrees_with_the_simulators_electrical_truth_on_sand() -> None:
    """On dry sand the currents are not the paper's (the castors sink, the draft is lower): the power
    monitor, from the Roboteq's battery amps and volts, the actuators' amps and the base load, must
    still agree with what the simulated pack delivered (its volts x total amps, integrated per tick)."""
    worlds: list[Any] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        sup.on_tick.append(lambda s: worlds.append(s.resources.get("sim.world")) if not worlds and s.resources
                           else None)

    r = simulate(load_config(None, {"sim.soil.preset": "sand"}), mission("paper-straight"), setup=setup)
    world = worlds[0]
    paper = simulate(load_config(None), mission("paper-straight"))
    assert r["final_state"] == "IDLE"
    # the currents differ from the paper's: less power on sand than on the soil bin
    assert r["mean_power_w"] < 0.95 * paper["mean_power_w"]
    assert r["power"]["energy_wh"] == pytest.approx(world.energy_wh, rel=0.02)
    assert r["power"]["charge_ah"] == pytest.approx(world.charge_ah, rel=0.02)
