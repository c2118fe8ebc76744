"""The soak: missions back to back on the simulated robot, on virtual time, with random faults, and
the invariants checked throughout (``idrive soak --hours H --seed N [--faults random]``).

Invariants (each breach is a violation in the report; a clean report has none):

- no motion in ESTOP or FAULT: no drive or move command, the slide still and the actuators held
  once the stop has had ``STOP_GRACE_S`` to take effect;
- every injected fault reached its expected action (``idrive.bench.inject.EXPECTED``) within the
  failsafe's bound, measured from when the fault could first be seen (a stall shows only against
  a command); a fault that could not be seen during its window is counted ``latent``;
- no unhandled exception (the run ends normally, no listener error, no internal-error fault);
- no leaked task once the supervisor has stopped; bounded memory (RSS and live objects after the
  first hour against the end);
- every message recorded: per topic, the MCAP file's counts equal the bus counts, apart from the
  recorder's counted drops.

Between missions the operator swaps a low battery for a charged one; after a fault, once it is
over, the operator resets and the next mission starts.
"""

from __future__ import annotations

import asyncio
import gc
import os
import random
import tempfile
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

from hal.clock import Clock
from hal.messages import ActuatorCommand, ActuatorState, SlideCommand, SlideTelemetry
from idrive.bench.inject import EXPECTED, injector_for, needs_command, resume_when_clear, targets
from idrive.bench.simulate import SIM_EPOCH
from idrive.bus import Bus
from idrive.config import ROOT, AppConfig, load_config
from idrive.console.progress import Progress
from idrive.control._state import Event, State
from idrive.control.mission import Mission, load_mission
from idrive.control.records import TOPIC_FAULT_INJECTED, FaultInjected, FaultRecord, PoseRecord
from idrive.control.sequence import Transition
from idrive.control.supervisor import MissionFinished, Supervisor
from idrive.vtime import run_virtual
from sim_backends.faults import FaultSpec
from sim_backends.world import world_for

MISSIONS = ("paper-straight", "paper-turn", "demo", "headland")
STOP_GRACE_S = 1.0
SWAP_BELOW_SOC = 0.35
FAULT_P = 0.7  # chance that a mission gets a fault
MIN_DURATION = {("battery", "sag"): 15.0}


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return 0.0


class Monitor:
    """Bus listener: the no-motion invariant, the commands that make a fault visible, the reactions."""

    def __init__(self, sup: Supervisor) -> None:
        self.sup = sup
        self.violations: list[str] = []
        self.stopped_since: float | None = None
        self.drive_start: float | None = None  # start of the current slide drive segment
        self.drive_starts: deque[float] = deque(maxlen=1000)  # recent segment starts
        self.last_move: dict[str, float] = {}
        self.faults: list[FaultRecord] = []
        self.internal_errors = 0

    def _violate(self, what: str) -> None:
        if len(self.violations) < 100:
            self.violations.append(what)

    def __call__(self, topic: str, msg: Any) -> None:
        stopped = self.stopped_since is not None and msg.t - self.stopped_since > STOP_GRACE_S
        if isinstance(msg, Transition):
            if msg.table == "supervisor" and msg.from_state != msg.to_state:
                self.stopped_since = msg.t if msg.to_state in (State.FAULT, State.ESTOP) else None
        elif isinstance(msg, SlideCommand):
            if msg.kind == "drive" and msg.value != 0.0:
                if self.drive_start is None:
                    self.drive_start = msg.t
                    self.drive_starts.append(msg.t)
                if self.stopped_since is not None:
                    self._violate(f"{msg.t:.2f}: slide drive {msg.value:+.2f} in {self.sup.state.value}")
            else:
                self.drive_start = None
        elif isinstance(msg, ActuatorCommand):
            if msg.kind == "move":
                self.last_move[msg.device] = msg.t
                if self.stopped_since is not None:
                    self._violate(f"{msg.t:.2f}: {msg.device} move in {self.sup.state.value}")
        elif isinstance(msg, SlideTelemetry):
            if stopped and abs(msg.speed_mps) > 0.002:
                self._violate(f"{msg.t:.2f}: slide moving {msg.speed_mps:+.4f} m/s in {self.sup.state.value}")
        elif isinstance(msg, ActuatorState):
            if stopped and msg.moving:
                self._violate(f"{msg.t:.2f}: {msg.device} moving in {self.sup.state.value}")
        elif isinstance(msg, FaultRecord):
            self.faults.append(msg)
            if msg.reason.startswith("internal error"):
                self.internal_errors += 1
                self._violate(f"{msg.t:.2f}: {msg.reason}")

    def seen_from(self, spec: FaultSpec, t0: float, reaction_t: float) -> float:
        """When the fault could first be seen: a stall only once the device was driven."""
        if not needs_command(spec):
            return t0
        if spec.device == "slide":  # the drive under way when it reacted
            return max([t0, *(s for s in self.drive_starts if s <= reaction_t)])
        return max(t0, self.last_move.get(spec.device, t0))


