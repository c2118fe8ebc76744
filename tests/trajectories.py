"""Constructed trajectories for the pure estimator: an interlock-drive frame that pulls itself
along (strokes with a slip before the spikes grip), turns on the spot about one spike, and stands
while the spikes are set; with the sensors' errors (gyro bias and noise, prism noise, outliers,
dropouts, latency) under the test's control. No simulator, no asyncio: a test steps
``idrive.control.estimator.PoseFilter`` through it in well under a second."""

from __future__ import annotations

import math
import random
from collections.abc import Iterator
from dataclasses import dataclass, field

from hal.config import PrismMount

IMU_DT = 0.02
FIX_DT = 0.2
SLIDE_DT = 0.05
SPEED = 0.0415  # m/s, the slide at full command
STROKE = 1.12
SPIKE_X = -0.17  # body x of the spikes with the slide at the back (resistance_x + x2)
SPIKE_Y = 0.25


@dataclass
class Truth:
    t: float
    x: float
    y: float
    psi: float  # rad
    bias: float  # rad/s
    prism: tuple[float, float]


@dataclass
class Event:
    """One input for the filter, in time order: ``kind`` imu | slide | fix | spikes."""

    t: float
    kind: str
    values: tuple[float, ...]
    truth: Truth | None = None


@dataclass
class Sensors:
    bias_dps: float = 0.0
    bias_walk_dps: float = 0.0  # per sqrt(s)
    gyro_noise_dps: float = 0.0  # per sample
    prism_noise_m: float = 0.004
    outlier_p: float = 0.0
    outlier_m: float = 0.5
    dropouts: list[tuple[float, float]] = field(default_factory=list)  # (start, end) in s
    latency_s: float = 0.0
    extra_outliers: dict[int, tuple[float, float]] = field(default_factory=dict)  # fix index -> offset
    seed: int = 1


