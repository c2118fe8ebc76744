"""The simulated robot and its ground: one object, shared by every ``sim`` backend.

It steps on the injected clock (virtual time in simulations) at ``sim.tick_s``. Motion is
kinematic (``sim_backends.kinematics``): the frame moves only because a spike grips. What makes it
the paper's robot rather than an ideal one:

- spikes slip while they penetrate before they grip (about 0.12 m of a 1.12 m stroke when both
  pull the lowered tool, so a straight cycle advances ~1 m), with a seeded spread per spike and
  stroke, which gives the small heading disturbances of fig. 7;
- a passive spike digs in only under a backward load and pulls out when dragged forward;
- dynamic weight transfer shifts the frame's centre of resistance during expansion (y, z);
- the castor wheels first have to swivel: the first turning strokes turn less;
- actuators travel at a finite speed, the slide accelerates, currents follow the load, and the
  lead-acid battery sags under it.
"""

from __future__ import annotations

import asyncio
import math
import random
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from hal.clock import Clock
from hal.config import RobotGeometry, SimConfig
from hal.interfaces import SharedResources
from sim_backends.battery import Battery
from sim_backends.kinematics import Anchor, Pose, both_spikes_pose, grip, single_spike_pose
from sim_backends.soil import Soil, soil_from_config

ROLES = ("spike_left", "spike_right", "tool")
STALL_AMPS = 8.0
ROLL_PER_SPIKE_DEG = 1.5
PITCH_SINGLE_DEG = 0.4
TILT_TAU_S = 1.0
CASTOR_REALIGN_M = 0.5


def rng_for(seed: int, name: str) -> random.Random:
    """An independent, reproducible stream per sensor, so adding one sensor changes no other."""
    return random.Random(seed * 1_000_003 + zlib.crc32(name.encode()))


class ActuatorSim:
    def __init__(self, speed_mmps: float, position_mm: float) -> None:
        self.speed_mmps = speed_mmps
        self.position_mm = position_mm
        self.target_mm = position_mm
        self.speed_pct = 100.0
        self.moving = False
        self.current_a = 0.0
        self.stalled = False  # held against something it cannot move (fault injection)
        self.extra_current_a = 0.0  # fault injection: a short in the motor
        self.error_code = 0  # fault injection: what the actuator reports (0 = none)

    def move_to(self, position_mm: float, speed_pct: float) -> None:
        self.target_mm = position_mm
        self.speed_pct = max(1.0, min(100.0, speed_pct))

    def stop(self) -> None:
        self.target_mm = self.position_mm

    def step(self, dt: float) -> float:
        """Advance; returns the signed travel (mm) of this step."""
        err = self.target_mm - self.position_mm
        if abs(err) < 1e-6 or self.stalled:
            self.moving = False
            return 0.0
        step = math.copysign(min(abs(err), self.speed_mmps * self.speed_pct / 100.0 * dt), err)
        self.position_mm += step
        self.moving = True
        return step


@dataclass
class SpikeGrip:
    side: int
    capable: bool = False
    gripping: bool = False
    slip_need: float = 0.0
    slip_done: float = 0.0
    release_after: float = math.inf  # an occasional slip: lose the grip after this much travel
    travel: float = 0.0


@dataclass(frozen=True, slots=True)
class _Sensor:
    period: float
    fn: Callable[[float], None]


