"""The simulated world's physics against the paper's equations, and virtual time."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from hal.config import RobotGeometry
from idrive.control.cycle import predicted_turn_deg
from idrive.vtime import run_virtual
from sim_backends.battery import Battery, open_circuit_volts
from sim_backends.kinematics import Pose, grip, single_spike_pose, turn_angle


def test_single_spike_contraction_matches_equation_1() -> None:
    geo = RobotGeometry()
    s, x1, x2 = geo.spike_lateral_m, geo.x1_m, geo.x2_m
    pose = Pose(0.0, 0.0, 0.0)
    anchor = grip(pose, +1, geo.spike_x(geo.stroke_m), s, s, x1)  # left spike
    end = single_spike_pose(anchor, geo.spike_x(0.0), s, s, x2, 1.0)
    alpha = math.degrees(turn_angle(s, x1, s, x2))
    assert alpha == pytest.approx(21.0, abs=0.1)  # the paper's uncalibrated α
    assert math.degrees(end.theta) == pytest.approx(-alpha, abs=1e-9)  # left spike: clockwise
    # the spike did not move in the soil
    assert end.to_world(geo.spike_x(0.0), s) == pytest.approx(pose.to_world(geo.spike_x(geo.stroke_m), s))


def test_prediction_equation_2_with_paper_shift() -> None:
    # the paper's uncalibrated geometry: the spike pivots under its mount, A shifts 0.15 m forward
    geo = RobotGeometry(y1_m=0.15, y2_m=0.15, z1_m=0.0, z2_m=0.0, spike_trail_m=0.0)
    assert predicted_turn_deg(geo, "expansion") == pytest.approx(31.6, abs=0.2)  # the paper's β ≈ 32°
    assert predicted_turn_deg(geo, "contraction") == pytest.approx(21.0, abs=0.1)
    # the simulator's: the active spike's tip trails its mount, A also shifts sideways (body frame)
    sim = RobotGeometry()
    alpha = predicted_turn_deg(sim, "contraction")
    beta_left, beta_right = predicted_turn_deg(sim, "expansion", side=1), predicted_turn_deg(sim, "expansion", side=-1)
    assert alpha == pytest.approx(24.85, abs=0.1) and beta_left == pytest.approx(37.16, abs=0.1)
    assert beta_right - beta_left == pytest.approx(2.88, abs=0.05)  # z to the left: a right turn turns more


def test_battery_sags_and_discharges() -> None:
    b = Battery(17.0, 1.0, 0.1)
    b.step(3.0, 3600.0)
    assert b.soc == pytest.approx(1.0 - 3.0 / 17.0)
    assert b.volts == pytest.approx(open_circuit_volts(b.soc) - 0.3)


def test_virtual_time_runs_an_hour_instantly() -> None:
    async def main() -> tuple[float, bool]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await asyncio.sleep(3600.0)
        timed_out = False
        try:
            async with asyncio.timeout(10.0):
                await asyncio.sleep(20.0)
        except TimeoutError:
            timed_out = True
        return loop.time() - t0, timed_out

    w0 = time.perf_counter()
    elapsed, timed_out = run_virtual(main())
    assert elapsed == pytest.approx(3610.0) and timed_out
    assert time.perf_counter() - w0 < 5.0
