"""The pose estimator as a pure class, stepped through constructed trajectories
(``tests/trajectories.py``): heading from the track with a biased gyro, a turn on the spot,
gating, dead reckoning through a dropout, time alignment, a reset after the frame was pushed."""

from __future__ import annotations

import itertools
import math

import pytest

from hal.config import RobotGeometry
from idrive.control.estimator import FilterParams, FixResult, PoseFilter
from tests.trajectories import Event, Frame, Sensors, feed

GEO = RobotGeometry()


def run(frame: Frame, params: FilterParams | None = None) -> tuple[PoseFilter, list[tuple[Event, float, float]],
                                                                  list[tuple[Event, FixResult]]]:
    """Feed the frame's events; returns the filter, (imu event, position error, heading error deg)
    after each IMU sample, and each fix with its result."""
    f = PoseFilter(GEO, params or FilterParams())
    errors: list[tuple[Event, float, float]] = []
    fixes: list[tuple[Event, FixResult]] = []
    for ev, res in feed(f, frame.events):
        if ev.kind == "imu" and f.initialised:
            tr = ev.truth
            assert tr is not None
            _, x, y, psi = f.pose()
            errors.append((ev, math.hypot(x - tr.x, y - tr.y), math.degrees(psi - tr.psi)))
        elif ev.kind == "fix":
            assert isinstance(res, FixResult)
            fixes.append((ev, res))
    return f, errors, fixes


def test_straight_rows_learn_the_heading_and_the_gyro_bias() -> None:
    """0.01 °/s of bias (36 °/h) with the VN-100's rate noise, rows at 37°: after the first cycles
    the heading is known to a fraction of a degree and the bias to a tenth of itself."""
    fr = Frame(GEO.prism, Sensors(bias_dps=0.01, gyro_noise_dps=0.025), psi_deg=37.0)
    for i in range(8):
        fr.cycle(yaw_dps=0.03 * (-1) ** i)  # the soil turns the frame a little, each stroke another way
    f = PoseFilter(GEO)
    c, s = math.cos(math.radians(37.0)), math.sin(math.radians(37.0))
    along, across, heading = [], [], []
    fixes = []
    for ev, res in feed(f, fr.events):
        if ev.kind == "fix":
            fixes.append(res)
        if ev.kind == "imu" and ev.t > 150.0 and ev.truth is not None:
            _, x, y, psi = f.pose()
            ex, ey = x - ev.truth.x, y - ev.truth.y
            along.append(abs(c * ex + s * ey))
            across.append(abs(-s * ex + c * ey))
            heading.append(abs(math.degrees(psi - ev.truth.psi)))
    assert max(heading) < 0.3
    assert max(across) < 0.004  # what weeding needs
    # along the track the pose now lags for a moment when the spikes grip (the slip's end is not
    # known in advance): 8 mm per prism period until the fixes have shown it
    assert max(along) < 0.02 and sorted(along)[len(along) // 2] < 0.002
    assert f.bias_dps == pytest.approx(0.01, abs=0.001)
    assert f.heading_sigma_deg < 0.3 and f.position_sigma_m < 0.005
    assert {r.outcome for r in fixes if r is not None} <= {"init", "used", "gated"}


def test_a_180_degree_turn_on_the_spot_right_with_a_biased_gyro() -> None:
    """Standing first (the gyro's reading is its bias), then 180° to the right on the spot about
    one spike at a time, straight away from a 30° heading prior: the heading after the turn is
    right within 1°. Without the bias learned it would be 2° off (0.01 °/s over 200 s)."""
    fr = Frame(GEO.prism, Sensors(bias_dps=0.01, gyro_noise_dps=0.025), psi_deg=10.0)
    fr.stand(8.0)
    fr.turn_on_spot(-180.0)
    fr.stand(2.0)
    turn_s = fr.t - 8.0
    assert 0.01 * turn_s > 1.9  # what an uncorrected gyro would be off by
    f, errors, _ = run(fr)
    assert abs(errors[-1][2]) < 1.0
    assert f.bias_dps == pytest.approx(0.01, abs=0.002)
    assert errors[-1][1] < 0.01


def test_a_two_metre_outlier_is_gated_counted_and_moves_nothing() -> None:
    fr = Frame(GEO.prism, Sensors(extra_outliers={150: (2.0, 0.0)}), psi_deg=0.0)
    fr.cycle().cycle()
    f, errors, fixes = run(fr)
    (ev, res), = [(e, r) for e, r in fixes if r.outcome == "gated"]
    assert ev.t == pytest.approx(150 * 0.2)
    assert res.d2 > 1e4 and res.innovation_m == pytest.approx(2.0, abs=0.01)
    assert f.gated == 1 and f.consecutive_gated == 0  # the next fix was used again
    # the estimate did not move: the error right after it is that of right before
    around = [p for e, p, _ in errors if 150 * 0.2 - 1.0 < e.t < 150 * 0.2 + 1.0]
    assert max(around) < 0.01


def test_without_fixes_it_dead_reckons_with_a_growing_covariance() -> None:
    """55 s without a fix, from the end of one contraction to the start of the next: the position
    sigma grows while the frame is pulled, stays put while it cannot move (spikes out, slide
    expanding), and grows fastest where the model knows least — a stroke's start, when the spikes
    may still slip; the true error stays inside 3 sigma; the first fix back brings it down."""
    fr = Frame(GEO.prism, Sensors(dropouts=[(85.0, 140.0)]), psi_deg=20.0)
    for _ in range(3):
        fr.cycle()  # contractions from 4 s, 66 s, 128 s (27 s each), expansions from 35 s, 97 s
    f = PoseFilter(GEO)
    seen: list[tuple[float, float, float]] = []  # t, sigma, true error of the pose now
    for ev, _res in feed(f, fr.events):
        if ev.kind == "fix" and f.initialised and ev.truth is not None:
            _, x, y, _ = f.pose()
            seen.append((ev.t, f.position_sigma_m, math.hypot(x - ev.truth.x, y - ev.truth.y)))

    def sigma(t0: float, t1: float) -> list[float]:
        return [s for t, s, _ in seen if t0 <= t < t1]

    inside = [s for s in seen if 85.0 < s[0] < 140.0]
    sig = [s for _, s, _ in inside]
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(sig))  # never shrinks without fixes
    pulled, standing, next_start = sigma(85.5, 93.0), sigma(95.0, 128.5), sigma(129.0, 140.0)
    assert pulled[-1] > 2 * pulled[0]
    assert max(standing) - min(standing) < 0.001
    assert next_start[-1] > 5 * standing[-1] > 0.05
    assert all(e < 3 * s for _, s, e in inside)
    after = [s for s in seen if s[0] >= 140.0]
    assert after[1][1] < 0.01 and after[1][2] < 0.01
    assert f.invalid == 275  # 55 s of no-fix epochs at 5 Hz


