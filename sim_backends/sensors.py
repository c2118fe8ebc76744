"""Sensor error models of the simulated robot: the gyro's bias and noise, the prism's noise,
dropouts, outliers and latency.

The simple backends (``sim_backends.backends``) and the protocol simulators (VN-100, Trimble)
share these, so a seed gives the same errors whichever way a device is simulated. The bias is a
pure function of (seed, device, time): the truth publisher (``sim_backends.truth``) builds its own
``GyroBias`` for the same device and records exactly the bias the IMU applies, without reaching
into the IMU backend.

- Gyro: ``bias(t) = b0 + walk(t)``; ``b0`` is ``sim.imu_gyro_bias_fixed_dps`` or a seeded draw of
  spread ``sim.imu_gyro_bias_dps``, the walk a seeded random walk of ``sim.imu_gyro_bias_walk_dps``
  per √s sampled on a 1 s grid (linear between), white noise ``sim.imu_gyro_noise_dps`` per
  sample on the rate. The IMU's own yaw drifts by ``∫ bias dt`` (its filter integrates the rate).
- Prism: Gaussian noise ``sim.prism_noise_m``; a dropout of ``sim.prism_dropout_s`` every
  ``sim.prism_dropout_every_s`` (seeded phase) during which the instrument reports no fix (lost
  lock); with probability ``sim.prism_outlier_p`` per epoch an outlier ``sim.prism_outlier_m`` off
  in a random horizontal direction (a reflection, the wrong target); the position reported is the
  prism's ``sim.prism_latency_s`` before the epoch goes out.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

from hal.config import SimConfig
from sim_backends.world import World, rng_for

KNOT_S = 1.0  # the bias walk's grid


class GyroBias:
    """The z-rate bias of one simulated gyro (°/s) and its integral, deterministic for a seed."""

    def __init__(self, sim: SimConfig, name: str) -> None:
        # the first draw of the device's own stream, as before the walk existed: same seed, same b0
        drawn = rng_for(sim.seed, name).gauss(0.0, sim.imu_gyro_bias_dps)
        self.b0 = sim.imu_gyro_bias_fixed_dps if sim.imu_gyro_bias_fixed_dps is not None else drawn
        self.walk_dps = sim.imu_gyro_bias_walk_dps
        self._rng = rng_for(sim.seed, name + "/bias_walk")
        self._w = [0.0]  # walk at the knots
        self._c = [0.0]  # its integral at the knots (°)

    def _extend(self, k: int) -> None:
        step = self.walk_dps * math.sqrt(KNOT_S)
        while len(self._w) <= k + 1:
            w0 = self._w[-1]
            w1 = w0 + (self._rng.gauss(0.0, step) if step else 0.0)
            self._c.append(self._c[-1] + 0.5 * (w0 + w1) * KNOT_S)
            self._w.append(w1)

    def bias_dps(self, t: float) -> float:
        if not self.walk_dps or t <= 0.0:
            return self.b0
        k = int(t // KNOT_S)
        self._extend(k)
        f = t / KNOT_S - k
        return self.b0 + self._w[k] + f * (self._w[k + 1] - self._w[k])

    def drift_deg(self, t: float) -> float:
        """∫ bias from 0 to t: how far the IMU's own yaw has drifted."""
        if t <= 0.0:
            return 0.0
        if not self.walk_dps:
            return self.b0 * t
        k = int(t // KNOT_S)
        self._extend(k)
        tau = t - k * KNOT_S
        w0, w1 = self._w[k], self._w[k + 1]
        return self.b0 * t + self._c[k] + w0 * tau + 0.5 * (w1 - w0) * tau * tau / KNOT_S


class PrismErrors:
    """What is wrong with one prism epoch: lost (a dropout), an outlier offset, or just noise."""

    def __init__(self, sim: SimConfig, name: str) -> None:
        self.sim = sim
        every, dur = sim.prism_dropout_every_s, sim.prism_dropout_s
        self.dropouts = every > 0.0 and dur > 0.0
        self.phase = rng_for(sim.seed, name + "/dropout").uniform(0.0, every) if self.dropouts else 0.0
        self._rng = rng_for(sim.seed, name + "/outlier")
        self.outliers = 0
        self.lost_epochs = 0
        self.queued: deque[tuple[float, float]] = deque()  # test hook: the next epochs' offsets (m)

    def in_dropout(self, t: float) -> bool:
        if not self.dropouts or t < self.phase:
            return False
        return (t - self.phase) % self.sim.prism_dropout_every_s < self.sim.prism_dropout_s

    def outlier(self) -> tuple[float, float]:
        """The horizontal offset of this epoch: (0, 0), or ``prism_outlier_m`` in a random direction.
        Two draws every epoch, so the stream does not depend on how many were outliers."""
        u, a = self._rng.random(), self._rng.uniform(0.0, 2.0 * math.pi)
        if self.queued:
            self.outliers += 1
            return self.queued.popleft()
        if u >= self.sim.prism_outlier_p:
            return 0.0, 0.0
        self.outliers += 1
        m = self.sim.prism_outlier_m
        return m * math.cos(a), m * math.sin(a)


class PrismTrack:
    """The prism's recent positions, so an epoch can report where it was ``latency`` ago.

    With no latency configured it is the world's prism now and keeps no history."""

    def __init__(self, world: World, latency_s: float) -> None:
        self.world = world
        self.latency_s = latency_s
        self._t: deque[float] = deque()
        self._p: deque[tuple[float, float, float]] = deque()
        if latency_s > 0.0:
            world.add_sensor(1.0 / world.cfg.tick_s, self._record)

    def _record(self, t: float) -> None:
        self._t.append(self.world.t)
        self._p.append(self.world.prism_position())
        horizon = self.world.t - self.latency_s - 1.0
        while len(self._t) > 2 and self._t[1] < horizon:
            self._t.popleft()
            self._p.popleft()

    def at(self, t: float) -> tuple[float, float, float]:
        """The prism at the epoch ``t`` minus the latency (interpolated between world ticks)."""
        if self.latency_s <= 0.0 or not self._t:
            return self.world.prism_position()
        tm = t - self.latency_s
        ts = self._t
        i = bisect.bisect_left(ts, tm)
        if i <= 0:
            return self._p[0]
        if i >= len(ts):
            return self._p[-1]
        f = (tm - ts[i - 1]) / (ts[i] - ts[i - 1]) if ts[i] > ts[i - 1] else 1.0
        a, b = self._p[i - 1], self._p[i]
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))