class Frame:
    """The frame's true motion, phase by phase; ``run`` yields the sensor events."""

    def __init__(self, mount: PrismMount, sensors: Sensors, x: float = 0.0, y: float = 0.0,
                 psi_deg: float = 0.0) -> None:
        self.mount = mount
        self.sn = sensors
        self.rng = random.Random(sensors.seed)
        self.x, self.y, self.psi = x, y, math.radians(psi_deg)
        self.u = STROKE  # slide at the front
        self.t = 0.0
        self.bias = math.radians(sensors.bias_dps)
        self.events: list[Event] = []
        self._next_fix = 0.0
        self._next_slide = 0.0
        self._fix_index = 0
        self._history: list[tuple[float, tuple[float, float]]] = []
        self.rate = 0.0
        self.speed = 0.0

    # ---- sensors ---------------------------------------------------------------------------------
    def prism(self) -> tuple[float, float]:
        ox, oy, _ = self.mount.offset_world(self.psi, 0.0, 0.0)
        return self.x + ox, self.y + oy

    def truth(self) -> Truth:
        return Truth(self.t, self.x, self.y, self.psi, self.bias, self.prism())

    def _tick(self) -> None:
        """After the motion of one IMU period: what the sensors report at self.t."""
        sn, g = self.sn, self.rng.gauss
        if sn.bias_walk_dps:
            self.bias += math.radians(g(0.0, sn.bias_walk_dps * math.sqrt(IMU_DT)))
        rate = self.rate + self.bias + (math.radians(g(0.0, sn.gyro_noise_dps)) if sn.gyro_noise_dps else 0.0)
        self._history.append((self.t, self.prism()))
        while self._next_slide <= self.t + 1e-9:
            self.events.append(Event(self._next_slide, "slide", (self.u, self.speed)))
            self._next_slide += SLIDE_DT
        self.events.append(Event(self.t, "imu", (rate, 0.0, 0.0, self.psi), self.truth()))
        while self._next_fix <= self.t + 1e-9:
            tf = self._next_fix
            self._next_fix += FIX_DT
            i = self._fix_index
            self._fix_index += 1
            if any(a <= tf < b for a, b in sn.dropouts):
                self.events.append(Event(tf, "fix", (math.nan, math.nan, 0.0, 0.0), self.truth()))
                continue
            px, py = self._prism_at(tf - sn.latency_s)
            px += g(0.0, sn.prism_noise_m)
            py += g(0.0, sn.prism_noise_m)
            u, a = self.rng.random(), self.rng.uniform(0.0, 2 * math.pi)
            if u < sn.outlier_p:
                px += sn.outlier_m * math.cos(a)
                py += sn.outlier_m * math.sin(a)
            if i in sn.extra_outliers:
                px += sn.extra_outliers[i][0]
                py += sn.extra_outliers[i][1]
            self.events.append(Event(tf, "fix", (px, py, max(sn.prism_noise_m, 0.001), 1.0), self.truth()))

    def _prism_at(self, t: float) -> tuple[float, float]:
        for tt, p in reversed(self._history):
            if tt <= t + 1e-9:
                return p
        return self._history[0][1]

    def _advance(self, dx: float, dy: float, dpsi: float, speed: float) -> None:
        self.x += dx
        self.y += dy
        self.psi += dpsi
        self.rate = dpsi / IMU_DT
        self.speed = speed
        self.t = round(self.t + IMU_DT, 9)
        self._tick()

    # ---- phases ----------------------------------------------------------------------------------
    def stand(self, seconds: float) -> Frame:
        for _ in range(round(seconds / IMU_DT)):
            self._advance(0.0, 0.0, 0.0, 0.0)
        return self

    def spikes(self, in_soil: bool) -> None:
        self.events.append(Event(self.t, "spikes", (1.0 if in_soil else 0.0,)))

    def contract(self, slip_m: float = 0.12, length: float = STROKE, yaw_dps: float = 0.0) -> Frame:
        """Slide to the back; the frame moves along its axis once the spikes grip (after the slip),
        turning slowly by ``yaw_dps`` (uneven soil)."""
        self.spikes(True)
        travel = 0.0
        while travel < length - 1e-9:
            step = min(SPEED * IMU_DT, length - travel)
            travel += step
            self.u -= step
            grip = travel > slip_m
            d = step if grip else 0.0
            dpsi = math.radians(yaw_dps) * IMU_DT if grip else 0.0
            pm = self.psi + 0.5 * dpsi
            self._advance(d * math.cos(pm), d * math.sin(pm), dpsi, -SPEED)
        self.speed = 0.0
        return self

    def expand(self) -> Frame:
        """Slide to the front with the spikes out of the soil: the frame stands."""
        self.spikes(False)
        travel = 0.0
        while travel < STROKE - 1e-9:
            step = min(SPEED * IMU_DT, STROKE - travel)
            travel += step
            self.u += step
            self._advance(0.0, 0.0, 0.0, SPEED)
        self.speed = 0.0
        return self

    def cycle(self, yaw_dps: float = 0.0) -> Frame:
        self.stand(4.0)
        self.contract(yaw_dps=yaw_dps)
        self.stand(4.0)
        self.expand()
        return self

    def turn_on_spot(self, degrees: float, stroke_deg: float = 30.0) -> Frame:
        """Strokes with one spike gripping, contraction and expansion in turn: the frame rotates
        about that spike while the slide moves (a left turn pulls on the right spike in a
        contraction and pushes on the left one in an expansion), standing between strokes while
        the spikes change."""
        left = degrees
        sign = 1.0 if degrees > 0 else -1.0
        contracting = self.u > 0.5 * STROKE
        while abs(left) > 1e-9:
            this = sign * min(abs(left), stroke_deg)
            left -= this
            self.stand(6.0)
            self.spikes(True)
            direction = -1.0 if contracting else 1.0  # slide travel
            side = -sign if contracting else sign
            sx, sy = self._to_world(SPIKE_X + self.u, side * SPIKE_Y)
            n = max(1, round(STROKE / (SPEED * IMU_DT)))
            dpsi = math.radians(this) / n
            for _ in range(n):
                self.u += direction * STROKE / n
                psi1 = self.psi + dpsi
                c, s = math.cos(psi1), math.sin(psi1)
                bx, by = SPIKE_X + self.u, side * SPIKE_Y
                x1, y1 = sx - (c * bx - s * by), sy - (s * bx + c * by)
                self._advance(x1 - self.x, y1 - self.y, dpsi, direction * SPEED)
            self.speed = 0.0
            contracting = not contracting
        return self

    def _to_world(self, bx: float, by: float) -> tuple[float, float]:
        c, s = math.cos(self.psi), math.sin(self.psi)
        return self.x + c * bx - s * by, self.y + s * bx + c * by


def feed(f: object, events: list[Event]) -> Iterator[tuple[Event, object]]:
    """Feed a ``PoseFilter`` the events; yields each event with what the filter returned."""
    from idrive.control.estimator import PoseFilter

    assert isinstance(f, PoseFilter)
    for ev in events:
        if ev.kind == "imu":
            rate, roll, pitch, yaw = ev.values
            yield ev, f.imu(ev.t, rate, roll, pitch, yaw)
        elif ev.kind == "slide":
            yield ev, f.slide(ev.t, ev.values[0], ev.values[1])
        elif ev.kind == "spikes":
            yield ev, f.spikes(bool(ev.values[0]))
        else:
            x, y, sigma, valid = ev.values
            yield ev, f.fix(ev.t, x, y, sigma, bool(valid) and math.isfinite(x))
