"""What makes ``idrive simulate`` fast must not change what it computes.

- ``VirtualTimeLoop.jump_to``: the world steps inline while nothing else is due; a run is the same,
  number for number, as one timer per tick, and a callback or a timer due in between is never skipped.
- ``sim_backends.noise.normals``: the same draws as ``random.gauss``, bit for bit, in blocks.
- ``hal.messages.quick_init``: frozen messages built through their slots behave as the dataclass's own.
- ``Summary.listen``: a handler per frequent topic gives the figures ``feed`` gives.
"""

from __future__ import annotations

import asyncio
import dataclasses
import pickle
import random
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.messages import DeviceFault, ImuSample, SlideTelemetry, quick_init
from idrive.bench.simulate import simulate
from idrive.config import load_config
from idrive.control.mission import parse_mission
from idrive.vtime import VirtualTimeLoop, run_virtual
from sim_backends.noise import _box_muller, normals


# ---- the scheduler ------------------------------------------------------------------------------
def _one_cycle() -> dict[str, Any]:
    cfg = load_config(None)
    mission = parse_mission({"name": "one", "steps": [{"maneuver": "straight", "cycles": 1, "tool": "lowered"}]},
                            cfg.robot.stroke_m)
    return simulate(cfg, mission, truth=True)


def test_inline_ticks_give_the_same_run_as_a_timer_per_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    jumps = 0
    real = VirtualTimeLoop.jump_to

    def counting(self: VirtualTimeLoop, when: float) -> bool:
        nonlocal jumps
        moved = real(self, when)
        jumps += moved
        return moved

    monkeypatch.setattr(VirtualTimeLoop, "jump_to", counting)
    inline = _one_cycle()
    assert jumps > 1000  # most of the ~4000 ticks ran inline
    monkeypatch.setattr(VirtualTimeLoop, "jump_to", lambda self, when: False)  # a timer per tick, as before
    per_tick = _one_cycle()
    assert inline == per_tick
    assert inline["cycles"] == 1 and inline["distance_m"] > 0.8


def test_jump_to_never_passes_a_timer_or_a_ready_callback() -> None:
    order: list[tuple[str, float]] = []

    async def main() -> None:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, VirtualTimeLoop)
        t0 = loop.time()
        loop.call_at(t0 + 0.25, lambda: order.append(("timer", loop.time() - t0)))
        ticks = [t0 + 0.1 * k for k in range(1, 6)]

        def tick(i: int) -> None:
            while True:
                order.append(("tick", round(loop.time() - t0, 9)))
                if i == 1:
                    loop.call_soon(lambda: order.append(("soon", round(loop.time() - t0, 9))))
                i += 1
                if i > len(ticks):
                    return
                if not loop.jump_to(ticks[i - 1]):
                    loop.call_at(ticks[i - 1], tick, i)
                    return

        loop.call_at(ticks[0], tick, 1)
        await asyncio.sleep(1.0)

    run_virtual(main())
    assert [(k, round(t, 9)) for k, t in order] == [
        ("tick", 0.1), ("soon", 0.1), ("tick", 0.2), ("timer", 0.25), ("tick", 0.3), ("tick", 0.4), ("tick", 0.5)]


def test_jump_to_refuses_with_real_descriptors_or_speed() -> None:
    async def main() -> tuple[bool, bool]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, VirtualTimeLoop)
        r, w = __import__("os").pipe()
        try:
            loop.add_reader(r, lambda: None)
            with_fd = loop.jump_to(loop.time() + 0.01)
            loop.remove_reader(r)
        finally:
            __import__("os").close(r)
            __import__("os").close(w)
        before = loop.time()
        alone = loop.jump_to(before + 0.01)
        assert loop.time() == before + ((before + 0.01) - before)  # moved as the selector moves it
        return with_fd, alone

    assert run_virtual(main()) == (False, True)
    assert run_virtual(_speed_jump(), speed=100.0) is False


async def _speed_jump() -> bool:
    loop = asyncio.get_running_loop()
    assert isinstance(loop, VirtualTimeLoop)
    return loop.jump_to(loop.time() + 0.01)


# ---- noise in blocks ----------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), used=st.integers(0, 5), block=st.integers(1, 40),
       mu=st.floats(-10, 10), sigma=st.floats(0, 5))
def test_normals_are_gauss_bit_for_bit(seed: int, used: int, block: int, mu: float, sigma: float) -> None:
    a, b = random.Random(seed), random.Random(seed)
    for _ in range(used):  # a stream part used (an odd count leaves gauss's pending second value)
        a.gauss(0.0, 1.0)
        b.gauss(0.0, 1.0)
    z = normals(a, block)
    for _ in range(3 * block + 5):
        assert mu + z() * sigma == b.gauss(mu, sigma)


