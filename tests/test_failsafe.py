"""The failsafe table on explicit time (PX4 failsafe_test style): every rule, its action, its
debounce, its clearing rule, and the severity order."""

from __future__ import annotations

import pytest

from idrive.config import load_config
from idrive.control.failsafe import (
    FAULT_KINDS,
    ROBOTEQ_BITS,
    RULES,
    Action,
    ActuatorInput,
    Clear,
    Decision,
    Failsafe,
    Inputs,
    Limits,
    Report,
    SlideInput,
    table,
)

ALL_SEEN = {"imu": 0.0, "position": 0.0, "slide": 0.0, "spike_left": 0.0, "spike_right": 0.0, "tool": 0.0}


def fresh(t: float, **kw: object) -> Inputs:
    """Everything healthy at time t: every stream just seen, slide still, battery full."""
    inp = Inputs(last_seen=dict.fromkeys(ALL_SEEN, t), slide=SlideInput(0.0, 0.0, 100),
                 actuators={n: ActuatorInput(0.0) for n in ("spike_left", "spike_right", "tool")},
                 soc=0.9, volts=25.0)
    for k, v in kw.items():
        setattr(inp, k, v)
    return inp


def onsets(ds: list[Decision]) -> list[tuple[str, str, Action]]:
    return [(d.cause, d.device, d.action) for d in ds if not d.cleared]


def clears(ds: list[Decision]) -> list[str]:
    return [d.cause for d in ds if d.cleared]


def run(fs: Failsafe, t0: float, t1: float, dt: float, make) -> list[Decision]:  # type: ignore[no-untyped-def]
    out: list[Decision] = []
    t = t0
    while t <= t1 + 1e-9:
        out += fs.evaluate(t, make(t))
        t = round(t + dt, 9)
    return out


def test_healthy_inputs_decide_nothing() -> None:
    fs = Failsafe()
    assert run(fs, 0.0, 60.0, 0.1, fresh) == [] and fs.level is Action.NONE


def test_every_rule_is_ordered_and_has_a_clear_rule() -> None:
    assert Action.NONE < Action.WARN < Action.PAUSE < Action.SAFE_STOP < Action.ESTOP
    for r in RULES.values():
        if r.action > Action.PAUSE:
            assert r.clear is Clear.ON_RESET
        else:
            assert r.clear is (Clear.RESUMES if r.resumes else Clear.WHEN_GONE)
    # one pause resumes by itself: the pose estimate's, which clears only once it has converged
    assert [r.cause for r in RULES.values() if r.resumes] == ["pose_uncertain"]
    rows = table()
    assert {r["cause"] for r in rows} == set(RULES) and all(r["detect"] for r in rows)
    assert set(ROBOTEQ_BITS.values()) <= set(RULES)
    assert {c for c in FAULT_KINDS.values() if c is not None} <= set(RULES)


@pytest.mark.parametrize(("stream", "cause", "action", "after"), [
    ("imu", "stale_imu", Action.PAUSE, 0.2),
    ("position", "stale_prism", Action.WARN, 1.0),
    ("slide", "stale_slide", Action.SAFE_STOP, 0.5),
    ("tool", "stale_actuator", Action.SAFE_STOP, 1.0),
])
def test_stale_stream_after_n_periods(stream: str, cause: str, action: Action, after: float) -> None:
    lim = Limits()
    assert lim.stale_after(stream) == pytest.approx(after)
    fs = Failsafe(lim)

    def make(t: float) -> Inputs:
        inp = fresh(t)
        inp.last_seen[stream] = min(t, 10.0)  # silent from t = 10 s
        return inp

    ds = run(fs, 0.0, 20.0, 0.05, make)
    (d,) = [d for d in ds if not d.cleared]
    assert (d.cause, d.device, d.action) == (cause, stream, action)
    assert after < d.t - 10.0 <= after + 0.05 + 1e-6 and d.latency_s <= d.bound_s
    assert d.values["age_s"] > after


def test_stale_pause_clears_when_data_returns_but_a_stop_latches() -> None:
    fs = Failsafe()

    def make(t: float) -> Inputs:
        inp = fresh(t)
        if 10.0 <= t < 15.0:
            inp.last_seen["imu"] = 10.0
            inp.last_seen["slide"] = 10.0
        return inp

    ds = run(fs, 0.0, 30.0, 0.1, make)
    assert sorted(onsets(ds)) == [("stale_imu", "imu", Action.PAUSE), ("stale_slide", "slide", Action.SAFE_STOP)]
    (c,) = [d for d in ds if d.cleared]
    assert c.cause == "stale_imu" and 16.0 - 1e-6 <= c.t <= 16.1 + 1e-6  # gone for clear_s = 1 s
    assert fs.holding_pause() == [] and fs.level is Action.SAFE_STOP
    assert fs.reset() == [] and fs.level is Action.NONE


