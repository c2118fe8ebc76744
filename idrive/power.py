"""Power from the measured currents: the Roboteq's battery amps and volts, the actuators' currents,
and a configured base load for what nothing measures (tablet, sensors, controller logic)."""

from __future__ import annotations

from hal.messages import ActuatorState, SlideTelemetry
from idrive.config import PowerConfig
from idrive.records import PowerRecord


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
        self._t: float | None = None

    def on_actuator(self, msg: ActuatorState) -> None:
        self.actuator_amps[msg.device] = msg.current_a

    def on_slide(self, msg: SlideTelemetry) -> PowerRecord:
        amps = msg.battery_amps + sum(self.actuator_amps.values()) + self.cfg.base_load_a
        power = msg.battery_volts * amps
        if self._t is not None:
            dt = max(0.0, msg.t - self._t)
            # trapezoid over the sample interval
            self.energy_wh += 0.5 * (power + self.power_w) * dt / 3600.0
            self.charge_ah += 0.5 * (amps + self.amps) * dt / 3600.0
        elif self.soc0 is None:
            # first reading: the pack has been resting, its voltage tells the charge
            self.soc0 = soc_from_rested_volts(msg.battery_volts + amps * 0.1)
        self._t = msg.t
        self.power_w, self.volts, self.amps = power, msg.battery_volts, amps
        self.peak_w = max(self.peak_w, power)
        return PowerRecord(msg.t, msg.battery_volts, amps, power, self.energy_wh, self.soc)

    @property
    def soc(self) -> float:
        return max(0.0, (self.soc0 or 0.0) - self.charge_ah / self.cfg.battery_ah)
