"""Power from the measured currents: the Roboteq's battery amps and volts, the actuators' currents,
and a configured base load for what nothing measures (tablet, sensors, controller logic).

State of charge of the 24 V 17 Ah lead-acid pack: coulomb counting from the measured amps, which
drifts with current-sensor offsets, corrected by the rested voltage, which is only meaningful when
the pack has carried a small current for a while (a loaded lead-acid battery's voltage is mostly
sag). Autonomy is what is left above the critical level (where the failsafe stops the robot), at
the recent mean power (hours) and at the recent energy per push-pull cycle (cycles).
"""

from __future__ import annotations

import math
from collections import deque

from hal.messages import ActuatorState, SlideTelemetry
from idrive.config import PowerConfig
from idrive.control.records import PowerRecord, PowerStatus

PACK_RESISTANCE_OHM = 0.1  # two 12 V 17 Ah AGM blocks in series, with wiring
REST_AMPS = 1.5  # below this the pack counts as resting ...
REST_S = 60.0  # ... once it has rested this long (surface charge and sag settled)
REST_TAU_S = 120.0  # how fast a rested voltage pulls the coulomb count towards it
RECENT_S = 300.0  # the window of the recent mean power
RECENT_CYCLES = 10  # the cycles the recent Wh per cycle is averaged over
CRITICAL_SOC = 0.10  # the failsafe's crit_soc: below it nothing is usable


def soc_from_rested_volts(volts: float) -> float:
    """Lead-acid 24 V pack: 23.6 V empty, 25.4 V full (rested, open circuit)."""
    return min(1.0, max(0.0, (volts - 23.6) / 1.8))


class PowerMonitor:
    def __init__(self, cfg: PowerConfig) -> None:
        self.cfg = cfg
        self.actuator_amps: dict[str, float] = {}
        self.energy_wh = 0.0
        self.charge_ah = 0.0
        self.peak_w = 0.0
        self.power_w = 0.0
        self.volts = 0.0
        self.amps = 0.0
        self.soc0: float | None = None
        self._soc: float | None = None
        self._t: float | None = None
        self._rest_since: float | None = None
        self.rested = False
        # per cycle and per maneuver
        self.cycles = 0
        self._cycle_e0: float | None = None
        self.cycle_wh: list[float] = []  # the last RECENT_CYCLES cycles
        self.last_cycle_wh = math.nan
        self.maneuvers: list[tuple[int, float]] = []  # (step index, Wh) of finished maneuvers
        self._maneuver: tuple[int, float] | None = None
        self._recent: deque[tuple[float, float]] = deque()  # (t, energy) at 1 Hz
        self.last_status: PowerStatus | None = None

    def on_actuator(self, msg: ActuatorState) -> None:
        self.actuator_amps[msg.device] = msg.current_a

    def on_slide(self, msg: SlideTelemetry) -> PowerRecord:
        amps = msg.battery_amps + sum(self.actuator_amps.values()) + self.cfg.base_load_a
        power = msg.battery_volts * amps
        if self._t is not None:
            dt = max(0.0, msg.t - self._t)
            # trapezoid over the sample interval
            self.energy_wh += 0.5 * (power + self.power_w) * dt / 3600.0
            dah = 0.5 * (amps + self.amps) * dt / 3600.0
            self.charge_ah += dah
            assert self._soc is not None
            self._soc -= dah / self.cfg.battery_ah
            self._rest_correct(msg, amps, dt)
        elif self.soc0 is None:
            # first reading: the pack has been resting, its voltage tells the charge
            self.soc0 = self._soc = soc_from_rested_volts(msg.battery_volts + amps * PACK_RESISTANCE_OHM)
        self._t = msg.t
        self.power_w, self.volts, self.amps = power, msg.battery_volts, amps
        self.peak_w = max(self.peak_w, power)
        return PowerRecord(msg.t, msg.battery_volts, amps, power, self.energy_wh, self.soc)

    def _rest_correct(self, msg: SlideTelemetry, amps: float, dt: float) -> None:
        if amps >= REST_AMPS:
            self._rest_since, self.rested = None, False
            return
        if self._rest_since is None:
            self._rest_since = msg.t
        self.rested = msg.t - self._rest_since >= REST_S
        if self.rested and self._soc is not None:
            target = soc_from_rested_volts(msg.battery_volts + amps * PACK_RESISTANCE_OHM)
            self._soc += (target - self._soc) * min(1.0, dt / REST_TAU_S)

    @property
    def soc(self) -> float:
        return max(0.0, min(1.0, self._soc if self._soc is not None else 0.0))

    def battery_replaced(self) -> None:
        """A charged pack was fitted: the next reading's rested voltage tells its charge."""
        self._soc = self.soc0 = None
        self._t = None
        self._rest_since, self.rested = None, False

    # ---- cycles and maneuvers (the supervisor calls these on the sequence's transitions) -------
    def on_cycle_end(self) -> None:
        self.cycles += 1
        if self._cycle_e0 is not None:
            self.last_cycle_wh = self.energy_wh - self._cycle_e0
            self.cycle_wh = [*self.cycle_wh, self.last_cycle_wh][-RECENT_CYCLES:]
        self._cycle_e0 = self.energy_wh

    def on_cycle_start(self) -> None:
        if self._cycle_e0 is None:
            self._cycle_e0 = self.energy_wh

    def on_maneuver(self, step: int | None) -> None:
        """A maneuver began (``step``) or the mission ended (None): close the one under way."""
        if self._maneuver is not None:
            index, e0 = self._maneuver
            self.maneuvers = [*self.maneuvers, (index, self.energy_wh - e0)][-100:]
        self._maneuver = (step, self.energy_wh) if step is not None else None
        self._cycle_e0 = self.energy_wh if step is not None else None

    # ---- figures ----------------------------------------------------------------------------------
    @property
    def maneuver_wh(self) -> float:
        if self._maneuver is not None:
            return self.energy_wh - self._maneuver[1]
        return self.maneuvers[-1][1] if self.maneuvers else 0.0

    @property
    def wh_per_cycle(self) -> float:
        return sum(self.cycle_wh) / len(self.cycle_wh) if self.cycle_wh else math.nan

    def status(self, t: float) -> PowerStatus:
        """The 1 Hz record; also keeps the window of the recent mean power."""
        self._recent.append((t, self.energy_wh))
        while len(self._recent) > 2 and t - self._recent[0][0] > RECENT_S:
            self._recent.popleft()
        t0, e0 = self._recent[0]
        mean_w = (self.energy_wh - e0) * 3600.0 / (t - t0) if t - t0 >= 10.0 else self.power_w
        usable_wh = max(0.0, self.soc - CRITICAL_SOC) * self.cfg.battery_ah * self.cfg.nominal_volts
        hours = usable_wh / mean_w if mean_w > 1e-6 else math.nan
        per_cycle = self.wh_per_cycle
        cycles = usable_wh / per_cycle if per_cycle > 1e-9 else math.nan
        self.last_status = PowerStatus(t, self.volts, self.amps, self.power_w, self.energy_wh, self.charge_ah,
                                       self.soc, self.rested, self.last_cycle_wh, per_cycle, self.maneuver_wh,
                                       mean_w, hours, cycles, self.cycles)
        return self.last_status