class World:
    def __init__(self, clock: Clock, geometry: RobotGeometry, sim: SimConfig) -> None:
        self.clock = clock
        self.geo = geometry
        self.cfg = sim
        self.soil: Soil = soil_from_config(sim.soil)
        self.rng = rng_for(sim.seed, "world")
        self.pose = Pose(sim.start_x_m, sim.start_y_m, math.radians(sim.start_heading_deg))
        self.roll = 0.0  # rad
        self.pitch = 0.0
        self.roll_offset = 0.0  # rad: a side slope (and a test hook for the lever-arm correction)
        self.yaw_rate = 0.0  # rad/s
        # slide
        self.u = geometry.stroke_m if sim.start_slide_m is None else min(sim.start_slide_m, geometry.stroke_m)
        self.v = 0.0
        self.command = 0.0
        self.command_t = -math.inf
        self.watchdog_s: float | None = None
        self.estopped = False
        self.stalled = False
        self.motor_amps = 0.0
        self.battery_amps_ctrl = 0.0
        self.slide_jammed = False  # fault injection: the slide cannot move
        # more fault-injection hooks (sim_backends.faults)
        self.default_stall_amps = self.stall_amps = STALL_AMPS  # motor amps against a jam
        self.extra_motor_a = 0.0
        self.slide_fault_flags = 0  # extra Roboteq ?FF bits in the slide's telemetry
        self.battery_sag_v = 0.0
        self.prism_lost = False
        self.muted: set[str] = set()  # devices whose frames are lost (silent, garbage, bad checksum)
        # actuators and spikes
        pos = geometry.actuators
        self.actuators: dict[str, ActuatorSim] = {
            "spike_left": ActuatorSim(sim.actuator_speed_mmps, pos.retracted_mm),
            "spike_right": ActuatorSim(sim.actuator_speed_mmps, pos.retracted_mm),
            "tool": ActuatorSim(sim.actuator_speed_mmps, pos.tool_raised_mm),
        }
        self.grips = {"spike_left": SpikeGrip(+1), "spike_right": SpikeGrip(-1)}
        self._anchor: Anchor | None = None
        self._both_at: tuple[Pose, float] | None = None
        self._anchor_key: tuple[frozenset[str], int] = (frozenset(), 0)
        self._anchor_gain = 1.0
        self.castor = 0.0  # 0 = aligned for straight travel, 1 = swivelled for turning
        self.battery = Battery(sim.battery_ah, sim.battery_soc, sim.battery_resistance_ohm)
        wrng = rng_for(sim.seed, "soil")
        lam = self.soil.hard_wavelength_m
        self._waves = []
        for _ in range(3):
            k = 2 * math.pi / (lam * wrng.uniform(0.6, 1.6))
            a = wrng.uniform(0, 2 * math.pi)
            self._waves.append((1 / 3 ** 0.5, k * math.cos(a), k * math.sin(a), wrng.uniform(0, 2 * math.pi)))
        self._sensors: list[_Sensor] = []
        self._due: list[float] = []
        self.t = 0.0
        self.ticks = 0

    # ---- set-up ------------------------------------------------------------------------------
    def add_sensor(self, rate_hz: float, fn: Callable[[float], None]) -> None:
        self._sensors.append(_Sensor(1.0 / rate_hz, fn))
        self._due.append(self.clock.now())

    def actuator(self, role: str) -> ActuatorSim:
        return self.actuators[role]

    # ---- slide commands (what the motor controller does with them) ---------------------------
    def drive(self, command: float) -> None:
        self.command_t = self.clock.now()
        self.command = 0.0 if self.estopped else max(-1.0, min(1.0, command))

    def emergency_stop(self) -> None:
        self.estopped = True
        self.command = 0.0

    def release(self) -> None:
        self.estopped = False
        self.command = 0.0

    # ---- the tick ----------------------------------------------------------------------------
    async def run(self) -> None:
        """Step every ``tick_s`` from a timer callback rather than a sleeping task: a simulated day is
        millions of ticks, and a bare timer costs a fraction of a task wake-up. A failing step
        fails this task, so it still reaches the supervisor's TaskGroup and its safe-stop path."""
        loop = asyncio.get_running_loop()
        failed: asyncio.Future[None] = loop.create_future()
        tick = self.cfg.tick_s
        offset = loop.time() - self.clock.now()  # clock time -> loop time
        next_t = self.clock.now() + tick
        handle: asyncio.TimerHandle | None = None

        def on_tick() -> None:
            nonlocal next_t, handle
            try:
                self.step(tick)
            except BaseException as exc:  # handed to the awaiting task, so the group sees it
                if not failed.done():
                    failed.set_exception(exc)
                return
            next_t += tick
            handle = loop.call_at(next_t + offset, on_tick)

        handle = loop.call_at(next_t + offset, on_tick)
        try:
            await failed
        finally:
            if handle is not None:
                handle.cancel()

    def step(self, dt: float) -> None:
        self.t = now = self.clock.now()
        self.ticks += 1
        act_current = 0.0
        for role, act in self.actuators.items():
            travel = act.step(dt)
            act_current += self._actuator_current(role, act, travel)
        u0 = self.u
        self._step_slide(now, dt)
        du = self.u - u0
        theta0 = self.pose.theta
        self._step_spikes(u0, du)
        dtheta = self.pose.theta - theta0
        self.yaw_rate = dtheta / dt
        if dtheta:
            self.castor = 1.0 - (1.0 - self.castor) * math.exp(-abs(math.degrees(dtheta)) / self.soil.castor_lag_deg)
        elif len([g for g in self.grips.values() if g.gripping]) == 2 and du:
            self.castor *= math.exp(-abs(du) / CASTOR_REALIGN_M)
        self._step_tilt(dt, du)
        self._step_power(dt, act_current)
        for i, s in enumerate(self._sensors):
            while self._due[i] <= now + 1e-9:
                s.fn(self._due[i])
                self._due[i] += s.period

    def _step_slide(self, now: float, dt: float) -> None:
        if self.watchdog_s is not None and now - self.command_t > self.watchdog_s:
            self.command = 0.0
        target_v = 0.0 if self.slide_jammed else self.command * self.cfg.slide_speed_mps
        dv = target_v - self.v
        lim = self.cfg.slide_accel_mps2 * dt
        self.v += max(-lim, min(lim, dv))
        u = self.u + self.v * dt
        stroke = self.geo.stroke_m
        self.stalled = self.slide_jammed and self.command != 0.0
        if u <= 0.0 or u >= stroke:
            u = min(stroke, max(0.0, u))
            if (u <= 0.0 and self.command < 0) or (u >= stroke and self.command > 0):
                self.stalled = True
            self.v = 0.0
        self.u = u

    def _depth(self, role: str) -> float:
        """0 = retracted .. 1 = passive .. 2 = active, from the actuator's extension."""
        p = self.geo.actuators
        x = self.actuators[role].position_mm
        if x <= p.passive_mm:
            return max(0.0, (x - p.retracted_mm) / (p.passive_mm - p.retracted_mm))
        return 1.0 + min(1.0, (x - p.passive_mm) / (p.active_mm - p.passive_mm))

    def hardness(self, x: float, y: float) -> float:
        """Soil hardness (about -1..1) at a world point: a few seeded plane waves, so patches of harder
        soil make one spike slip longer than the other and the heading wanders (paper fig. 7)."""
        return sum(a * math.sin(kx * x + ky * y + ph) for a, kx, ky, ph in self._waves)

    def tool_lowered(self) -> bool:
        p = self.geo.actuators
        return self.actuators["tool"].position_mm > (p.tool_raised_mm + p.tool_lowered_mm) / 2

    def _step_spikes(self, u0: float, du: float) -> None:
        direction = 0 if abs(du) < 1e-12 else (1 if du > 0 else -1)
        tol = self.geo.actuators.tolerance_mm
        capable_now = []
        for role, g in self.grips.items():
            act = self.actuators[role]
            depth = self._depth(role)
            active = depth >= 2.0 - tol / 50.0 and not act.moving
            passive = 1.0 - 0.1 <= depth < 2.0 - tol / 50.0
            capable = active or (passive and direction < 0) or (passive and g.gripping and direction <= 0)
            if not capable:
                g.capable = g.gripping = False
                g.slip_done = 0.0
                continue
            if not g.capable:
                g.capable = True
                g.slip_done = 0.0
                g.slip_need = -1.0  # drawn when the situation is known (below)
            capable_now.append((role, g, active))
        n_capable = len(capable_now)
        for _role, g, active in capable_now:
            if g.slip_need < 0:
                if not active:
                    base = self.soil.slip_passive_m
                elif n_capable == 2 and self.tool_lowered():
                    base = self.soil.slip_pull_m
                else:
                    base = self.soil.slip_turn_m
                # harder soil under one spike than the other: that one slips longer, the frame turns
                # (relative to the slide's midpoint, so the mean advance per cycle stays the paper's)
                bx = self.geo.spike_x(self.u)
                here = self.hardness(*self.pose.to_world(bx, g.side * self.geo.spike_lateral_m))
                mid = self.hardness(*self.pose.to_world(bx, 0.0))
                hard = self.soil.hard_gain * (here - mid)
                jitter = self.soil.slip_jitter * self.rng.gauss(0.0, 1.0)
                g.slip_need = max(0.0, base * (1.0 + hard + jitter))
            if not g.gripping and direction != 0:
                g.slip_done += abs(du)
                if g.slip_done >= g.slip_need:
                    g.gripping = True
                    g.travel = 0.0
                    # under the draft of the lowered tool the soil sometimes gives way
                    loaded = self.tool_lowered() and self.rng.random() < self.soil.slip_event_p
                    g.release_after = self.rng.uniform(0.1, 0.7) if loaded else math.inf
            elif g.gripping and direction != 0:
                g.travel += abs(du)
                if g.travel >= g.release_after:  # the soil gives way under this spike for a while
                    g.gripping = False
                    g.slip_done = 0.0
                    g.slip_need = self.rng.uniform(0.02, self.soil.slip_event_m)
        self._move_frame(u0, direction)

    def _move_frame(self, u0: float, direction: int) -> None:
        gripping = frozenset(r for r, g in self.grips.items() if g.gripping)
        geo = self.geo
        if not gripping:
            self._anchor = None
            self._both_at = None
            self._anchor_key = (gripping, 0)
            return
        if direction == 0:
            return
        key = (gripping, direction)
        if key != self._anchor_key:
            self._anchor_key = key
            self._anchor = None
            self._both_at = None
            if len(gripping) == 1:
                (role,) = gripping
                s_eff, x_eff = self._resistance(u0, direction)
                side = self.grips[role].side
                self._anchor = grip(self.pose, side, geo.spike_x(u0), geo.spike_lateral_m, s_eff, x_eff)
                self._anchor_gain = self.soil.castor_gain0 + (1.0 - self.soil.castor_gain0) * self.castor
            elif len(gripping) == 2:
                self._both_at = (self.pose, geo.spike_x(u0))
        if self._anchor is not None:
            s_eff, x_eff = self._resistance(self.u, direction)
            self.pose = single_spike_pose(
                self._anchor, geo.spike_x(self.u), geo.spike_lateral_m, s_eff, x_eff, self._anchor_gain
            )
        elif self._both_at is not None:
            self.pose = both_spikes_pose(self._both_at[0], self._both_at[1], geo.spike_x(self.u))

    def _resistance(self, u: float, direction: int) -> tuple[float, float]:
        """(s_eff, x_eff) of the spikes from A: weight transfer shifts A during expansion only."""
        geo = self.geo
        if direction > 0:
            f = u / geo.stroke_m
            y = geo.y2_m + (geo.y1_m - geo.y2_m) * f
            z = geo.z2_m + (geo.z1_m - geo.z2_m) * f
        else:
            y = z = 0.0
        return geo.spike_lateral_m - z, geo.spike_x(u) - (geo.resistance_x_m + y)

    def _step_tilt(self, dt: float, du: float) -> None:
        d_l, d_r = self._depth("spike_left"), self._depth("spike_right")
        roll_t = math.radians(ROLL_PER_SPIKE_DEG) * (max(0.0, d_l - 1.0) - max(0.0, d_r - 1.0))
        single = self._anchor is not None and du > 0
        pitch_t = math.radians(PITCH_SINGLE_DEG) if single else 0.0
        k = min(1.0, dt / TILT_TAU_S)
        self.roll += (roll_t + self.roll_offset - self.roll) * k
        self.pitch += (pitch_t - self.pitch) * k

    def _actuator_current(self, role: str, act: ActuatorSim, travel: float) -> float:
        cfg = self.cfg
        if act.extra_current_a:
            act.current_a = act.extra_current_a + (cfg.actuator_move_a if travel else 0.0)
        elif act.stalled and abs(act.target_mm - act.position_mm) > 1e-6:
            act.current_a = 2.0 * cfg.actuator_dig_a
        elif not travel:
            act.current_a = 0.0
        elif role != "tool" and travel > 0 and act.position_mm > self.geo.actuators.passive_mm:
            act.current_a = cfg.actuator_dig_a
        else:
            act.current_a = cfg.actuator_move_a
        return act.current_a

    def _step_power(self, dt: float, act_current: float) -> None:
        cfg = self.cfg
        n_grip = sum(1 for g in self.grips.values() if g.gripping)
        slipping = any(g.capable and not g.gripping for g in self.grips.values())
        if self.stalled:
            motor = self.stall_amps
        elif abs(self.v) < 1e-5:
            motor = 0.0
        elif n_grip == 2:
            motor = cfg.motor_pull_tool_a if self.tool_lowered() else cfg.motor_pull_a
        elif n_grip == 1:
            motor = cfg.motor_turn_a
        elif slipping:
            motor = 0.5 * (cfg.motor_return_a + cfg.motor_pull_tool_a)
        else:
            motor = cfg.motor_return_a
        self.motor_amps = motor + self.extra_motor_a
        self.battery_amps_ctrl = motor * max(abs(self.command), abs(self.v) / cfg.slide_speed_mps)
        self.battery.step(self.battery_amps_ctrl + act_current + cfg.electronics_a, dt)

    # ---- what the sensors see ----------------------------------------------------------------
    def prism_position(self) -> tuple[float, float, float]:
        """The prism in the world, through yaw, pitch and roll of the frame (the lever arm)."""
        ox, oy, oz = self.geo.prism.offset_world(self.pose.theta, self.pitch, self.roll)
        return self.pose.x + ox, self.pose.y + oy, oz


def world_for(clock: Clock, geometry: RobotGeometry, sim: SimConfig, resources: SharedResources) -> World:
    """The one world of this process's simulated robot (shared through ``SharedResources``)."""
    world: World = resources.get_or_create("sim.world", lambda: World(clock, geometry, sim))
    return world