def test_box_muller_takes_the_pending_value_first() -> None:
    a, b = random.Random(7), random.Random(7)
    a.gauss(0.0, 1.0)
    b.gauss(0.0, 1.0)
    block = _box_muller(a, 4)
    assert len(block) == 5 and block == [b.gauss(0.0, 1.0) for _ in range(5)]


# ---- quick_init ---------------------------------------------------------------------------------
def test_quick_init_keeps_the_dataclass_behaviour() -> None:
    m = ImuSample(1.0, "imu", 10.0, 0.5, -0.5, rate_z=0.01, accel_z=9.8)
    assert (m.t, m.device, m.yaw_deg, m.rate_x, m.rate_z, m.accel_z) == (1.0, "imu", 10.0, 0.0, 0.01, 9.8)
    assert m == ImuSample(1.0, "imu", 10.0, 0.5, -0.5, 0.0, 0.0, 0.01, 0.0, 0.0, 9.8)
    assert hash(m) == hash(ImuSample(1.0, "imu", 10.0, 0.5, -0.5, rate_z=0.01, accel_z=9.8))
    assert pickle.loads(pickle.dumps(m)) == m and dataclasses.replace(m, t=2.0).t == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.t = 3.0  # type: ignore[misc]
    with pytest.raises(TypeError, match="missing 4 required positional arguments"):
        ImuSample(1.0)  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="unexpected keyword argument 'speed'"):
        SlideTelemetry(0.0, "slide", 1, 0.1, 0.0, 1.0, 1.0, 24.0, speed=1.0)  # type: ignore[call-arg]
    s = SlideTelemetry(0.0, "slide", 1, 0.1, 0.0, 1.0, 1.0, 24.0, command=0.5)
    assert (s.fault_flags, s.status_flags, s.temperature_c, s.command) == (0, 0, 25.0, 0.5)


def test_quick_init_default_factories_are_fresh() -> None:
    @quick_init
    @dataclasses.dataclass(frozen=True, slots=True)
    class Fault:
        t: float
        values: dict[str, float] = dataclasses.field(default_factory=dict)

    a, b = Fault(1.0), Fault(2.0)
    assert a.values == {} and a.values is not b.values
    assert Fault(1.0, {"x": 1.0}).values == {"x": 1.0}
    assert DeviceFault(0.0, "slide", "overheat").values == {}


def test_quick_init_refuses_what_it_cannot_fill() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Late:
        t: float
        k: int = dataclasses.field(default=0, kw_only=True)

    with pytest.raises(TypeError, match="cannot fill"):
        quick_init(Late)


# ---- the summary's handlers per topic -----------------------------------------------------------
def test_summary_listen_gives_the_figures_of_feed() -> None:
    from idrive.control.summary import Summary

    cfg = load_config(None)
    mission = parse_mission({"name": "two", "steps": [{"maneuver": "straight", "cycles": 1, "tool": "lowered"},
                                                      {"maneuver": "turn", "direction": "left", "cycles": 1}]},
                            cfg.robot.stroke_m)
    fed = Summary()
    fed_topics: set[str] = set()

    def setup(sup: Any, bus: Any) -> None:
        def feed(topic: str, msg: Any) -> None:
            fed_topics.add(topic)
            fed.feed(topic, msg)

        bus.listen(feed, fed.topics(cfg))

    out = simulate(cfg, mission, setup=setup)  # simulate's own Summary is attached with listen()
    by_feed = fed.result(mission)
    by_feed.update(mission=mission.name, seed=cfg.sim.seed)
    assert {"/imu/imu", "/pose", "/power", "/position/fix"} <= fed_topics
    assert out == by_feed
    assert out["cycles"] == 2 and len(out["steps"]) == 2 and out["path_m"] > 0.5 and out["energy_wh"] > 0.5


def test_a_descriptor_closed_under_its_reader_does_not_stop_virtual_time() -> None:
    """With an I/O grace (the driver tests' pty rigs), a reader whose descriptor was closed under it
    made the grace poll report "ready" that epoll never delivers: the loop spun at one instant and
    a sleep never ended. Time goes on now; the sleep ends on virtual time."""
    import os

    async def main() -> float:
        loop = asyncio.get_running_loop()
        r, w = os.pipe()
        loop.add_reader(r, lambda: None)
        os.close(r)  # closed under the registered reader
        t0 = loop.time()
        try:
            await asyncio.wait_for(asyncio.sleep(2.0), 5.0)
        finally:
            loop.remove_reader(r)
            os.close(w)
        return loop.time() - t0

    assert run_virtual(main(), io_grace_s=0.0005) == pytest.approx(2.0, abs=1e-6)