def test_pause_holds_while_present_and_reset_refused_while_latched_condition_present() -> None:
    fs = Failsafe()
    inp = fresh(5.0, links_down={"spike_left": "unplugged"})
    inp.last_seen["imu"] = 0.0
    ds = fs.evaluate(5.0, inp)
    assert onsets(ds) == [("link_down", "spike_left", Action.SAFE_STOP), ("stale_imu", "imu", Action.PAUSE)]
    assert [d.cause for d in fs.holding_pause()] == ["stale_imu"]
    assert [d.cause for d in fs.reset()] == ["link_down"]  # still down: refused
    fs.evaluate(6.0, fresh(6.0))
    assert fs.reset() == [] and fs.level is Action.PAUSE  # the pause clears on its own, not by reset
    assert clears(fs.evaluate(7.5, fresh(7.5))) == ["stale_imu"]


def test_a_lost_prism_warns_and_the_pose_uncertainty_pauses_past_its_bound_with_hysteresis() -> None:
    """Without fixes the estimator dead-reckons: a warning at once, a pause only once its position
    sigma crosses max_position_sigma_m, gone once back under resume_position_sigma_m (and it says
    that it resumes by itself)."""
    fs = Failsafe(Limits(max_position_sigma_m=0.10, resume_position_sigma_m=0.02))

    def make(t: float) -> Inputs:
        inp = fresh(t, position_sigma_m=0.003 + (0.01 * (t - 10.0) if 10.0 <= t < 30.0 else 0.0))
        if 10.0 <= t < 30.0:
            inp.last_seen["position"] = 10.0  # no fix from t = 10 s ...
        return inp

    ds = run(fs, 0.0, 29.9, 0.1, make)
    assert onsets(ds) == [("stale_prism", "position", Action.WARN), ("pose_uncertain", "position", Action.PAUSE)]
    warn, pause = [d for d in ds if not d.cleared]
    assert 11.0 < warn.t <= 11.1 + 1e-6
    assert pause.t == pytest.approx(19.8, abs=0.01) and pause.values["position_sigma_m"] > 0.10  # 0.003 + 0.097
    assert RULES["pose_uncertain"].clear is Clear.RESUMES
    # fixes back at 30 s: sigma 3 mm at once; the pause holds for clear_s, then clears
    ds = run(fs, 30.0, 32.0, 0.1, make)
    assert sorted(clears(ds)) == ["pose_uncertain", "stale_prism"]
    (c,) = [d for d in ds if d.cleared and d.cause == "pose_uncertain"]
    assert 31.0 - 1e-6 <= c.t <= 31.1 + 1e-6
    # between the bounds: an active pause is still present, a new one is not raised
    fs = Failsafe(Limits(max_position_sigma_m=0.10, resume_position_sigma_m=0.02))
    assert onsets(fs.evaluate(1.0, fresh(1.0, position_sigma_m=0.2))) == [("pose_uncertain", "position",
                                                                              Action.PAUSE)]
    assert fs.evaluate(5.0, fresh(5.0, position_sigma_m=0.05)) == [] and fs.holding_pause()
    assert clears(run(fs, 6.0, 8.0, 0.1, lambda t: fresh(t, position_sigma_m=0.01))) == ["pose_uncertain"]
    fs = Failsafe(Limits(max_position_sigma_m=0.10, resume_position_sigma_m=0.02))
    assert fs.evaluate(1.0, fresh(1.0, position_sigma_m=0.05)) == []
    # no fix yet (infinite) is uncertain; no estimator to ask (None) is not a condition
    assert onsets(Failsafe().evaluate(1.0, fresh(1.0, position_sigma_m=float("inf")))) == [
        ("pose_uncertain", "position", Action.PAUSE)]
    assert Failsafe().evaluate(1.0, fresh(1.0, position_sigma_m=None)) == []


def test_link_down_is_not_also_stale() -> None:
    fs = Failsafe()
    inp = fresh(5.0, links_down={"imu": "x"})
    inp.last_seen["imu"] = 0.0
    assert onsets(fs.evaluate(5.0, inp)) == [("link_down", "imu", Action.SAFE_STOP)]


