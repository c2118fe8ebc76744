"""The simulated robot and its ground: one object, shared by every ``sim`` backend.

It steps on the injected clock (virtual time in simulations) at ``sim.tick_s``. Motion is
kinematic (``sim_backends.kinematics``): the frame moves only because a spike holds. Forces and
currents follow from the soil (``sim_backends.soil``) and the robot (``sim_backends.forces``);
``docs/model.md`` writes the model down. What makes it the paper's robot rather than an ideal one:

- a spike slips until what it holds (its load-displacement curve in this soil) matches the pull on
  it; so slip grows with the tool's draft and the castors' rolling resistance, and a spike whose
  pull exceeds what it can hold tears out and ploughs on at the remoulded strength;
- patches of harder soil make one spike slip longer than the other: small heading disturbances;
- a passive spike digs in only under a backward load and pulls out when dragged forward;
- the active spike's tip, where it pivots, trails its mount; dynamic weight transfer shifts the
  frame's centre of resistance during expansion (y, z);
- the castor wheels first have to swivel: the first turning stroke turns less;
- the slide drive holds its speed (closed-loop) with a duty that follows the load and the battery
  voltage; the motor's current follows the chain's force, the actuators' currents the soil's
  forces on them, and the lead-acid pack sags under the total.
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
from sim_backends import forces
from sim_backends.battery import Battery
from sim_backends.kinematics import Anchor, Pose, both_spikes_pose, grip, phi, pose_about
from sim_backends.soil import Soil, soil_from_config

ROLES = ("spike_left", "spike_right", "tool")
ROLL_PER_SPIKE_DEG = 1.5
PITCH_SINGLE_DEG = 0.4
TILT_TAU_S = 1.0
TORE_AFTER_M = 0.05  # a spike that held this far and lets go has torn out (less: it was still biting)
STALLED_ACTUATOR_A = 1.8  # an LA25 held against something it cannot move: past its over-current flag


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
    """One spike's state in the soil since it was last set (pushed in)."""

    side: int
    capable: bool = False  # set: in a mode and a direction in which it can hold
    gripping: bool = False  # holding: the frame follows the slide
    torn: bool = False  # as deep as it digs and holding less than the pull: it ploughs until set again
    lost: bool = False  # it held, then tore out (counted once per set)
    holding_n: float = 0.0  # what it holds at its set depth (soil, hardness patch, spread)
    depth: float = 1.0  # its depth / the set depth (a passive spike sits at half)
    d: float = 0.0  # its travel through the soil since it was set (it remoulds a sensitive soil)
    free: float = 0.0  # travel left with no bite at all (a stone or root gave way)
    release_after: float = math.inf  # an occasional slip: lose the grip after this much travel
    travel: float = 0.0  # slide travel since it gripped
    creep: float = 0.0  # of it, what the spike crept through the soil
    resist_n: float = 0.0  # what it resists now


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
        self.duty = 0.0
        self.slide_jammed = False  # fault injection: the slide cannot move
        # more fault-injection hooks (sim_backends.faults)
        self.default_stall_amps = self.stall_amps = sim.current_limit_a  # motor amps against a jam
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
        self._anchor_role = ""
        self._theta_model = 0.0
        self._both_at: tuple[Pose, float] | None = None
        self._creep = 0.0  # what the holding spikes crept since both gripped
        self._anchor_key: tuple[frozenset[str], int] = (frozenset(), 0)
        self.castor = 0.0  # -1 .. 1: swivelled for turning clockwise .. counter-clockwise; 0 = in line
        # forces, for the currents and the record (the simulator's truth)
        self.frame_force_n = 0.0  # what the ground resists the frame with
        self.chain_force_n = 0.0
        self.tearouts = 0  # spikes that tore out of the soil (held, then let go; or could never hold)
        self.battery = Battery(sim.battery_ah, sim.battery_soc, sim.battery_resistance_ohm)
        self.energy_wh = 0.0  # drawn from the pack: the electrical truth the power monitor estimates
        self.charge_ah = 0.0
        wrng = rng_for(sim.seed, "soil")
        lam = self.soil.hardness_wavelength_m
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
        dragged, single = self._step_spikes(u0, du)
        self.yaw_rate = (self.pose.theta - theta0) / dt
        self._step_tilt(dt, du)
        self._step_power(dt, act_current, dragged, single)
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

    # ---- spikes and frame: who holds, what the frame resists, where it goes -----------------------
    def _set_holding(self, role: str, g: SpikeGrip, active: bool) -> None:
        """A spike was set: what it can hold here (the soil, its mode, the patch it went into)."""
        soil = self.soil
        bx = self.geo.spike_x(self.u)
        here = self.hardness(*self.pose.to_world(bx, g.side * self.geo.spike_lateral_m))
        mid = self.hardness(*self.pose.to_world(bx, 0.0))
        hard = max(0.2, 1.0 + soil.hardness_gain * (here - mid))
        spread = max(0.2, 1.0 + soil.holding_jitter * self.rng.gauss(0.0, 1.0))
        g.holding_n = soil.holding_n * hard * spread
        g.depth = 1.0 if active else 0.5
        g.gripping = g.torn = g.lost = False
        g.d = g.free = g.travel = g.creep = g.resist_n = 0.0
        g.release_after = math.inf

    def castor_load_n(self) -> float:
        """Weight on the castors: the robot's, less what set spikes press into the ground."""
        press = sum(self.soil.press_n for g in self.grips.values() if g.capable)
        return max(0.1 * self.geo.weight_n, self.geo.weight_n - press)

    def frame_resistance(self, gripping: frozenset[str], direction: int) -> float:
        """What the ground resists the frame with when the ``gripping`` spikes hold (docs/model.md §2)."""
        soil, geo = self.soil, self.geo
        draft = soil.draft_n(geo.tool_depth_m, self.v) if self.tool_lowered() else 0.0
        load = self.castor_load_n()
        if len(gripping) != 1:
            return forces.straight_resistance(soil.rolling_resistance, load, draft)
        (role,) = gripping
        s_eff, x_eff = self._resistance(self.u, direction, self.grips[role].side)
        rho2 = s_eff * s_eff + x_eff * x_eff
        dx_du = 1.0 - ((geo.y1_m - geo.y2_m) / geo.stroke_m if direction > 0 else 0.0)
        rolling = forces.turning_resistance(soil.rolling_resistance, load, geo.castors, s_eff, x_eff, dx_du)
        # the tool point moves with A and swings with the frame's rotation
        tool_arm = abs(geo.tool_x_m - geo.resistance_x_m)
        tool_rate = abs(x_eff) / math.sqrt(rho2) + tool_arm * abs(s_eff) / rho2
        return rolling + draft * tool_rate

    def _slipping(self, g: SpikeGrip, ds: float) -> None:
        """A spike dragged ``ds`` through the soil without holding: being raked, it digs deeper (down to
        the deepest it can go) and resists with what it holds there."""
        if g.free > 0.0:
            g.free -= ds
            g.resist_n = 0.0
            if g.free <= 0.0:
                g.free = 0.0  # a fresh bite beyond the stone
            return
        self._drag(g, ds)

    def _drag(self, g: SpikeGrip, ds: float) -> None:
        geo = self.geo
        g.d += ds
        g.depth = min(geo.spike_max_depth_m / geo.spike_depth_m, g.depth + ds * geo.spike_dig_rate / geo.spike_depth_m)
        g.resist_n = self.soil.holding(g.holding_n, g.depth, g.d)

    def _bottomed(self, g: SpikeGrip) -> bool:
        return g.depth >= self.geo.spike_max_depth_m / self.geo.spike_depth_m - 1e-9

    def _step_spikes(self, u0: float, du: float) -> tuple[float, bool]:
        """Who holds after this tick, and the frame's move. Returns (force of spikes dragged through
        the soil with nothing holding, whether one spike alone holds)."""
        direction = 0 if abs(du) < 1e-12 else (1 if du > 0 else -1)
        tol = self.geo.actuators.tolerance_mm
        capable: list[tuple[str, SpikeGrip]] = []
        for role, g in self.grips.items():
            act = self.actuators[role]
            depth = self._depth(role)
            active = depth >= 2.0 - tol / 50.0 and not act.moving
            passive = 1.0 - 0.1 <= depth < 2.0 - tol / 50.0
            can = active or (passive and direction < 0) or (passive and g.gripping and direction <= 0)
            if not can:
                g.capable = g.gripping = g.torn = False
                g.resist_n = 0.0
                continue
            if not g.capable:
                g.capable = True
                self._set_holding(role, g, active)
            capable.append((role, g))
        ds = abs(du)
        dragged = 0.0
        if direction != 0 and capable:
            holding = [(r, g) for r, g in capable if g.gripping]
            if holding:
                self.frame_force_n = frame = self.frame_resistance(frozenset(r for r, _ in holding), direction)
                share = self.frame_resistance(frozenset(r for r, _ in capable), direction) / len(capable)
                for _r, g in capable:
                    if not g.gripping:
                        self._slipping(g, ds)
                        dragged += g.resist_n
                        if not g.torn and g.free <= 0.0 and g.resist_n >= share:
                            self._grip(g)  # it bit again: it takes its share from the next tick on
                self._hold(holding, max(0.0, frame - dragged) / len(holding), ds)
                dragged = 0.0  # the frame moves: the chain pulls the frame's resistance, not the drag
            else:
                demand = self.frame_resistance(frozenset(r for r, _ in capable), direction) / len(capable)
                self.frame_force_n = 0.0
                for _r, g in capable:
                    self._slipping(g, ds)
                    dragged += g.resist_n
                    if g.torn or g.free > 0.0:
                        continue
                    if g.resist_n >= demand:
                        self._grip(g)
                    elif self._bottomed(g):  # as deep as it goes and still less than the pull
                        g.torn = True
                        if not g.lost:
                            g.lost = True
                            self.tearouts += 1
        single = sum(1 for g in self.grips.values() if g.gripping) == 1
        self._move_frame(u0, direction)
        return dragged, single

    def _grip(self, g: SpikeGrip) -> None:
        g.gripping = True
        g.travel = 0.0
        # under the draft of the lowered tool a stone or root sometimes gives way
        loaded = self.tool_lowered() and self.rng.random() < self.soil.slip_event_p
        g.release_after = self.rng.uniform(0.1, 0.7) if loaded else math.inf

    def _hold(self, holding: list[tuple[str, SpikeGrip]], load: float, ds: float) -> None:
        """Spikes holding ``load`` each over ``ds`` of slide travel: they creep in a soil that does,
        remould it as they go, and tear out when what is left of it holds less than the load."""
        soil = self.soil
        creep = 0.0
        for _r, g in holding:
            g.travel += ds
            if g.travel >= g.release_after:  # the stone gives way: no bite for a while
                g.gripping = False
                g.free = self.rng.uniform(0.02, soil.slip_event_m)
                g.release_after = math.inf
                continue
            h = soil.holding(g.holding_n, g.depth, g.d)
            if soil.creep_per_m > 0.0 and h > 0.0:
                c = min(ds, soil.creep_per_m * min(1.0, load / h) ** soil.creep_exponent * ds)
                self._drag(g, c)
                g.creep += c
                creep += c
                h = g.resist_n
            g.resist_n = min(h, load)
            if h < load:
                # the load grew (the other spike let go) or the soil softened: it is dragged on and
                # digs deeper; if it is as deep as it goes, it cannot hold again
                g.gripping = False
                if g.travel >= TORE_AFTER_M and not g.lost:
                    g.lost = True  # it held, and now the soil gives way: a tear-out
                    self.tearouts += 1
                if self._bottomed(g):
                    g.torn = True
        self._creep += creep / len(holding)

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
                side = self.grips[role].side
                s_eff, x_eff = self._resistance(u0, direction, side)
                self._anchor = grip(self.pose, side, geo.pivot_x(u0), geo.spike_lateral_m, s_eff, x_eff)
                self._anchor_role = role
                self._theta_model = self.pose.theta
            elif len(gripping) == 2:
                self._both_at = (self.pose, geo.spike_x(u0))
                self._creep = 0.0
        if self._anchor is not None:
            a = self._anchor
            s_eff, x_eff = self._resistance(self.u, direction, a.side)
            model = a.psi - phi(a.side, s_eff, x_eff)
            d_model = model - self._theta_model
            self._theta_model = model
            theta = self.pose.theta + self._castor_gain(d_model) * d_model
            self.pose = pose_about(a.sx, a.sy, geo.pivot_x(self.u), a.side * geo.spike_lateral_m, theta)
        elif self._both_at is not None:
            bx = geo.spike_x(self.u) - direction * self._creep  # the spikes crept back through the soil
            self.pose = both_spikes_pose(self._both_at[0], self._both_at[1], bx)
            self.castor *= math.exp(-abs(self.u - u0) / geo.castors.realign_m)

    def _castor_gain(self, d_model: float) -> float:
        """The share of the model's rotation the frame makes while its castors swivel (docs/model.md §4):
        crosswise_gain with the castors in line for another motion, 1 once they have swivelled; they
        swivel over about trail / reach of the frame's rotation."""
        c = self.geo.castors
        sign = 1.0 if d_model > 0 else -1.0
        gain = c.crosswise_gain + (1.0 - c.crosswise_gain) * max(0.0, self.castor * sign)
        turned = abs(math.degrees(gain * d_model))
        self.castor = sign - (sign - self.castor) * math.exp(-turned / c.swivel_deg)
        return gain

    def _resistance(self, u: float, direction: int, side: int) -> tuple[float, float]:
        """(s_eff, x_eff) of an active spike's tip from A: weight transfer shifts A during expansion only,
        forward by y and to the left by z (body frame)."""
        geo = self.geo
        if direction > 0:
            f = u / geo.stroke_m
            y = geo.y2_m + (geo.y1_m - geo.y2_m) * f
            z = geo.z2_m + (geo.z1_m - geo.z2_m) * f
        else:
            y = z = 0.0
        return geo.spike_lateral_m - side * z, geo.pivot_x(u) - (geo.resistance_x_m + y)

    def _step_tilt(self, dt: float, du: float) -> None:
        d_l, d_r = self._depth("spike_left"), self._depth("spike_right")
        roll_t = math.radians(ROLL_PER_SPIKE_DEG) * (max(0.0, d_l - 1.0) - max(0.0, d_r - 1.0))
        single = self._anchor is not None and du > 0
        pitch_t = math.radians(PITCH_SINGLE_DEG) if single else 0.0
        k = min(1.0, dt / TILT_TAU_S)
        self.roll += (roll_t + self.roll_offset - self.roll) * k
        self.pitch += (pitch_t - self.pitch) * k

    # ---- currents --------------------------------------------------------------------------------
    def _actuator_force(self, role: str, act: ActuatorSim, travel: float) -> float:
        """The soil's force against an LA25 moving ``travel`` mm: pushing a spike in (tip resistance and
        sleeve friction over the depth reached), pulling it out, pushing the tool in."""
        p, soil = self.geo.actuators, self.soil
        x = act.position_mm
        if role == "tool":
            contact = (p.tool_raised_mm + p.tool_lowered_mm) / 2
            if x <= contact:
                return 0.0
            return soil.tool_penetration_n if travel > 0 else 0.3 * soil.tool_penetration_n
        if x <= p.passive_mm:
            return 0.0
        f = min(1.0, (x - p.passive_mm) / (p.active_mm - p.passive_mm))
        return soil.penetration_n * (0.6 + 0.4 * f) if travel > 0 else soil.extraction_n * f

    def _actuator_current(self, role: str, act: ActuatorSim, travel: float) -> float:
        cfg = self.cfg
        if act.extra_current_a:
            act.current_a = act.extra_current_a + (cfg.actuator_move_a if travel else 0.0)
        elif act.stalled and abs(act.target_mm - act.position_mm) > 1e-6:
            act.current_a = STALLED_ACTUATOR_A
        elif not travel:
            act.current_a = 0.0
        else:
            act.current_a = forces.actuator_amps(cfg.actuator_move_a, cfg.actuator_n_per_a,
                                                 self._actuator_force(role, act, travel))
        return act.current_a

    def _step_power(self, dt: float, act_current: float, dragged: float, single: bool) -> None:
        cfg, drive = self.cfg, self.geo.drive
        moving = abs(self.v) >= 1e-5
        frame = self.frame_force_n if any(g.gripping for g in self.grips.values()) else 0.0
        self.chain_force_n = forces.chain_force(drive, self.geo.spike_lateral_m, frame, dragged, single) \
            if moving else 0.0
        if self.stalled:
            motor = self.stall_amps
        elif not moving:
            motor = 0.0
        else:
            motor = forces.motor_amps(drive, self.chain_force_n)
        el = forces.electrics(drive, self.v, motor, self.battery.volts)
        self.motor_amps = motor + self.extra_motor_a
        self.duty = el.duty
        self.battery_amps_ctrl = el.battery_a
        amps = self.battery_amps_ctrl + act_current + cfg.electronics_a
        self.battery.step(amps, dt)
        self.energy_wh += self.battery.volts * amps * dt / 3600.0
        self.charge_ah += amps * dt / 3600.0

    # ---- what the sensors see ----------------------------------------------------------------
    def prism_position(self) -> tuple[float, float, float]:
        """The prism in the world, through yaw, pitch and roll of the frame (the lever arm)."""
        ox, oy, oz = self.geo.prism.offset_world(self.pose.theta, self.pitch, self.roll)
        return self.pose.x + ox, self.pose.y + oy, oz


def world_for(clock: Clock, geometry: RobotGeometry, sim: SimConfig, resources: SharedResources) -> World:
    """The one world of this process's simulated robot (shared through ``SharedResources``)."""
    world: World = resources.get_or_create("sim.world", lambda: World(clock, geometry, sim))
    return world


