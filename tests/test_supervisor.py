"""The supervisor on the simulated robot: faults reach the safe-stop path, e-stop latches."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from hal.messages import LinkState, SlideCommand
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.config import load_config
from idrive.control._state import Event, State
from idrive.control.supervisor import MissionFinished, Supervisor
from tests.conftest import mission


def commands(bus: Bus, out: list[Any]) -> None:
    bus.listen(lambda topic, msg: out.append(msg), ["/slide/cmd"])


def test_jammed_slide_times_out_into_fault() -> None:
    cfg = load_config(None, {"limits.stroke_timeout_s": 40.0})
    sent: list[SlideCommand] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        commands(bus, sent)

        def jam(s: Supervisor) -> None:
            if s.fsm.phase.value == "contracting":
                s.devices.slide.backend.world.slide_jammed = True  # type: ignore[union-attr]
        sup.on_tick.append(jam)

    r = simulate(cfg, mission("paper-straight"), setup=setup)
    assert r["final_state"] == "FAULT"
    assert len(r["faults"]) == 1 and r["faults"][0]["reason"] == "stroke timeout: slide at 1.120 m after 40 s"
    assert sent[-1].kind == "stop"


def test_estop_mid_stroke_latches_then_reset_and_new_mission() -> None:
    cfg = load_config(None)
    seen: dict[str, Any] = {}

    async def operator(sup: Supervisor) -> None:
        while sup.fsm.phase.value != "contracting":
            await asyncio.sleep(0.5)
        await asyncio.sleep(5.0)
        r = sup.dispatch(Event.ESTOP, reason="person in the row")
        seen["estop"] = r.ok
        world = sup.devices.slide.backend.world  # type: ignore[union-attr]
        await asyncio.sleep(1.0)
        seen["v_after"] = world.v
        seen["state"] = sup.state
        seen["refused"] = sup.dispatch(Event.START, mission=mission("paper-straight")).refused
        await asyncio.sleep(30.0)
        seen["u_still"] = world.u
        sup.dispatch(Event.RESET)
        seen["after_reset"] = (sup.state, sup.fsm.mission)
        await asyncio.sleep(5.0)
        seen["u_after_reset"] = world.u
        seen["restart"] = sup.dispatch(Event.START, mission=mission("paper-turn")).ok
        while sup.state is State.RUNNING:
            await asyncio.sleep(1.0)
        raise MissionFinished

    r = simulate(cfg, mission("paper-straight"), extra_tasks=[operator], until_done=False)
    assert seen["estop"] and seen["state"] is State.ESTOP and seen["v_after"] == 0.0
    assert seen["refused"] == "not allowed in ESTOP: reset first"
    assert seen["after_reset"] == (State.IDLE, None)
    assert seen["u_after_reset"] == pytest.approx(seen["u_still"], abs=1e-9)  # nothing resumed
    assert seen["restart"]
    # the run ended with the new mission completed
    assert r["final_state"] == "IDLE" and r["steps"][-1]["heading_change_deg"] > 150


def test_link_down_faults_and_stops() -> None:
    cfg = load_config(None)
    sent: list[SlideCommand] = []

    async def unplug(sup: Supervisor) -> None:
        while sup.fsm.phase.value != "contracting":
            await asyncio.sleep(0.5)
        sup._publish_device(LinkState(sup.now(), "imu", False, "cable pulled"))

    def setup(sup: Supervisor, bus: Bus) -> None:
        commands(bus, sent)

    r = simulate(cfg, mission("paper-straight"), setup=setup, extra_tasks=[unplug])
    assert r["final_state"] == "FAULT"
    assert r["faults"][0]["reason"] == "imu: link down: cable pulled"
    assert sent[-1].kind == "stop"


def test_dying_task_reaches_safe_stop() -> None:
    cfg = load_config(None)
    sent: list[SlideCommand] = []

    async def crash(sup: Supervisor) -> None:
        while sup.fsm.phase.value != "contracting":
            await asyncio.sleep(0.5)
        await asyncio.sleep(3.0)
        raise RuntimeError("boom")

    def setup(sup: Supervisor, bus: Bus) -> None:
        commands(bus, sent)

    with pytest.raises(ExceptionGroup) as exc:
        simulate(cfg, mission("paper-straight"), setup=setup, extra_tasks=[crash])
    assert exc.group_contains(RuntimeError, match="boom")
    assert sent[-1].kind == "stop" and sent[-2].kind == "drive" and sent[-2].value < 0


def test_bus_drops_are_counted_not_waited_on() -> None:
    bus = Bus()
    sub = bus.subscribe(["/a"], maxsize=3)
    for i in range(10):
        bus.publish("/a", i)
    assert sub.dropped == 7 and [m for _, m in sub.drain()] == [0, 1, 2]
    assert bus.counts["/a"] == 10


def test_bus_listener_error_goes_to_on_error() -> None:
    bus = Bus()
    errors: list[str] = []
    got: list[int] = []
    bus.listen(lambda t, m: 1 / 0, ["/a"])
    bus.listen(lambda t, m: got.append(m), ["/a"])
    bus.on_error = lambda exc, topic: errors.append(f"{topic}:{type(exc).__name__}")
    bus.publish("/a", 5)
    assert errors == ["/a:ZeroDivisionError"] and got == [5]
