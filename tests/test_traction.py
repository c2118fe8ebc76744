"""Spike tear-out: the simulator's wet clay under a lowered tool tears the spikes out; the daemon sees it
(slide running, frame not following), records a failsafe decision, and retries on fresh soil with a
shorter stroke; when retries do not help it pauses."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import load_config
from idrive.control._state import Event, State
from idrive.control.failsafe import RULES, Action, Failsafe, Inputs
from idrive.control.mission import Mission, StraightStep
from idrive.control.records import TOPIC_FAULT, TOPIC_STROKE, TOPIC_TRANSITION, PoseRecord
from idrive.control.supervisor import MissionFinished, Supervisor
from idrive.control.traction import TractionLimits, TractionMonitor


def _straight(cycles: int) -> Mission:
    return Mission(name="clay", steps=[StraightStep(maneuver="straight", cycles=cycles, tool="lowered")])


def _run(overrides: dict[str, Any], cycles: int, extra: Any = None) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    seen: dict[str, list[Any]] = {"fault": [], "stroke": [], "transition": [], "world": []}

    def setup(sup: Supervisor, bus: Bus) -> None:
        bus.listen(lambda t, m: seen["fault"].append(m), [TOPIC_FAULT])
        bus.listen(lambda t, m: seen["stroke"].append(m), [TOPIC_STROKE])
        bus.listen(lambda t, m: seen["transition"].append(m), [TOPIC_TRANSITION])
        sup.on_tick.append(lambda s: seen["world"].append(s.resources.get("sim.world")) if not seen["world"]
                           and s.resources else None)

    cfg = load_config(None, {"sim.soil.preset": "wet_clay", "sim.seed": 1, **overrides})
    r = simulate(cfg, _straight(cycles), setup=setup, extra_tasks=[extra] if extra else None,
                 until_done=extra is None)
    return r, seen


def test_tearout_in_wet_clay_is_seen_recorded_and_retried_with_a_shorter_stroke() -> None:
    r, seen = _run({}, 2)
    world = seen["world"][0]
    assert world.tearouts >= 1  # the simulator's truth: the spikes did tear out
    tear = [f for f in seen["fault"] if f.cause == "spike_tearout"]
    assert tear and tear[0].action == "retry" and tear[0].source == "spikes"
    assert "spikes not holding" in tear[0].reason and tear[0].values["follow"] < 0.3
    # acted on: the sequence re-set the spikes and went on with a contraction of half the stroke
    regrip = [t for t in seen["transition"] if t.table == "sequence" and t.event == "traction_lost"]
    assert regrip and regrip[0].from_state == "contracting" and regrip[0].to_state == "regrip"
    contractions = [s for s in seen["stroke"] if s.kind == "contraction"]
    first, retried = contractions[0], contractions[1]
    assert first.t == pytest.approx(tear[0].t, abs=0.05)  # the torn stroke stopped where it was seen
    assert first.slide_start_m - first.slide_end_m < 1.0  # ... before its end
    assert retried.slide_start_m - retried.slide_end_m <= 0.56 + 0.01  # 1.12 m x retry_scale 0.5
    # the next cycles keep the shorter stroke, and the robot gets on
    later = [s for s in contractions if s.t_start > r["duration_s"] * 0.6]
    assert later and all(s.slide_start_m - s.slide_end_m <= 0.57 for s in later)
    assert r["final_state"] == "IDLE" and r["distance_m"] > 0.3
    # detected within its bound: the follow window at the slide's speed plus the pose's lag
    # window at the slide speed + 2 prism periods (pose lag) + a sample period + a tick
    assert tear[0].bound_s == pytest.approx(0.15 / 0.0415 + 0.4 + 0.2 + 0.1, abs=0.01)


def test_tearout_without_retries_left_pauses_the_mission() -> None:
    state: dict[str, Any] = {}

    async def operator(sup: Supervisor) -> None:
        while sup.state is not State.PAUSED:
            await asyncio.sleep(0.5)
        state["reasons"] = list(sup.fsm.reasons) + [t for t in sup.failsafe_log if t.cause == "spike_tearout"]
        state["phase"] = sup.fsm.phase.value
        state["moving"] = abs(sup.last_slide.speed_mps) if sup.last_slide else None
        await asyncio.sleep(2.0)
        state["speed_after"] = abs(sup.last_slide.speed_mps) if sup.last_slide else None
        assert sup.dispatch(Event.ABORT, reason="operator: raise the tool").ok
        raise MissionFinished

    _r, seen = _run({"traction.max_retries": 0}, 1, extra=operator)
    pause = [t for t in seen["transition"] if t.table == "supervisor" and t.to_state == "PAUSED"]
    assert pause and pause[0].reason.startswith("spike tear-out: the spikes did not hold after 0 retries")
    assert "raise the tool or wait for firmer soil" in pause[0].reason
    assert state["phase"] == "regrip" and state["speed_after"] == 0.0  # held still, waiting for the operator


def test_loam_and_sand_do_not_tear_out() -> None:
    for soil in ("loam", "sand"):
        r = simulate(load_config(None, {"sim.soil.preset": soil}), _straight(2))
        assert r["faults"] == [] and r["final_state"] == "IDLE", soil


# ---- the monitor and the rule, pure --------------------------------------------------------------------
def _feed(mon: TractionMonitor, follow_after: float, tear_at: float | None, step: float = 0.008) -> list[Any]:
    """A contraction from 1.115 m: the frame follows once the spikes bite at ``follow_after`` m of travel,
    and stops following at ``tear_at``."""
    mon.start(1.115, PoseRecord(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    reports, x, travel = [], 0.0, 0.0
    while travel < 1.1:
        travel += step
        if travel > follow_after and (tear_at is None or travel < tear_at):
            x += step
        mon.on_slide(1.115 - travel)
        rep = mon.on_pose(PoseRecord(travel, x, 0.0, 0.0, 0.0, 0.0, 0.0))
        if rep is not None:
            reports.append((travel, rep))
    return reports


def test_the_monitor_allows_the_slip_and_reports_a_tearout_once() -> None:
    mon = TractionMonitor(TractionLimits(window_m=0.15, min_follow=0.3, grip_within_m=0.45))
    assert _feed(mon, follow_after=0.3, tear_at=None) == []  # wet-clay slip before the bite: fine
    reports = _feed(mon, follow_after=0.12, tear_at=0.7)
    assert len(reports) == 1
    travel, rep = reports[0]
    assert 0.7 + 0.15 * 0.7 <= travel <= 0.7 + 0.15 + 0.01  # within one window of the tear
    assert rep.kind == "spike_tearout" and rep.values["follow"] < 0.3
    assert next(t for t, _ in _feed(mon, follow_after=2.0, tear_at=None)) == pytest.approx(0.45, abs=0.01)


def test_the_failsafe_rule_retries_and_clears() -> None:
    rule = RULES["spike_tearout"]
    assert rule.action is Action.RETRY and Action.WARN < Action.RETRY < Action.PAUSE
    fs = Failsafe()
    mon = TractionMonitor()
    (_t, rep), = _feed(mon, follow_after=0.1, tear_at=0.5)
    d = fs.evaluate(10.0, Inputs(reports=[rep]))
    assert [(x.cause, x.action, x.cleared) for x in d] == [("spike_tearout", Action.RETRY, False),
                                                           ("spike_tearout", Action.RETRY, True)]
    assert fs.level is Action.NONE  # an edge: the next tear-out is a new decision