def _check_fault(mon: Monitor, spec: FaultSpec, t0: float, t_end: float, report: dict[str, Any]) -> None:
    cause, action = EXPECTED[(spec.device, spec.kind)]
    devs = targets(spec)
    hit = next((f for f in mon.faults if f.t >= t0 - 1e-6 and f.source in devs and f.cause == cause), None)
    key = f"{spec.device}/{spec.kind}"
    report["by_kind"][key] += 1
    if hit is None:
        if needs_command(spec):
            report["latent"] += 1
            return
        mon._violate(f"{t0:.2f}: {key} got no {action.label} ({cause}) by {t_end:.2f}")
        return
    report["reactions"][hit.action] += 1
    if hit.action != action.label:
        mon._violate(f"{t0:.2f}: {key} reached {hit.action}, expected {action.label}")
    seen = mon.seen_from(spec, t0, hit.t)
    latency = hit.t - seen
    report["max_latency_ratio"] = max(report["max_latency_ratio"], latency / hit.bound_s if hit.bound_s else 0.0)
    if latency > hit.bound_s + 1e-6:
        mon._violate(f"{t0:.2f}: {key} -> {hit.cause} after {latency:.3f} s > bound {hit.bound_s:.3f} s")


async def _wait_end(sup: Supervisor, until: float) -> None:
    while sup.now() < until and sup.state in (State.RUNNING, State.PAUSED):
        await asyncio.sleep(0.5)


async def _drive(sup: Supervisor, mon: Monitor, hours: float, seed: int, faults: bool,
                 missions: list[Mission], report: dict[str, Any]) -> None:
    await sup.wait_ready()
    rng = random.Random(seed)
    end = hours * 3600.0
    inj = injector_for(sup)
    assert sup.resources is not None
    world = world_for(sup.clock, sup.cfg.robot, sup.cfg.sim, sup.resources)
    kinds = sorted(EXPECTED)
    base_tasks = len(asyncio.all_tasks())
    while sup.now() < end:
        if sup.power.soc < SWAP_BELOW_SOC:
            world.battery.soc = 0.95
            sup.power.battery_replaced()
            report["battery_swaps"] += 1
            await asyncio.sleep(2.0)
        m = _here(rng.choice(missions), sup.pose.last)
        if m is None:  # a row mission while the position is not known (a prism dropout): refused, rightly
            await asyncio.sleep(5.0)
            continue
        if sup.dispatch(Event.START, source="soak", mission=m).refused:
            mon._violate(f"{sup.now():.2f}: mission {m.name} refused: {sup.state.value}")
            await asyncio.sleep(5.0)
            continue
        report["missions"] += 1
        spec = None
        if faults and rng.random() < FAULT_P:
            dev, kind = rng.choice(kinds)
            dur = max(MIN_DURATION.get((dev, kind), 0.0), rng.uniform(3.0, 20.0))
            spec = FaultSpec(round(sup.now() + rng.uniform(2.0, 300.0), 2), dev, kind, round(dur, 2))
            await _wait_end(sup, spec.at_s)
            if sup.state is State.RUNNING:
                t0 = sup.now()
                sup.bus.publish(TOPIC_FAULT_INJECTED, FaultInjected(t0, dev, kind, "begin", t0, dur))
                inj.apply(spec)
                report["faults_injected"] += 1
                await asyncio.sleep(dur)
                sup.bus.publish(TOPIC_FAULT_INJECTED, FaultInjected(sup.now(), dev, kind, "end", t0, dur))
                inj.revert(spec)
                await asyncio.sleep(3.0)  # a pause clears (clear_s) and the record settles
                _check_fault(mon, spec, t0, sup.now(), report)
                if sup.state is State.PAUSED:
                    await resume_when_clear(sup)
        await _wait_end(sup, end + 3600.0)
        if sup.state is State.IDLE:
            report["missions_completed"] += 1
        else:
            for _ in range(30):  # the operator resets once the condition is gone
                if not sup.dispatch(Event.RESET, source="soak").refused:
                    break
                await asyncio.sleep(1.0)
            else:
                mon._violate(f"{sup.now():.2f}: reset refused for 30 s: {sup.failsafe.reset_blockers()}")
            report["resets"] += 1
        report["max_tasks"] = max(report["max_tasks"], len(asyncio.all_tasks()) - base_tasks)
        if report["rss_mb_first_hour"] is None and sup.now() >= 3600.0:
            gc.collect()
            report["rss_mb_first_hour"] = round(_rss_mb(), 1)
            report["objects_first_hour"] = len(gc.get_objects())
        await asyncio.sleep(2.0)
    raise MissionFinished


