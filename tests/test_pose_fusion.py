"""Pose fusion: the estimator's pose at the IMU's rate, lever arm corrected with roll and pitch."""

from __future__ import annotations

import bisect
import math

import pytest

from hal.config import PrismMount
from hal.messages import ImuSample, PrismFix
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import validate_config
from idrive.control.pose import PoseEstimator
from idrive.control.records import PoseRecord
from idrive.control.supervisor import Supervisor
from tests.conftest import mission


def test_five_degrees_of_roll_corrected_within_a_centimetre() -> None:
    # noise off: this measures the correction, not the prism's ±4 mm
    cfg = validate_config({"robot": {"prism": {"x_m": 0.0, "y_m": 0.0, "z_m": 0.8}},
                           "sim": {"prism_noise_m": 0.0, "imu_tilt_noise_deg": 0.0}})
    poses: list[PoseRecord] = []
    truth_t: list[float] = []
    truth: list[tuple[float, float]] = []
    fixes: list[PrismFix] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        bus.listen(lambda t, m: poses.append(m), ["/pose"])
        bus.listen(lambda t, m: fixes.append(m), ["/position/fix"])

    async def tilt(sup: Supervisor) -> None:
        await sup.wait_ready()
        world = sup.devices.slide.backend.world  # type: ignore[union-attr]
        world.roll_offset = math.radians(5.0)

        def record(t: float) -> None:
            truth_t.append(t)
            truth.append((world.pose.x, world.pose.y))
        world.add_sensor(100.0, record)

    simulate(cfg, mission("paper-straight"), setup=setup, extra_tasks=[tilt])
    late = [p for p in poses if p.t > 30.0 and p.valid]
    errors = []
    for p in late:
        i = min(bisect.bisect_left(truth_t, p.t), len(truth_t) - 1)
        errors.append(math.hypot(p.x_m - truth[i][0], p.y_m - truth[i][1]))
    assert max(errors) < 0.01
    # without the correction the prism is 0.8 m * sin(5°) ≈ 7 cm off to the side
    raw_side = [abs(f.y_m) for f in fixes if f.t > 30.0]
    assert sum(raw_side) / len(raw_side) == pytest.approx(0.8 * math.sin(math.radians(5.0)), abs=0.005)
    # the pose topic runs at the IMU's rate
    span = late[-1].t - late[0].t
    assert len(late) / span == pytest.approx(50.0, rel=0.05)


def test_a_pose_at_every_imu_sample_and_a_lost_fix_never_passes_as_fresh() -> None:
    """The estimator's pose comes at the IMU's rate, without waiting for the next fix; before the
    first fix it is not valid; a no-fix epoch is counted, moves nothing and is never used."""
    from hal.config import RobotGeometry
    from hal.messages import SlideTelemetry

    est = PoseEstimator(RobotGeometry(prism=PrismMount(x_m=0.0, y_m=0.0, z_m=0.0)))
    est.on_slide(SlideTelemetry(0.0, "slide", 0, 1.12, 0.0, 0.0, 0.0, 25.0))
    first = est.on_imu(ImuSample(0.0, "imu", 0.0, 0.0, 0.0))
    assert not first.valid
    rec = est.on_fix(PrismFix(0.0, "position", 1.0, 2.0, 0.0, 3, 0.004))
    assert rec.outcome == "init" and rec.x_m == pytest.approx(1.0) and rec.used == 0
    poses = [est.on_imu(ImuSample(i * 0.02, "imu", 0.0, 0.0, 0.0)) for i in range(1, 11)]
    assert all(p.valid and p.x_m == pytest.approx(1.0) and p.y_m == pytest.approx(2.0) for p in poses)
    assert [round(p.t, 2) for p in poses] == [round(0.02 * i, 2) for i in range(1, 11)]
    lost = est.on_fix(PrismFix(0.2, "position", 0.0, 0.0, 0.0, 0, 0.0, valid=False))
    assert lost.outcome == "invalid" and lost.dropped == 1 and lost.used == 0
    after = est.on_imu(ImuSample(0.22, "imu", 0.0, 0.0, 0.0))
    assert after.valid and (after.x_m, after.y_m) == pytest.approx((1.0, 2.0))  # not pulled to (0, 0)
    est.on_imu(ImuSample(0.24, "imu", 0.0, 0.0, 0.0))
    used = est.on_fix(PrismFix(0.4, "position", 1.001, 2.0, 0.0, 3, 0.004))
    assert used.outcome == "used" and used.used == 1 and used.dropped == 1


def test_mount_offset_rotations() -> None:
    m = PrismMount(x_m=1.0, y_m=0.0, z_m=0.0)
    assert m.offset_world(math.pi / 2, 0.0, 0.0) == pytest.approx((0.0, 1.0, 0.0))
    up = PrismMount(x_m=0.0, y_m=0.0, z_m=1.0)
    # roll about the forward axis tips the mast to the right (-y) for positive roll
    assert up.offset_world(0.0, 0.0, math.radians(90))[1] == pytest.approx(-1.0)


