"""The simulated world's ground truth on ``/sim/truth`` (``hal.messages.SimTruth``), for review.

A world sensor at ``sim.truth_rate_hz``: the reference point and heading, the prism, the slide,
tilt, and the yaw-rate bias the IMU applies (recomputed from the seed by its own
``GyroBias``, not read from the IMU backend). The bench wing attaches it to a simulation's bus
(``idrive simulate --log`` records it); nothing in the daemon listens to it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from hal.config import SimConfig
from hal.messages import TOPIC_SIM_TRUTH, SimTruth
from sim_backends.sensors import GyroBias
from sim_backends.world import World


class TruthPublisher:
    def __init__(self, world: World, sim: SimConfig, publish: Callable[[str, SimTruth], None],
                 imu_device: str = "imu", rate_hz: float | None = None) -> None:
        self.world = world
        self.publish = publish
        self.gyro = GyroBias(sim, imu_device)
        self.rate_hz = rate_hz or sim.truth_rate_hz
        self.count = 0

    def start(self) -> None:
        self.world.add_sensor(self.rate_hz, self._emit)

    def sample(self, t: float) -> SimTruth:
        w = self.world
        px, py, _ = w.prism_position()
        return SimTruth(t, "sim", w.pose.x, w.pose.y, math.degrees(w.pose.theta), self.gyro.bias_dps(t),
                        px, py, w.u, math.degrees(w.roll), math.degrees(w.pitch))

    def _emit(self, t: float) -> None:
        # stamped with the world's time: the state is the one after this tick's physics
        self.count += 1
        self.publish(TOPIC_SIM_TRUTH, self.sample(self.world.t))