def test_slide_overcurrent_immediate_and_stall_debounced() -> None:
    fs = Failsafe()
    d = fs.evaluate(1.0, fresh(1.0, slide=SlideInput(12.0, 0.5, 100)))
    assert onsets(d) == [("slide_overcurrent", "slide", Action.SAFE_STOP)] and d[0].values["motor_amps"] == 12.0
    fs = Failsafe()
    fs.evaluate(0.0, fresh(0.0, slide=SlideInput(2.0, 0.5, 0)))
    ds = run(fs, 0.1, 5.0, 0.1, lambda t: fresh(t, slide=SlideInput(9.5, 0.5, 1000)))
    (d,) = ds
    assert d.cause == "slide_stall" and d.action is Action.SAFE_STOP
    assert d.t == pytest.approx(0.1 + 0.25 + 0.75, abs=0.11) and d.latency_s <= d.bound_s
    # high current while the encoder moves is a heavy pull, not a stall
    fs = Failsafe()
    assert run(fs, 0.0, 5.0, 0.1, lambda t: fresh(t, slide=SlideInput(9.5, 0.5, int(t * 1000)))) == []
    # a jam at 8 A (below stall_a) is left to the stroke timeout
    fs = Failsafe()
    assert run(fs, 0.0, 5.0, 0.1, lambda t: fresh(t, slide=SlideInput(8.0, 0.5, 7))) == []


@pytest.mark.parametrize(("bit", "cause", "action"), [
    (1, "roboteq_overheat", Action.SAFE_STOP), (2, "roboteq_overvoltage", Action.SAFE_STOP),
    (4, "roboteq_undervoltage", Action.SAFE_STOP), (8, "roboteq_short_circuit", Action.ESTOP),
    (32, "roboteq_sensor_fault", Action.SAFE_STOP), (64, "roboteq_mosfet_failure", Action.ESTOP),
    (128, "roboteq_default_config", Action.WARN), (16, None, None),
])
def test_roboteq_fault_flags(bit: int, cause: str | None, action: Action | None) -> None:
    fs = Failsafe()
    ds = fs.evaluate(1.0, fresh(1.0, slide=SlideInput(0.0, 0.0, 0, fault_flags=bit)))
    assert onsets(ds) == ([] if cause is None else [(cause, "slide", action)])
    # the driver's DeviceFault for the same flag is the same condition: no second decision
    kind = {v: k for k, v in FAULT_KINDS.items() if v is not None and k in (
        "overheat", "overvoltage", "undervoltage", "short_circuit", "sensor_fault", "mosfet_failure",
        "default_config_loaded")}.get(cause or "", "emergency_stop")
    again = fs.evaluate(1.1, fresh(1.1, slide=SlideInput(0.0, 0.0, 0, fault_flags=bit),
                                   reports=[Report("slide", kind, "FF")]))
    assert onsets(again) == []


def test_severity_order_of_simultaneous_decisions() -> None:
    fs = Failsafe()
    inp = fresh(1.0, slide=SlideInput(0.0, 0.0, 0, fault_flags=8 | 1 | 128))
    inp.last_seen["imu"] = 0.0
    assert [d.action for d in fs.evaluate(1.0, inp)] == [Action.ESTOP, Action.SAFE_STOP, Action.PAUSE, Action.WARN]
    assert fs.level is Action.ESTOP


@pytest.mark.parametrize(("act", "cause"), [
    (ActuatorInput(2.5), "actuator_overcurrent"),
    (ActuatorInput(0.3, error_code=7), "actuator_error"),
])
def test_actuator_current_and_error_codes_immediate(act: ActuatorInput, cause: str) -> None:
    fs = Failsafe()
    ds = fs.evaluate(2.0, fresh(2.0, actuators={"spike_left": act}))
    assert onsets(ds) == [(cause, "spike_left", Action.SAFE_STOP)]


def test_spike_stuck_flag_is_debounced() -> None:
    fs = Failsafe()
    blip = run(fs, 0.0, 0.2, 0.1, lambda t: fresh(t, actuators={"tool": ActuatorInput(1.8, overcurrent=True)}))
    assert blip == []
    fs.evaluate(0.3, fresh(0.3))
    ds = run(fs, 1.0, 2.0, 0.1, lambda t: fresh(t, actuators={"tool": ActuatorInput(1.8, overcurrent=True)}))
    (d,) = ds
    assert d.cause == "spike_stuck" and d.t == pytest.approx(1.3) and d.action is Action.SAFE_STOP