def _here(m: Mission, pose: PoseRecord | None) -> Mission | None:
    """A mission's field laid from where the robot stands, as an operator sets ``field.origin`` at the row's
    start: missions back to back leave the robot wherever the last one ended, and a row is the field's, so
    a row mission is refused anywhere but at its start. None: it has rows and the position is not known."""
    if m.field is None:
        return m
    if pose is None or not pose.valid:
        return None
    heading = (pose.heading_deg + 180.0) % 360.0 - 180.0
    field = m.field.model_copy(update={"origin": (pose.x_m, pose.y_m), "heading_deg": heading})
    return m.model_copy(update={"field": field})


def run_soak(hours: float, seed: int = 1, faults: str | None = "random", *, record: bool = True,
             cfg: AppConfig | None = None, log_dir: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Run the soak; returns the JSON report (``clean`` is True when no invariant was broken)."""
    wall0 = time.monotonic()
    cpu0 = time.process_time()
    cfg = cfg or load_config(None, {"sim.seed": seed})
    missions = [load_mission(ROOT / "configs" / "missions" / f"{n}.toml", cfg.robot.stroke_m) for n in MISSIONS]
    report: dict[str, Any] = {"hours": hours, "seed": seed, "faults": faults or "none", "missions": 0,
                              "missions_completed": 0, "faults_injected": 0, "resets": 0, "latent": 0,
                              "battery_swaps": 0, "by_kind": Counter(), "reactions": Counter(),
                              "max_latency_ratio": 0.0, "max_tasks": 0, "rss_mb_first_hour": None,
                              "objects_first_hour": None}
    tmp = tempfile.TemporaryDirectory(prefix="idrive-soak-", dir=log_dir)
    path = Path(tmp.name) / "soak.mcap"
    holder: dict[str, Any] = {}

    async def main() -> None:
        clock = Clock(wall_epoch=SIM_EPOCH)
        bus = Bus()
        sup = Supervisor(cfg, bus, clock)
        mon = Monitor(sup)
        holder.update(sup=sup, mon=mon, bus=bus)
        bus.listen(mon, None)
        recorder = None
        if record:
            from idrive.recording.recorder import Recorder

            recorder = Recorder.for_run(path, clock=clock, cfg=cfg, message_index=False)
            recorder.attach(bus, logs=False)
            recorder.start()
            holder["recorder"] = recorder

        async def drive(s: Supervisor) -> None:
            await _drive(s, mon, hours, seed, faults == "random", missions, report)

        async def show(s: Supervisor) -> None:
            """The simulated hours done, on a terminal (``idrive.console.progress``): every simulated minute."""
            bar = Progress(hours * 3600.0, f"soak seed {seed}")
            if not bar.on:
                return
            try:
                while True:
                    bar.update(s.now(), f"{s.now() / 3600:.2f} of {hours:g} simulated h, "
                                        f"{report['missions']} missions")
                    await asyncio.sleep(60.0)
            finally:
                bar.close()

        try:
            await sup.run(None, until_done=False, extra_tasks=[drive, *([show] if progress else [])])
        finally:
            if recorder is not None:
                await asyncio.to_thread(recorder.close, 600.0)
        holder["leaked"] = [t.get_name() for t in asyncio.all_tasks() if t is not asyncio.current_task()]

    error: str | None = None
    try:
        run_virtual(main())
    except BaseException as exc:  # the soak's own verdict: reported, not raised
        error = f"{type(exc).__name__}: {exc}"
    sup, mon, bus = holder.get("sup"), holder.get("mon"), holder.get("bus")
    violations: list[str] = list(mon.violations) if mon is not None else []
    if error is not None:
        violations.append(f"unhandled exception: {error}")
    leaked = holder.get("leaked", [])
    if leaked:
        violations.append(f"leaked tasks: {leaked}")
    if bus is not None:
        errs = sum(e.errors for e in bus._listeners)
        if errs:
            violations.append(f"{errs} listener errors")
    gc.collect()
    rss_end = _rss_mb()
    objs_end = len(gc.get_objects())
    if report["rss_mb_first_hour"] is not None and rss_end - report["rss_mb_first_hour"] > 100.0:
        violations.append(f"memory grew {rss_end - report['rss_mb_first_hour']:.0f} MB after the first hour")
    if report["objects_first_hour"] is not None and objs_end > 1.5 * report["objects_first_hour"] + 10_000:
        violations.append(f"live objects grew from {report['objects_first_hour']} to {objs_end}")
    rec = holder.get("recorder")
    if rec is not None and bus is not None:
        report.update(_check_recording(path, bus, rec, violations))
    tmp.cleanup()
    wall = time.monotonic() - wall0
    sim_s = sup.now() if sup is not None and sup._clock is not None else 0.0
    report.update(by_kind=dict(report["by_kind"]), reactions=dict(report["reactions"]),
                  max_latency_ratio=round(report["max_latency_ratio"], 3), rss_mb_end=round(rss_end, 1),
                  objects_end=objs_end, leaked_tasks=len(leaked), violations=violations, clean=not violations,
                  simulated_s=round(sim_s, 1), run_time_s=round(wall, 1),
                  cpu_s=round(time.process_time() - cpu0, 1), speed_x=round(sim_s / wall, 1) if wall else 0.0)
    return report


def _check_recording(path: Path, bus: Bus, rec: Any, violations: list[str]) -> dict[str, Any]:
    """Per topic: bus count = MCAP count, apart from the recorder's counted drops."""
    from mcap.reader import make_reader

    from idrive.recording.recorder import TOPIC_POSE_INVALID

    counts: Counter[str] = Counter()
    files = sorted(path.parent.glob("soak*.mcap"))
    for p in files:
        with open(p, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                violations.append(f"{p.name}: no summary")
                continue
            chans = summary.channels
            for cid, n in summary.statistics.channel_message_counts.items():
                counts[chans[cid].topic] += n
    counts["/pose"] += counts.pop(TOPIC_POSE_INVALID, 0)
    missing = {t: (n, counts.get(t, 0)) for t, n in bus.counts.items() if counts.get(t, 0) != n}
    lost = sum(n - m for n, m in missing.values())
    if rec.failed:
        violations.append(f"recorder failed: {rec.failed}")
    if lost != rec.dropped:
        violations.append(f"recorded != published on {len(missing)} topics: {dict(list(missing.items())[:5])} "
                          f"(drops counted: {rec.dropped})")
    return {"messages": sum(bus.counts.values()), "recorded": sum(counts[t] for t in bus.counts),
            "recorder_dropped": rec.dropped, "mcap_mb": round(sum(p.stat().st_size for p in files) / 1e6, 1)}


def run_soak_jobs(hours: float, seed: int = 1, faults: str | None = "random", *, jobs: int = 1,
                  record: bool = True, log_dir: str | None = None) -> dict[str, Any]:
    """``hours`` split over ``jobs`` processes (one simulated robot each, seeds seed..seed+jobs-1),
    one merged report: the machine's cores used, each robot's invariants checked on its own."""
    if jobs <= 1:
        return run_soak(hours, seed, faults, record=record, log_dir=log_dir)
    from concurrent.futures import ProcessPoolExecutor, as_completed

    wall0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = [pool.submit(run_soak, hours / jobs, seed + i, faults, record=record, log_dir=log_dir,
                            progress=False) for i in range(jobs)]
        bar = Progress(jobs, f"soak, {jobs} robots")
        bar.update(0, f"0 of {jobs} done")
        for n, _f in enumerate(as_completed(futs), 1):
            bar.update(n, f"{n} of {jobs} done")
        bar.close()
        parts = [f.result() for f in futs]
    out: dict[str, Any] = {"hours": hours, "seed": seed, "faults": faults or "none", "jobs": jobs, "parts": parts}
    for k in ("missions", "missions_completed", "faults_injected", "resets", "latent", "battery_swaps",
              "messages", "recorded", "recorder_dropped", "leaked_tasks", "simulated_s", "cpu_s", "mcap_mb"):
        out[k] = round(sum(p.get(k, 0) for p in parts), 1)
    for k in ("by_kind", "reactions"):
        c: Counter[str] = Counter()
        for p in parts:
            c.update(p[k])
        out[k] = dict(c)
    out["max_latency_ratio"] = max(p["max_latency_ratio"] for p in parts)
    out["violations"] = [f"job {i}: {v}" for i, p in enumerate(parts) for v in p["violations"]]
    out["clean"] = all(p["clean"] for p in parts)
    out["run_time_s"] = round(time.monotonic() - wall0, 1)
    out["speed_x"] = round(out["simulated_s"] / out["run_time_s"], 1) if out["run_time_s"] else 0.0
    return out
