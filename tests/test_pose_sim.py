"""The pose estimator in the daemon, on the simulated robot against its truth (``/sim/truth``,
which only the test reads): dropouts pause past the bound and resume by themselves, outliers are
gated and counted, the heading survives a turn on the spot with a biased gyro, and the filter
is honest about its uncertainty (NEES). Short missions: seconds of CPU each."""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path
from typing import Any

import pytest

from hal.messages import SlideCommand
from idrive.bench.inject import fault_task, injector_for, resume_when_clear
from idrive.bench.nav import CHI2_3_95, TruthLog, config_for, nav_run
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import validate_config
from idrive.control._state import Phase
from idrive.control.mission import parse_mission
from idrive.control.records import EstimateRecord, FaultRecord, StatusRecord
from idrive.control.sequence import Transition
from idrive.control.supervisor import Supervisor
from sim_backends.faults import FaultSpec
from tests.conftest import mission


def test_a_20_s_dropout_pauses_only_past_the_bound_and_resumes_by_itself() -> None:
    """The prism loses the robot for 20 s from 20 s into paper-straight (early in a contraction,
    when the spikes may still be slipping: the model knows least): a warning at once, dead
    reckoning while the position sigma it adds stays under the bound (15 cm), a pause once it
    crosses it, and — fixes back, the estimate converged — the mission goes on by itself and
    finishes. Nothing moved while paused."""
    cfg = validate_config({})
    bound = cfg.estimator.max_position_sigma_m
    seen: list[Any] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        bus.listen(lambda t, m: seen.append(m), ["/nav/estimate", "/fault", "/fsm/transition", "/slide/cmd"])

    r = simulate(cfg, mission("paper-straight"), setup=setup,
                 extra_tasks=[fault_task([FaultSpec(20.0, "position", "lost", 20.0)], operator=False)])
    assert r["final_state"] == "IDLE" and r["cycles"] == 5
    faults = [m for m in seen if isinstance(m, FaultRecord)]
    warn = next(f for f in faults if f.cause == "stale_prism")
    pause = next(f for f in faults if f.cause == "pose_uncertain")
    assert 20.0 < warn.t < 21.5 and warn.action == "warn"
    assert pause.action == "pause" and pause.values["position_sigma_m"] > bound
    assert pause.t > 25.0  # it dead-reckoned for seconds first
    estimates = [m for m in seen if isinstance(m, EstimateRecord) and 20.0 < m.t < 40.0]
    assert {e.outcome for e in estimates} == {"invalid"} and len(estimates) == pytest.approx(100, abs=1)
    before = [e for e in estimates if e.t < pause.t - 0.25]
    assert len(before) > 20 and all(e.drift_sigma_m <= bound for e in before)
    assert before[-1].drift_sigma_m > 5 * before[0].drift_sigma_m  # it grew all the while
    moves = [m for m in seen if isinstance(m, Transition) and m.table == "supervisor" and m.from_state != m.to_state]
    paused = next(m for m in moves if m.to_state == "PAUSED")
    resumed = next(m for m in moves if m.from_state == "PAUSED")
    assert paused.t == pytest.approx(pause.t, abs=0.01)
    assert resumed.to_state == "RUNNING" and resumed.event == "resume"
    assert 40.0 < resumed.t < 43.0  # fixes back at 40 s, converged at once, clear_s 1 s
    drives = [m for m in seen if isinstance(m, SlideCommand) and m.kind == "drive" and m.value != 0.0
              and paused.t < m.t < resumed.t]
    assert drives == []