@pytest.mark.parametrize(("device", "kind", "cause", "action"), [
    ("spike_left", "error_code", "actuator_error", Action.SAFE_STOP),
    ("tool", "overcurrent", "actuator_error", Action.SAFE_STOP),
    ("tool", "position_lost", "actuator_error", Action.SAFE_STOP),
    ("tool", "bad_command", "actuator_warning", Action.WARN),
    ("imu", "hard_fault", "imu_fault", Action.SAFE_STOP),
    ("imu", "watchdog_reset", "imu_warning", Action.WARN),
    ("position", "something_new", "device_fault", Action.SAFE_STOP),
    ("spike_left", "actuator_not_reached", "actuator_not_reached", Action.SAFE_STOP),
    ("slide", "stroke_timeout", "stroke_timeout", Action.SAFE_STOP),
    ("rpc:3", "lease_expired", "lease_expired", Action.PAUSE),
])
def test_reported_edges(device: str, kind: str, cause: str, action: Action) -> None:
    fs = Failsafe()
    ds = fs.evaluate(3.0, fresh(3.0, reports=[Report(device, kind, "detail", {"code": 5.0})]))
    assert onsets(ds) == [(cause, device, action)] and ds[0].values == {"code": 5.0} and ds[0].latency_s == 0.0
    if action <= Action.PAUSE:
        assert clears(ds) == [cause] and fs.level is Action.NONE  # an edge holds nothing
    else:
        assert fs.level is action and fs.reset() == [] and fs.level is Action.NONE


def test_low_battery_warns_then_stops_each_once_debounced() -> None:
    fs = Failsafe()
    # soc falls 0.30 -> 0.05 over 250 s, with noise around the thresholds
    def make(t: float) -> Inputs:
        soc = 0.30 - 0.001 * t + (0.004 if int(t * 10) % 2 else -0.004)
        return fresh(t, soc=soc, volts=24.0)

    ds = run(fs, 0.0, 250.0, 0.1, make)
    assert onsets(ds) == [("battery_low", "battery", Action.WARN), ("battery_critical", "battery", Action.SAFE_STOP)]
    low, crit = ds
    assert low.t == pytest.approx(50.0 + 5.0, abs=5.0) and crit.t == pytest.approx(200.0 + 10.0, abs=5.0)
    assert low.values["soc"] < 0.25 and crit.values["soc"] < 0.10
    # a short dip does not count
    fs = Failsafe()
    assert run(fs, 0.0, 30.0, 0.1, lambda t: fresh(t, soc=0.2 if t % 10 < 3 else 0.5)) == []


def test_battery_sag_by_volts_and_recovery_with_hysteresis() -> None:
    fs = Failsafe()
    ds = run(fs, 0.0, 20.0, 0.1, lambda t: fresh(t, volts=22.9 if t >= 1.0 else 24.8))
    assert onsets(ds) == [("battery_low", "battery", Action.WARN)]
    # 23.3 V is above warn_v but inside the hysteresis: still low
    assert run(fs, 20.1, 80.0, 0.1, lambda t: fresh(t, volts=23.3)) == []
    ds = run(fs, 80.1, 120.0, 0.1, lambda t: fresh(t, volts=24.8))
    assert clears(ds) == ["battery_low"] and ds[0].t == pytest.approx(110.1, abs=0.11)


def test_tick_overrun_warns_and_a_stalled_tick_stops() -> None:
    fs = Failsafe()
    assert onsets(fs.evaluate(1.0, fresh(1.0, tick_late_s=0.25))) == []
    ds = fs.evaluate(2.0, fresh(2.0, tick_late_s=0.5))
    assert onsets(ds) == [("tick_overrun", "supervisor", Action.WARN)]
    assert clears(fs.evaluate(2.1, fresh(2.1))) == ["tick_overrun"]
    ds = fs.evaluate(6.0, fresh(6.0, tick_late_s=3.0))
    assert onsets(ds) == [("tick_stalled", "supervisor", Action.SAFE_STOP)] and ds[0].latency_s <= ds[0].bound_s


def test_limits_from_config_follow_the_rates() -> None:
    cfg = load_config(None, {"sim.imu_rate_hz": 100.0, "limits.motor_current_limit_a": 20.0})
    lim = Limits.from_config(cfg)
    assert lim.stale_after("imu") == pytest.approx(0.2)  # 10 x 10 ms, floored at stale_min_s
    assert lim.stall_a == pytest.approx(18.0) and lim.tick_s == pytest.approx(0.1)
    assert lim.bound_s("stale_imu", "imu") == pytest.approx(0.2 + 0.01 + 0.1, abs=1e-5)
