"""Facades over the HAL backends (the bleak pattern): they own the invariants — limits, and a record
of every command on the bus — while the backend only does I/O."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hal.interfaces import Actuator, Device, DeviceContext, DeviceSimulator, Imu, PositionSensor, SlideDrive
from hal.messages import ActuatorCommand, SlideCommand, SpikeMode, ToolMode, topic_for
from hal.registry import simulator_class
from idrive.bus import Bus
from idrive.config import DEVICES, AppConfig, resolve_backend


class SlideFacade:
    def __init__(self, backend: SlideDrive, bus: Bus, ctx: DeviceContext) -> None:
        self.backend = backend
        self._bus = bus
        self._ctx = ctx
        self.name = backend.name

    def _record(self, kind: str, value: float = 0.0) -> None:
        msg = SlideCommand(self._ctx.clock.now(), self.name, kind, value)
        self._bus.publish(topic_for(msg), msg)

    def drive(self, command: float) -> None:
        command = max(-1.0, min(1.0, command))
        self._record("drive", command)
        self.backend.drive(command)

    def stop(self) -> None:
        self._record("stop")
        self.backend.stop()

    def emergency_stop(self) -> None:
        self._record("estop")
        self.backend.emergency_stop()

    def release(self) -> None:
        """Release the controller's e-stop, then an explicit stop: never resume an old speed."""
        self._record("release")
        self.backend.release()
        self.stop()


class ActuatorFacade:
    def __init__(self, backend: Actuator, bus: Bus, ctx: DeviceContext) -> None:
        self.backend = backend
        self._bus = bus
        self._ctx = ctx
        self.name = backend.name
        self.target_mm: float | None = None
        self.commanded_t = 0.0

    def move_to(self, position_mm: float, speed_pct: float = 100.0) -> None:
        self.target_mm = position_mm
        self.commanded_t = self._ctx.clock.now()
        msg = ActuatorCommand(self.commanded_t, self.name, "move", position_mm, speed_pct)
        self._bus.publish(topic_for(msg), msg)
        self.backend.move_to(position_mm, speed_pct)

    def stop(self) -> None:
        self.target_mm = None
        msg = ActuatorCommand(self._ctx.clock.now(), self.name, "stop")
        self._bus.publish(topic_for(msg), msg)
        self.backend.stop()


@dataclass
class Devices:
    slide: SlideFacade
    actuators: dict[str, ActuatorFacade]  # "left", "right", "tool"
    imu: Imu
    position: PositionSensor
    all: list[Device]


ROLE_OF = {"spike_left": "left", "spike_right": "right", "tool": "tool"}


def spike_mm(cfg: AppConfig, mode: SpikeMode) -> float:
    a = cfg.robot.actuators
    return {SpikeMode.RETRACTED: a.retracted_mm, SpikeMode.PASSIVE: a.passive_mm, SpikeMode.ACTIVE: a.active_mm}[mode]


def tool_mm(cfg: AppConfig, mode: ToolMode) -> float:
    a = cfg.robot.actuators
    return a.tool_lowered_mm if mode is ToolMode.LOWERED else a.tool_raised_mm


def mode_at(cfg: AppConfig, role: str, position_mm: float) -> str | None:
    """The spike mode or tool position an actuator stands at, or None if between."""
    a = cfg.robot.actuators
    table = _mode_tables(a)[role == "tool"]
    tol = a.tolerance_mm
    for mode, mm in table:
        if abs(position_mm - mm) <= tol:
            return mode
    return None


_TABLES: dict[int, tuple[Any, tuple[tuple[tuple[str, float], ...], ...]]] = {}


def _mode_tables(a: Any) -> tuple[tuple[tuple[str, float], ...], ...]:
    """(spike modes, tool positions) of one actuator config, built once per config object (an actuator
    state arrives 30 times a second); the object is kept so its id cannot be reused."""
    hit = _TABLES.get(id(a))
    if hit is None or hit[0] is not a:
        if len(_TABLES) > 64:
            _TABLES.clear()
        spikes = (("retracted", a.retracted_mm), ("passive", a.passive_mm), ("active", a.active_mm))
        tool = (("raised", a.tool_raised_mm), ("lowered", a.tool_lowered_mm))
        hit = _TABLES[id(a)] = (a, (spikes, tool))
    return hit[1]


async def start_simulators(cfg: AppConfig, ctx: DeviceContext) -> tuple[list[DeviceSimulator], dict[str, dict]]:
    """Open the protocol simulators the config asks for; returns them and each driver's overrides."""
    sims: list[DeviceSimulator] = []
    overrides: dict[str, dict[str, Any]] = {}
    for name in DEVICES:
        dev = getattr(cfg.devices, name)
        if dev.simulator is not None:
            sim = simulator_class(dev.simulator)(name, ctx)
            overrides[name] = await sim.start()
            sims.append(sim)
    return sims, overrides


def build_devices(cfg: AppConfig, ctx: DeviceContext, bus: Bus,
                  overrides: dict[str, dict[str, Any]] | None = None) -> Devices:
    """Instantiate every configured backend (validated settings); nothing is opened yet."""
    made: dict[str, Device] = {}
    for name in DEVICES:
        cls, settings = resolve_backend(name, getattr(cfg.devices, name), (overrides or {}).get(name))
        made[name] = cls(name, settings, ctx)
    slide, imu, pos = made["slide"], made["imu"], made["position"]
    assert isinstance(slide, SlideDrive) and isinstance(imu, Imu) and isinstance(pos, PositionSensor)
    acts = {}
    for name, role in ROLE_OF.items():
        dev = made[name]
        assert isinstance(dev, Actuator)
        acts[role] = ActuatorFacade(dev, bus, ctx)
    return Devices(SlideFacade(slide, bus, ctx), acts, imu, pos, list(made.values()))
