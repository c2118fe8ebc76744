"""Run a fault schedule (sim_backends.faults) against a supervisor on the simulated robot.

Each fault begins at ``at_s`` on the injected clock and ends after ``duration_s``; both are
published on ``/sim/fault`` so that the summary (and a recording) pairs each with the reaction.
After a fault has ended, the simulated operator resumes a mission that a failsafe paused, once the
pause no longer holds: nothing resumes by itself (the failsafe's rule), the operator's resume is
the fresh command.

``EXPECTED`` is the reaction each fault must produce (with ``sim`` backends): the tests and the
soak check it, with the failsafe's bound.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

from idrive.control._state import Event, State
from idrive.control.failsafe import Action
from idrive.control.records import TOPIC_FAULT_INJECTED, FaultInjected
from sim_backends.faults import _LINK, ACTUATORS, FaultInjector, FaultSpec
from sim_backends.world import World, world_for

if TYPE_CHECKING:
    from idrive.control.supervisor import Supervisor

_A = Action
EXPECTED: dict[tuple[str, str], tuple[str, Action]] = {
    ("slide", "stall"): ("slide_stall", _A.SAFE_STOP),
    ("slide", "overcurrent"): ("slide_overcurrent", _A.SAFE_STOP),
    ("slide", "overtemp"): ("roboteq_overheat", _A.SAFE_STOP),
    ("imu", "disconnect"): ("link_down", _A.SAFE_STOP),
    ("position", "disconnect"): ("link_down", _A.SAFE_STOP),
    ("position", "lost"): ("stale_prism", _A.WARN),  # the estimator dead-reckons; pose_uncertain may pause later
    ("battery", "sag"): ("battery_critical", _A.SAFE_STOP),
    ("can", "busoff"): ("link_down", _A.SAFE_STOP),
    ("can", "silent"): ("stale_actuator", _A.SAFE_STOP),
    ("slide", "disconnect"): ("link_down", _A.SAFE_STOP),
}
for _k in ("silent", "garbage", "crc"):
    EXPECTED[("slide", _k)] = ("stale_slide", _A.SAFE_STOP)
    EXPECTED[("imu", _k)] = ("stale_imu", _A.PAUSE)
    EXPECTED[("position", _k)] = ("stale_prism", _A.WARN)
for _a in ACTUATORS:
    for _k in ("silent", "garbage", "crc"):
        EXPECTED[(_a, _k)] = ("stale_actuator", _A.SAFE_STOP)
    EXPECTED[(_a, "disconnect")] = ("link_down", _A.SAFE_STOP)
    EXPECTED[(_a, "stall")] = ("spike_stuck", _A.SAFE_STOP)
    EXPECTED[(_a, "overcurrent")] = ("actuator_overcurrent", _A.SAFE_STOP)
    EXPECTED[(_a, "overtemp")] = ("actuator_error", _A.SAFE_STOP)
# a sag warns first (battery_low), then stops once it has lasted the critical debounce
FIRST_REACTION: dict[tuple[str, str], tuple[str, Action]] = {("battery", "sag"): ("battery_low", _A.WARN)}


def targets(spec: FaultSpec) -> tuple[str, ...]:
    """The devices whose records answer this fault."""
    return ACTUATORS if spec.device == "can" else (spec.device,)


def needs_command(spec: FaultSpec) -> bool:
    """Faults that only show while the device is driven (a stall draws current against a command)."""
    return spec.kind == "stall"


def injector_for(sup: Supervisor) -> FaultInjector:
    assert sup.resources is not None
    world: World = world_for(sup.clock, sup.cfg.robot, sup.cfg.sim, sup.resources)
    lim = sup.cfg.limits.motor_current_limit_a
    return FaultInjector(world, {s.name: s for s in sup.sims}, sup._publish_device, sup.now,
                         stall_amps=0.95 * lim, overcurrent_amps=1.2 * lim)


def fault_task(specs: list[FaultSpec], *, operator: bool = True) -> Callable[[Supervisor], Awaitable[None]]:
    """An ``extra_tasks`` entry for ``Supervisor.run`` that plays ``specs``."""

    async def inject_faults(sup: Supervisor) -> None:
        await sup.wait_ready()
        inj = injector_for(sup)
        events: list[tuple[float, int, FaultSpec]] = []
        for f in specs:
            events.append((f.at_s, 0, f))
            if f.duration_s is not None:
                events.append((f.end_s, 1, f))
        events.sort(key=lambda e: (e[0], e[1]))
        async with asyncio.TaskGroup() as tg:  # the operator's resumes end with this task
            for t, end, spec in events:
                await sup.clock.sleep_until(t)
                dur = spec.duration_s if spec.duration_s is not None else -1.0
                # on the record first: what it causes (a link down at once) comes after it
                sup.bus.publish(TOPIC_FAULT_INJECTED, FaultInjected(sup.now(), spec.device, spec.kind,
                                                                    "end" if end else "begin", spec.at_s, dur))
                if end:
                    inj.revert(spec)
                else:
                    inj.apply(spec)
                if end and operator:
                    tg.create_task(resume_when_clear(sup))

    return inject_faults


async def resume_when_clear(sup: Supervisor, timeout_s: float = 10.0) -> bool:
    """The operator: resume a failsafe-paused mission once nothing holds the pause."""
    t0 = sup.now()
    while sup.now() - t0 < timeout_s:
        await asyncio.sleep(0.1)
        if sup.state is not State.PAUSED:
            return False
        if not sup.failsafe.holding_pause():
            return not sup.dispatch(Event.RESUME, source="operator").refused
    return False


def is_link_kind(kind: str) -> bool:
    return kind in _LINK or kind == "busoff"


def expected(spec: FaultSpec) -> tuple[str, Action]:
    return EXPECTED[(spec.device, spec.kind)]


def reaction_of(spec_t: float, spec: FaultSpec, faults: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The first fault record from one of the fault's devices at or after it began."""
    devs = targets(spec)
    for f in faults:
        if f["t"] >= spec_t - 1e-6 and f["source"] in devs:
            return f
    return None
