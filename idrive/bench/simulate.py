"""Run the supervisor on the simulated robot, on virtual time, and summarise the run.

With ``truth`` (and always with a recording) the simulator's ground truth goes on the bus as
``/sim/truth`` (``sim_backends.truth``), beside the daemon's estimate: for review and the
benchmarks only — nothing in the daemon listens to it (``tests/test_layers.py``). The summary then
gives the truth's heading change beside the estimate's, under its own key
(``truth_heading_change_deg``, fed here: the summary itself never reads the truth)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from hal.clock import Clock
from hal.messages import TOPIC_SIM_TRUTH
from idrive.bus import Bus
from idrive.config import DEVICES, AppConfig
from idrive.control._state import State
from idrive.control.mission import Mission
from idrive.control.summary import Summary
from idrive.control.supervisor import MissionFinished, MissionRefused, Supervisor
from idrive.vtime import run_virtual

SIM_EPOCH = 1_750_000_000.0  # fixed wall time for simulated recordings: same seed, same file
UNATTENDED_PAUSE_S = 600.0  # a simulation has no operator: a pause nobody resumes for this long ends it


async def end_unattended_pause(sup: Supervisor) -> None:
    """Nothing resumes by itself (the failsafe's rule) and a simulation has no operator unless a test
    or the fault injector plays one: a mission paused for ``UNATTENDED_PAUSE_S`` ends the run, with
    final_state PAUSED, rather than running virtual time for ever."""
    since: float | None = None
    while True:
        await asyncio.sleep(5.0)
        if sup.state is State.PAUSED:
            since = sup.now() if since is None else since
            if sup.now() - since >= UNATTENDED_PAUSE_S:
                raise MissionFinished
        else:
            since = None


def simulate(
    cfg: AppConfig,
    mission: Mission,
    *,
    speed: float | None = None,
    setup: Callable[[Supervisor, Bus], None] | None = None,
    extra_tasks: list[Callable[[Supervisor], Any]] | None = None,
    until_done: bool = True,
    log_path: str | None = None,
    faults: list[Any] | None = None,
    truth: bool = False,
) -> dict[str, Any]:
    """Simulate ``mission``; returns simulate's JSON object. ``setup`` may attach listeners;
    ``faults`` (``sim_backends.faults.FaultSpec``) are injected on schedule (``idrive.bench.inject``);
    ``truth`` publishes the simulator's ground truth on ``/sim/truth`` (a recording always has it)."""
    if truth or log_path is not None:
        extra_tasks = [*(extra_tasks or []), publish_truth]
    if faults:
        from idrive.bench.inject import fault_task

        extra_tasks = [*(extra_tasks or []), fault_task(faults)]

    if mission.field is not None and not {"start_x_m", "start_y_m", "start_heading_deg"} & cfg.sim.model_fields_set:
        # the operator puts the robot at the start of the first row, facing along it
        f = mission.field
        sim = cfg.sim.model_copy(update={"start_x_m": f.origin[0], "start_y_m": f.origin[1],
                                         "start_heading_deg": f.heading_deg})
        cfg = cfg.model_copy(update={"sim": sim})

    async def main() -> dict[str, Any]:
        clock = Clock(wall_epoch=SIM_EPOCH)
        bus = Bus()
        summary = Summary()
        if mission.field is not None:
            summary.row_spacing_m = mission.field.row_spacing_m
        summary.listen(bus, cfg)
        if truth or log_path is not None:  # the truth's heading beside the estimate's: truth_heading_change_deg
            bus.listen(lambda _topic, msg: summary.reference_heading("truth", msg.heading_deg), [TOPIC_SIM_TRUTH])
        sup = Supervisor(cfg, bus, clock)
        if setup is not None:
            setup(sup, bus)
        recorder = None
        if log_path is not None:
            from idrive.recording.recorder import Recorder  # the MCAP recorder: only for --log

            recorder = Recorder.for_run(log_path, clock=clock, cfg=cfg, mission=mission)
            recorder.attach(bus, machine=sup.fsm)
            recorder.start()
        tasks = [*(extra_tasks or []), end_unattended_pause] if until_done else extra_tasks
        try:
            await sup.run(mission, extra_tasks=tasks, until_done=until_done)
        except* MissionRefused as group:  # not started: bad input (the caller names the file), not a crash
            raise group.exceptions[0] from None
        finally:
            if recorder is not None:
                recorder.close()
        out = summary.result(mission)
        out["mission"] = mission.name
        out["seed"] = cfg.sim.seed
        return out

    # With protocol simulators on ptys, let the kernel deliver bytes before jumping ahead in time.
    uses_io = any(getattr(cfg.devices, n).simulator for n in DEVICES)
    result: dict[str, Any] = run_virtual(main(), speed, io_grace_s=0.0001 if uses_io else 0.0)
    return result


async def publish_truth(sup: Supervisor) -> None:
    """Put the world's ground truth on the bus from the moment the devices are up."""
    from sim_backends.truth import TruthPublisher
    from sim_backends.world import world_for

    await sup.wait_ready()
    assert sup.resources is not None
    world = world_for(sup.clock, sup.cfg.robot, sup.cfg.sim, sup.resources)
    TruthPublisher(world, sup.cfg.sim, sup.bus.publish, "imu").start()