def test_a_2_m_outlier_is_gated_counted_in_status_and_recorded(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    kept: dict[str, Any] = {}

    def setup(sup: Supervisor, bus: Bus) -> None:
        kept["sup"] = sup

    async def jump(sup: Supervisor) -> None:
        await sup.clock.sleep_until(30.0)  # mid-contraction
        sup.devices.position.errors.queued.append((2.0, 0.0))  # type: ignore[attr-defined]

    m = parse_mission({"steps": [{"maneuver": "straight", "cycles": 1}]}, 1.12)
    simulate(validate_config({}), m, setup=setup, extra_tasks=[jump], log_path=str(log))
    sup: Supervisor = kept["sup"]
    assert sup.pose.filter.gated == 1 and sup.status_record().fixes_gated == 1

    from idrive.review.logs import iter_messages

    estimates: list[Any] = []
    statuses: list[Any] = []
    poses: list[tuple[float, Any]] = []
    for topic, _t, msg in iter_messages(log, {"/nav/estimate", "/status", "/pose", "/sim/truth"}):
        if topic == "/nav/estimate":
            estimates.append(msg)
        elif topic == "/status":
            statuses.append(msg)
        elif topic == "/pose":
            poses.append((_t, msg))
    (gated,) = [e for e in estimates if e.outcome == "gated"]
    assert 30.0 <= gated.t <= 30.25 and gated.innovation_m == pytest.approx(2.0, abs=0.02) and gated.d2 > 1e4
    assert gated.gated == 1
    assert [s.fixes_gated for s in statuses if isinstance(s, StatusRecord) and s.t > gated.t + 1.0][:1] == [1]
    # the pose did not jump: consecutive poses (50 Hz) a second either side of it move by the
    # frame's motion (0.8 mm at 4 cm/s) and the usual corrections (a few mm, the heading still
    # settling in the first stroke), never by anything of the outlier's size; across it, by the motion
    near = [(t, (p["pose"]["position"]["x"], p["pose"]["position"]["y"])) for t, p in poses
            if gated.t - 1.0 < t < gated.t + 1.0]
    steps = [(b[0], math.dist(a[1], b[1])) for a, b in itertools.pairwise(near)]
    assert len(steps) > 90 and max(d for _, d in steps) < 0.006
    across = [d for t, d in steps if gated.t - 0.01 < t < gated.t + 0.03]
    assert across and max(across) < 0.0012


def test_heading_after_a_180_degree_turn_right_on_the_spot_with_a_biased_gyro() -> None:
    """0.01 °/s of bias and the VN-100's rate noise; 180° to the right on the spot, closed loop on
    the estimate: its heading at the end is right within 1° — the IMU's own yaw, integrating the
    bias over the ~4 minutes, would be off by more than 2°."""
    cfg = validate_config({"sim": {"imu_gyro_bias_fixed_dps": 0.01, "imu_gyro_noise_dps": 0.025}})
    m = parse_mission({"steps": [{"maneuver": "turn", "direction": "right", "heading_deg": 180}]}, 1.12)
    log = TruthLog()
    imu_yaw: list[float] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        log.attach(bus)
        bus.listen(lambda t, s: imu_yaw.append(s.yaw_deg), ["/imu/imu"])

    r = simulate(cfg, m, setup=setup, truth=True)
    assert r["final_state"] == "IDLE"
    truth = log.truth[-1]
    assert truth.heading_deg == pytest.approx(-180.0, abs=10.0)  # it did turn right, about 180°
    assert abs(log.heading_err[-1][1]) < 1.0
    imu_err = (imu_yaw[-1] - truth.heading_deg + 180.0) % 360.0 - 180.0
    assert abs(imu_err) > 1.5 and log.truth[-1].t > 150.0  # the IMU alone: well over the estimate's 1°


def test_the_estimate_is_honest_about_its_uncertainty_nees() -> None:
    """A 6 m row (~8 simulated minutes, 2500 prism epochs) with the bench's hard sensors (0.01 °/s bias with a walk,
    rate noise, 5 s dropouts every minute, 1 % outliers, 0.1 s latency): the NEES of (x, y,
    heading) at every prism epoch stays inside the 95 % band of chi-square(3) for ≥ 90 % of the
    epochs (2.5 % above and below it for a perfect filter), no more than 5 % above it (over-
    confidence is the danger), and the mean over epochs a minute apart lies inside its own band."""
    run = nav_run(3, 37.0, 6.0)
    nees = run["nees"]
    assert run["final_state"] == "IDLE" and nees["epochs"] > 2000
    assert nees["in_band"] >= 0.90 and nees["above_band"] <= 0.05
    lo, hi = nees["independent_band"]
    assert lo <= nees["independent_mean"] <= hi
    assert CHI2_3_95[0] < nees["mean"] < CHI2_3_95[1]
    (row,) = run["rows"]
    assert row["truth_max_m"] < 0.05 and abs(row["end_error_m"]) < 0.03
    # the daemon's own cross-track figures (from its estimate) agree with the truth's within 1 cm
    assert abs(row["daemon_rms_m"] - row["truth_rms_m"]) < 0.01 and abs(row["daemon_max_m"] - row["truth_max_m"]) < 0.01


def test_config_for_gives_the_hard_sensors() -> None:
    cfg = config_for(2)
    assert cfg.sim.imu_gyro_bias_fixed_dps == -0.01 and cfg.sim.prism_dropout_s == 5.0
    assert cfg.estimator.prism_latency_s == cfg.sim.prism_latency_s == 0.1



@pytest.mark.parametrize("blind_s", [12.0, 35.0, 90.0])
def test_a_dropout_in_the_rows_last_contraction_does_not_carry_it_past_the_end(blind_s: float) -> None:
    """The prism goes blind as the row's last contraction starts (at a stroke's start the filter
    does not yet know how well the spikes grip, so dead reckoning alone has the frame stand still
    while it moves: before this, seed 5 ended a 100 m row 9 cm past its end that way). The
    slide's travel is capped at what is left plus the spikes' measured slip, and the robot stands
    and waits for a fix before it decides: the row ends within 3 cm. Blind for longer than
    ``nav.end_wait_s`` (60 s), it pauses naming the row's end; resumed with fixes back, it ends."""
    cfg = config_for(3, True, prism_dropout_s=0.0, prism_dropout_every_s=0.0, prism_outlier_p=0.0)
    seen: list[Any] = []
    blind: dict[str, float] = {}

    async def blind_at_the_end(sup: Supervisor) -> None:
        await sup.wait_ready()
        inj = injector_for(sup)
        while not (sup.fsm.row is not None and sup.fsm.phase is Phase.SET_CONTRACT
                   and sup.fsm.row.final_goal() is not None):
            await asyncio.sleep(0.05)
        spec = FaultSpec(sup.now(), "position", "lost", blind_s)
        blind["t"] = sup.now()
        inj.apply(spec)
        await sup.clock.sleep_until(spec.end_s)
        inj.revert(spec)
        await resume_when_clear(sup)

    def setup(sup: Supervisor, bus: Bus) -> None:
        log.attach(bus)
        bus.listen(lambda t, m: seen.append(m), ["/fsm/transition", "/fault"])

    log = TruthLog()
    r = simulate(cfg, row_mission(6.0), setup=setup, truth=True, extra_tasks=[blind_at_the_end])
    assert r["final_state"] == "IDLE" and "t" in blind
    (fig,) = log.rows()
    assert abs(fig["end_error_m"]) < 0.03
    moves = [m for m in seen if isinstance(m, Transition)]
    waits = [m for m in moves if m.to_state == "await_fix" and m.from_state == "cycle_end"]
    pauses = [m for m in moves if m.table == "supervisor" and m.to_state == "PAUSED" and m.from_state != "PAUSED"]
    if blind_s > 30.0:  # still blind when the cycle ended (spikes in and out 8 s each, strokes 6 s): it waited
        assert waits and all(w.t > blind["t"] for w in waits)
    if blind_s > 60.0:
        (p,) = pauses
        assert "row end: no usable prism fix for 60 s" in p.reason and p.t - waits[0].t == pytest.approx(60.0, abs=0.5)
    else:
        assert pauses == []


def row_mission(length_m: float) -> Any:
    return parse_mission({"name": "row", "field": {"origin": [0.0, 0.0], "heading_deg": 37.0},
                          "steps": [{"maneuver": "row", "length_m": length_m}]}, 1.0)
