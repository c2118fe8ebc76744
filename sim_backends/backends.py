"""HAL backends over the simulated world: what a device would report, with its noise.

Each is small: it registers a sensor with the shared ``World`` at its configured rate and turns
the world's state into the HAL message a real driver would produce.
"""

from __future__ import annotations

import math
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field

from hal.errors import DeviceError
from hal.interfaces import Actuator, DeviceContext, Imu, PositionSensor, SlideDrive
from hal.messages import ActuatorState, ImuSample, LinkState, PrismFix, SlideTelemetry
from sim_backends.sensors import GyroBias, PrismErrors, PrismTrack
from sim_backends.world import ROLES, World, rng_for, world_for


class SimSlideSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
    watchdog_ms: int = Field(500, ge=0, le=65000, description="like Roboteq ^RWD: stop without setpoints; 0 = off")


class SimActuatorSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
    role: str | None = Field(None, description=f"one of {', '.join(ROLES)}; default: the device name")


class _SimDevice:
    world: World

    def _attach(self, ctx: DeviceContext) -> World:
        return world_for(ctx.clock, ctx.geometry, ctx.sim, ctx.resources)


class SimSlide(SlideDrive, _SimDevice):
    Settings: ClassVar[type[BaseModel]] = SimSlideSettings

    async def start(self) -> None:
        assert isinstance(self.settings, SimSlideSettings)
        self.world = w = self._attach(self.ctx)
        w.watchdog_s = self.settings.watchdog_ms / 1000.0 or None
        self._rng = rng_for(self.ctx.sim.seed, self.name)
        w.add_sensor(self.ctx.sim.slide_rate_hz, self._emit)
        self.ctx.publish(LinkState(self.ctx.clock.now(), self.name, True, "simulated"))

    def _emit(self, t: float) -> None:
        w = self.world
        if self.name in w.muted:
            return
        noise = self.ctx.sim.current_noise_a
        counts = round(w.u * self.ctx.geometry.counts_per_m)
        motor = max(0.0, w.motor_amps + (self._rng.gauss(0.0, noise) if w.motor_amps else 0.0))
        batt = max(0.0, w.battery_amps_ctrl + (self._rng.gauss(0.0, noise) if w.battery_amps_ctrl else 0.0))
        self.ctx.publish(
            SlideTelemetry(
                t, self.name, counts, counts / self.ctx.geometry.counts_per_m, w.v, motor, batt,
                round(w.battery.volts - w.battery_sag_v, 2),
                fault_flags=(16 if w.estopped else 0) | w.slide_fault_flags, command=w.command,
            )
        )

    def drive(self, command: float) -> None:
        self.world.drive(command)

    def stop(self) -> None:
        self.world.drive(0.0)

    def emergency_stop(self) -> None:
        self.world.emergency_stop()

    def release(self) -> None:
        self.world.release()


class SimActuator(Actuator, _SimDevice):
    Settings: ClassVar[type[BaseModel]] = SimActuatorSettings

    async def start(self) -> None:
        assert isinstance(self.settings, SimActuatorSettings)
        role = self.settings.role or self.name
        if role not in ROLES:
            raise DeviceError(self.name, f"unknown simulated actuator role {role!r}",
                              f"devices.{self.name}.settings.role")
        self.world = self._attach(self.ctx)
        self.act = self.world.actuator(role)
        self._rng = rng_for(self.ctx.sim.seed, self.name)
        self.world.add_sensor(self.ctx.sim.actuator_rate_hz, self._emit)
        self.ctx.publish(LinkState(self.ctx.clock.now(), self.name, True, "simulated"))

    def _emit(self, t: float) -> None:
        a = self.act
        if self.name in self.world.muted:
            return
        cur = a.current_a + (self._rng.gauss(0.0, 0.02) if a.current_a else 0.0)
        self.ctx.publish(
            ActuatorState(
                t, self.name, round(a.position_mm, 1), max(0.0, cur), a.moving, a.target_mm,
                overcurrent=a.current_a > 1.5, error_code=a.error_code,
            )
        )

    def move_to(self, position_mm: float, speed_pct: float = 100.0) -> None:
        self.act.move_to(position_mm, speed_pct)

    def stop(self) -> None:
        self.act.stop()


class SimImu(Imu, _SimDevice):
    async def start(self) -> None:
        self.world = self._attach(self.ctx)
        sim = self.ctx.sim
        self._rng = rng_for(sim.seed, self.name)
        self._rng.gauss(0.0, sim.imu_gyro_bias_dps)  # the stream's first draw is the bias (GyroBias)
        self.gyro = GyroBias(sim, self.name)
        self.world.add_sensor(sim.imu_rate_hz, self._emit)
        self.ctx.publish(LinkState(self.ctx.clock.now(), self.name, True, "simulated"))

    def _emit(self, t: float) -> None:
        w, sim, g = self.world, self.ctx.sim, self._rng.gauss
        if self.name in w.muted:
            return
        yaw = math.degrees(w.pose.theta) + self.gyro.drift_deg(t) + g(0.0, sim.imu_yaw_noise_deg)
        yaw = (yaw + 180.0) % 360.0 - 180.0
        pitch = math.degrees(w.pitch) + g(0.0, sim.imu_tilt_noise_deg)
        roll = math.degrees(w.roll) + g(0.0, sim.imu_tilt_noise_deg)
        grav = 9.80665
        rate_noise = g(0.0, sim.imu_gyro_noise_dps) if sim.imu_gyro_noise_dps else 0.0
        self.ctx.publish(
            ImuSample(
                t, self.name, yaw, pitch, roll,
                rate_z=w.yaw_rate + math.radians(self.gyro.bias_dps(t) + rate_noise),
                accel_x=grav * math.sin(w.pitch), accel_y=-grav * math.sin(w.roll),
                accel_z=grav * math.cos(w.roll) * math.cos(w.pitch),
            )
        )


class SimPosition(PositionSensor, _SimDevice):
    async def start(self) -> None:
        self.world = self._attach(self.ctx)
        self._rng = rng_for(self.ctx.sim.seed, self.name)
        self.errors = PrismErrors(self.ctx.sim, self.name)
        self.track = PrismTrack(self.world, self.ctx.sim.prism_latency_s)
        self.world.add_sensor(self.ctx.sim.prism_rate_hz, self._emit)
        self.ctx.publish(LinkState(self.ctx.clock.now(), self.name, True, "simulated"))

    def _emit(self, t: float) -> None:
        if self.name in self.world.muted:
            return
        x, y, z = self.track.at(t)
        n = self.ctx.sim.prism_noise_m
        g = self._rng.gauss
        ox, oy = self.errors.outlier()
        if self.world.prism_lost or self.errors.in_dropout(t):  # no lock: a no-fix output, never an old one
            self.errors.lost_epochs += 1
            self.ctx.publish(PrismFix(t, self.name, 0.0, 0.0, 0.0, 0, 0.0, valid=False))
            return
        self.ctx.publish(PrismFix(t, self.name, x + ox + g(0.0, n), y + oy + g(0.0, n), z + g(0.0, n), 3, n))