def test_fixes_are_time_aligned_to_the_imu_with_the_configured_latency() -> None:
    """Fixes 0.2 s late (8 mm of travel at the slide's speed): told the latency, the filter puts
    each where the frame was when it was measured; not told, it lags along the track."""
    fr = Frame(GEO.prism, Sensors(latency_s=0.2, prism_noise_m=0.001), psi_deg=0.0)
    for _ in range(3):
        fr.cycle()

    def moving_rms(params: FilterParams) -> float:
        _, errors, _ = run(fr, params)
        moving, last_x = [], None
        for e, p, _ in errors:
            assert e.truth is not None
            if e.t > 60.0 and last_x is not None and e.truth.x != last_x:
                moving.append(p)
            last_x = e.truth.x
        return math.sqrt(sum(p * p for p in moving) / len(moving))

    aligned = moving_rms(FilterParams(prism_latency_s=0.2, prism_sigma_min_m=0.001))
    ignored = moving_rms(FilterParams(prism_latency_s=0.0, prism_sigma_min_m=0.001))
    assert aligned < 0.002
    assert ignored > 2 * aligned


def test_a_frame_pushed_aside_is_found_again_after_a_run_of_gated_fixes() -> None:
    """A 10 cm jump of the frame that no sensor but the prism sees (pushed while it stood): the
    fixes are gated as outliers until ``reset_after_gated`` of them agree, then the filter starts
    again from them — with its heading doubt widened — and is right to a few mm."""
    fr = Frame(GEO.prism, Sensors(), psi_deg=0.0)
    fr.cycle()
    fr.stand(1.0)
    fr.y += 0.10  # pushed
    fr.stand(5.0)
    fr.cycle()
    f, errors, fixes = run(fr, FilterParams(reset_after_gated=5))
    outcomes = [r.outcome for _, r in fixes]
    i = outcomes.index("reset")
    assert outcomes[i - 4:i] == ["gated"] * 4 and f.resets == 1
    assert errors[-1][1] < 0.005
