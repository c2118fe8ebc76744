"""The real Roboteq driver against the pty protocol simulator, on virtual time.

Each test builds a clock, a context whose publish is ``list.append``, the shared World, the
simulator and the driver, and asserts with numbers: what went over the wire, in which order, how
often, and what the simulated motor did.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from drivers.roboteq.backend import TELEMETRY_QUERIES, RoboteqSettings, RoboteqSlide
from hal.clock import Clock
from hal.config import RobotGeometry, SimConfig
from hal.errors import DeviceError
from hal.interfaces import DeviceContext
from hal.messages import DeviceFault, LinkState, Message, RawFrame, SlideTelemetry
from idrive.vtime import run_virtual
from sim_backends.roboteq_sim import RoboteqSimulator
from sim_backends.world import World, world_for

ROOT = Path(__file__).resolve().parents[2]
SETUP = [b"\x05", b"^ECHOF 1", b"# C", b"^RWD 500", b"~RWD", b"!G 1 0"]
QUERIES = [f"?{q} 1".encode() if per_ch else f"?{q}".encode() for q, per_ch in TELEMETRY_QUERIES]


def run(main: Any) -> Any:
    return run_virtual(main, io_grace_s=0.0005)


@dataclass
class Rig:
    clock: Clock
    msgs: list[Message]
    world: World
    sim: RoboteqSimulator
    drv: RoboteqSlide
    tasks: list[asyncio.Task[Any]] = field(default_factory=list)

    def of(self, kind: type) -> list[Any]:
        return [m for m in self.msgs if isinstance(m, kind)]

    def lines_since(self, t: float) -> list[bytes]:
        return [line for (tt, line) in self.sim.rx_lines if tt >= t]

    def bangs_since(self, t: float) -> list[bytes]:
        """The ``!`` commands the simulated controller received since ``t``."""
        return [line for line in self.lines_since(t) if line.startswith(b"!")]

    def telemetry(self) -> list[SlideTelemetry]:
        return self.of(SlideTelemetry)

    async def until(self, pred: Callable[[], bool], timeout: float = 5.0, step: float = 0.01) -> float:
        """Wait (virtual time) until ``pred()``; returns the time it became true."""
        async with asyncio.timeout(timeout):
            while not pred():
                await asyncio.sleep(step)
        return self.clock.now()


@contextlib.asynccontextmanager
async def rig(sim_kw: dict[str, Any] | None = None, start: bool = True, **settings: Any) -> AsyncIterator[Rig]:
    clock = Clock()
    msgs: list[Message] = []
    ctx = DeviceContext(clock, msgs.append, RobotGeometry(), SimConfig())
    world = world_for(clock, ctx.geometry, ctx.sim, ctx.resources)
    sim = RoboteqSimulator("slide", ctx, **(sim_kw or {}))
    over = await sim.start()
    drv = RoboteqSlide("slide", RoboteqSettings(**{**over, **settings}), ctx)
    r = Rig(clock, msgs, world, sim, drv)
    try:
        if start:
            await drv.start()
            r.tasks = [asyncio.create_task(world.run()), asyncio.create_task(drv.run())]
        yield r
    finally:
        for t in r.tasks:
            t.cancel()
        for t in r.tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        await drv.close()
        await sim.close()


# ---- set-up --------------------------------------------------------------------------------------
def test_setup_sequence_on_the_wire() -> None:
    async def main() -> None:
        async with rig(telemetry="poll") as r:
            await r.until(lambda: len(r.lines_since(0.0)) >= len(SETUP) + len(QUERIES), timeout=1.0)
            await r.until(lambda: len(r.telemetry()) >= 1, timeout=1.0)
            lines = r.lines_since(0.0)
            assert lines[: len(SETUP)] == SETUP
            assert lines[len(SETUP) : len(SETUP) + len(QUERIES)] == QUERIES
            assert r.sim.echo is False and r.sim.rwd_ms == 500 and r.world.watchdog_s == 0.5
            links = r.of(LinkState)
            assert len(links) == 1 and links[0].up
            tx = [f.data for f in r.of(RawFrame) if f.direction == "tx"]  # one frame per write
            assert tx[: len(SETUP)] == [b"\x05", *(s + b"\r" for s in SETUP[1:])]
            assert tx[len(SETUP)] == b"".join(q + b"\r" for q in QUERIES)  # a poll round is one write
            rx = b"".join(f.data for f in r.of(RawFrame) if f.direction == "rx")  # one frame per read
            assert b"\x06" in rx and b"RWD=500\r" in rx and b"+\r" in rx
            # With echo on, the controller echoed ^ECHOF 1 itself before answering.
            assert b"^ECHOF 1\r" in rx

    run(main())


STREAM_QUERIES = [b"?A 1", b"?BA 1", b"?V 2", b"?C 1", b"?S 1", b"?FF", b"?FS", b"?FM 1", b"?T 2", b"?M 1"]


def test_stream_mode_setup_rate_and_values() -> None:
    """The default: one stream line per round, sent by the controller; the driver sends nothing after set-up."""
    async def main() -> None:
        async with rig(sim_kw={"zero_count": 1500, "noise": False}, zero_count=1500, telemetry_hz=50.0) as r:
            n = len(SETUP) + len(STREAM_QUERIES) + 1
            await r.until(lambda: len(r.lines_since(0.0)) >= n, timeout=1.0)
            lines = r.lines_since(0.0)
            assert lines[: len(SETUP)] == SETUP
            assert lines[len(SETUP)] == b'/"DH?","?"' + STREAM_QUERIES[0]
            assert lines[len(SETUP) + 1 : n - 1] == STREAM_QUERIES[1:]
            assert lines[n - 1] == b"# 20"  # 50 Hz
            r.drv.drive(-0.5)
            await asyncio.sleep(1.0)
            t0, before = r.clock.now(), len(r.telemetry())
            rx0 = len([f for f in r.of(RawFrame) if f.direction == "rx"])
            await asyncio.sleep(10.0)
            rate = (len(r.telemetry()) - before) / (r.clock.now() - t0)
            assert rate == pytest.approx(50.0, rel=0.05)
            rx = len([f for f in r.of(RawFrame) if f.direction == "rx"]) - rx0
            assert rx <= 10.0 * 50 * 1.05  # one read (at most) per stream line, not one per value
            assert r.drv.stream_fallbacks == 0, r.drv.last_error
            assert all(not line.startswith(b"?") for line in r.lines_since(t0)), r.lines_since(t0)[:12]  # no polling
            r.drv.drive(-0.5)
            await asyncio.sleep(0.2)
            last = r.telemetry()[-1]
            cpm = r.drv.ctx.geometry.counts_per_m
            assert abs(last.position_m - r.world.u) < 0.03 * 0.05 + 1.0 / cpm  # one 20 ms round of travel
            assert last.encoder_count - 1500 == pytest.approx(last.position_m * cpm)
            assert last.battery_volts == pytest.approx(r.world.battery.volts, abs=0.06)
            assert last.command == pytest.approx(-0.5, abs=1e-3) and last.speed_mps < 0
            assert r.drv.stream_fallbacks == 0

    run(main())


def test_stream_mode_falls_back_to_polling() -> None:
    """A controller that answers no stream (older firmware) is polled: telemetry still flows."""
    from sim_backends.roboteq_sim import RoboteqSimulator

    async def main() -> None:
        original = RoboteqSimulator._stream_define
        RoboteqSimulator._stream_define = lambda self, text: b"-\r"  # type: ignore[method-assign]
        try:
            async with rig() as r:
                await r.until(lambda: len(r.telemetry()) >= 5, timeout=3.0)
                assert r.drv.stream_fallbacks == 1 and "polling instead" in r.drv.last_error
                assert QUERIES[0] in r.lines_since(r.clock.now() - 0.2)
        finally:
            RoboteqSimulator._stream_define = original  # type: ignore[method-assign]

    run(main())


def test_history_mode_setup_and_rate() -> None:
    async def main() -> None:
        async with rig(telemetry="history") as r:
            n = len(SETUP) + len(QUERIES)
            await r.until(lambda: len(r.lines_since(0.0)) > n, timeout=1.0)
            lines = r.lines_since(0.0)
            assert lines[:n] == SETUP + QUERIES
            assert lines[n] == b"# 5"  # 10 queries, one per 5 ms = 20 Hz each
            t0 = r.clock.now()
            before = len(r.of(SlideTelemetry))
            await asyncio.sleep(10.0)
            rate = (len(r.of(SlideTelemetry)) - before) / (r.clock.now() - t0)
            assert rate == pytest.approx(20.0, rel=0.05)
            assert len(r.lines_since(t0)) == 0  # the controller sends on its own: nothing goes out

    run(main())


def test_telemetry_rate_and_scaling() -> None:
    async def main() -> None:
        async with rig(sim_kw={"zero_count": 1500, "noise": False}, zero_count=1500) as r:
            await asyncio.sleep(0.5)
            t0, before = r.clock.now(), len(r.of(SlideTelemetry))
            await asyncio.sleep(10.0)
            n = len(r.of(SlideTelemetry)) - before
            assert n == pytest.approx(200, rel=0.05)
            assert r.drv.incomplete_rounds <= 10 and r.drv.garbage_lines == 0  # a late reply under CPU load
            tel = r.of(SlideTelemetry)[-1]
            cpm = r.drv.ctx.geometry.counts_per_m
            assert tel.encoder_count == round(r.world.u * cpm) + 1500
            assert tel.position_m == pytest.approx(r.world.u, abs=1 / cpm)
            assert tel.battery_volts == pytest.approx(r.world.battery.volts, abs=0.06)
            assert tel.status_flags & 1 and tel.fault_flags == 0
            assert tel.temperature_c == 25.0 and tel.command == 0.0
            assert t0 > 0

    run(main())


def test_speed_and_amps_while_driving() -> None:
    async def main() -> None:
        async with rig(sim_kw={"noise": False}) as r:
            for _ in range(40):
                r.drv.drive(-1.0)
                await asyncio.sleep(0.05)
            tel = r.of(SlideTelemetry)[-1]
            v = -r.world.cfg.slide_speed_mps
            assert tel.speed_mps == pytest.approx(v, rel=0.02)
            assert tel.command == -1.0
            assert tel.motor_amps == pytest.approx(r.world.motor_amps, abs=0.06) and tel.motor_amps > 1.0
            assert tel.battery_amps == pytest.approx(r.world.battery_amps_ctrl, abs=0.06)

    run(main())


# ---- commands ------------------------------------------------------------------------------------
def test_commands_on_the_wire() -> None:
    async def main() -> None:
        async with rig() as r:
            await asyncio.sleep(0.1)
            t = r.clock.now()
            r.drv.drive(0.5)
            await r.until(lambda: len(r.bangs_since(t)) >= 1, timeout=1.0)
            assert r.bangs_since(t) == [b"!G 1 500"]
            assert r.world.command == 0.5
            t = r.clock.now()
            r.drv.drive(-0.25)
            r.drv.stop()
            await r.until(lambda: len(r.bangs_since(t)) >= 2, timeout=1.0)
            assert r.bangs_since(t) == [b"!G 1 -250", b"!G 1 0"]
            assert r.world.command == 0.0

    run(main())


def test_motor_stop_and_command_scale() -> None:
    async def main() -> None:
        async with rig(stop_command="motor_stop", max_command=400) as r:
            await asyncio.sleep(0.1)
            t = r.clock.now()
            r.drv.drive(0.5)
            r.drv.stop()
            await r.until(lambda: len(r.bangs_since(t)) >= 2, timeout=1.0)
            assert r.bangs_since(t) == [b"!G 1 200", b"!MS 1"]
            assert r.world.command == 0.0

    run(main())


def test_watchdog_stops_the_motor_when_setpoints_stop() -> None:
    async def main() -> None:
        async with rig() as r:
            for _ in range(20):  # 1 s of setpoints from the "supervisor"
                r.drv.drive(-1.0)
                await asyncio.sleep(0.05)
            t = r.clock.now()
            r.drv.drive(-1.0)
            await r.until(lambda: len(r.bangs_since(t)) >= 1, timeout=1.0)
            t_last = r.sim.rx_lines[-1][0]  # when the controller got the last setpoint
            assert r.world.v == pytest.approx(-r.world.cfg.slide_speed_mps)  # the slide starts at the front
            await asyncio.sleep(t_last + 0.4 - r.clock.now())
            assert r.world.v < 0.0  # still running inside the watchdog window
            t_stop = await r.until(lambda: r.world.v == 0.0, timeout=2.0, step=0.02)
            decel = r.world.cfg.slide_speed_mps / r.world.cfg.slide_accel_mps2
            assert 0.5 <= t_stop - t_last <= 0.5 + decel + 0.06
            assert r.world.command == 0.0 and r.of(SlideTelemetry)[-1].command == 0.0
            # The next setpoint is led by an explicit stop, in the same write, and the trip is reported.
            t = r.clock.now()
            r.drv.drive(0.3)
            await r.until(lambda: len(r.bangs_since(t)) >= 2, timeout=1.0)
            assert r.bangs_since(t) == [b"!G 1 0", b"!G 1 300"]
            assert r.drv.watchdog_lapses == 1 and r.drv.watchdog_trips_driving == 1
            assert r.of(DeviceFault) == []  # the controller did what it should: not a device fault

    run(main())


def test_emergency_stop_is_one_write_and_latches() -> None:
    async def main() -> None:
        async with rig() as r:
            await asyncio.sleep(0.1)
            writes: list[bytes] = []
            link = r.drv._link
            assert link is not None
            real_write = link.write

            def spy(data: bytes) -> bool:
                if data.startswith(b"!"):
                    writes.append(data)
                return real_write(data)

            link.write = spy  # type: ignore[method-assign]
            r.drv.drive(0.8)
            await asyncio.sleep(0.1)
            writes.clear()
            r.drv.emergency_stop()
            assert writes == [b"!EX\r"]
            await r.until(lambda: r.world.estopped, timeout=1.0)
            assert r.world.command == 0.0
            await r.until(lambda: bool(r.telemetry()[-1].fault_flags & 16), timeout=1.0)
            assert [f.kind for f in r.of(DeviceFault)] == ["emergency_stop"]
            r.drv.drive(0.5)  # latched: the controller ignores setpoints
            await asyncio.sleep(0.1)
            assert r.world.command == 0.0
            writes.clear()
            r.drv.release()
            await r.until(lambda: not r.world.estopped, timeout=1.0)
            assert r.world.command == 0.0  # the 0.5 sent while latched was replaced by the release's stop
            r.drv.drive(0.3)
            # One write, the stop held before the latch opens; the next setpoint needs no stop of its own.
            assert writes == [b"!G 1 0\r!MG\r!G 1 0\r", b"!G 1 300\r"]
            await r.until(lambda: r.telemetry()[-1].fault_flags == 0, timeout=1.0)

    run(main())


@pytest.mark.parametrize("latched", ["held", "ignored"])
def test_release_after_estop_at_speed_does_not_move_the_motor(latched: str) -> None:
    """The controller resumes its pre-e-stop command on !MG (until ^RWD trips); the release must not let it."""
    async def main() -> None:
        async with rig(sim_kw={"noise": False, "estop_commands": latched}) as r:
            for _ in range(10):  # the slide starts at the front: drive it back at speed
                r.drv.drive(-0.8)
                await asyncio.sleep(0.05)
            assert r.world.command == -0.8 and r.world.v == pytest.approx(-0.8 * r.world.cfg.slide_speed_mps)
            r.drv.emergency_stop()
            await r.until(lambda: r.world.estopped and r.world.v == 0.0, timeout=1.0)
            assert r.sim.setpoint == -0.8  # the controller still holds the pre-e-stop command
            ticks: list[tuple[float, float, float, float]] = []
            step = r.world.step

            def spy(dt: float) -> None:
                step(dt)
                ticks.append((r.clock.now(), r.world.command, r.world.v, r.world.u))

            r.world.step = spy  # type: ignore[method-assign]
            u0 = r.world.u
            t_release = r.clock.now()
            r.drv.release()  # and nothing after it: the supervisor sends no setpoint until the next stroke
            await r.until(lambda: not r.world.estopped, timeout=1.0)
            await asyncio.sleep(1.0)  # twice ^RWD (0.5 s): long enough for a resumed command to show
            after = [tk for tk in ticks if tk[0] >= t_release]
            assert len(after) >= 50  # every 20 ms world tick for a second
            moving = [tk for tk in after if tk[1] != 0.0 or tk[2] != 0.0]
            assert moving == [], f"motor moved after release: {moving[:3]} ... ({len(moving)} ticks)"
            assert r.world.u == u0 and r.sim.setpoint == 0.0
            assert r.drv.watchdog_trips_driving == 0

    run(main())


def test_fault_flag_reported_once_when_it_appears() -> None:
    async def main() -> None:
        async with rig() as r:
            await asyncio.sleep(0.2)
            r.sim.injected_faults = 1 | 4
            await r.until(lambda: len(r.of(DeviceFault)) >= 2, timeout=1.0)
            n = len(r.telemetry())
            await r.until(lambda: len(r.telemetry()) >= n + 10, timeout=2.0)  # ten more rounds, same flags
            faults = r.of(DeviceFault)
            assert sorted(f.kind for f in faults) == ["overheat", "undervoltage"]
            assert r.of(SlideTelemetry)[-1].fault_flags == 5

    run(main())


# ---- link loss -----------------------------------------------------------------------------------
def test_unplug_publishes_link_down_then_recovers_with_setup_redone() -> None:
    async def main() -> None:
        async with rig(reconnect_initial_s=0.25, reconnect_max_s=1.0) as r:
            await asyncio.sleep(0.5)
            t_unplug = r.clock.now()
            r.sim.unplug()
            t_down = await r.until(lambda: any(not m.up for m in r.of(LinkState)), timeout=2.0)
            assert t_down - t_unplug <= 1.1  # EIO at once, or at worst the 1 s silence timeout
            assert r.drv.dropped_commands == 0
            r.drv.drive(0.5)  # on a dead link: dropped and counted, never raised
            assert r.drv.dropped_commands == 1
            await asyncio.sleep(2.0)
            t_replug = r.clock.now()
            r.sim.replug(power_cycle=True)
            assert r.sim.echo is True
            await r.until(lambda: r.of(LinkState)[-1].up, timeout=5.0)
            ups = [m.up for m in r.of(LinkState)]
            assert ups == [True, False, True]
            assert r.lines_since(t_replug)[: len(SETUP)] == SETUP
            assert r.sim.echo is False and r.sim.rwd_ms == 500
            n = len(r.telemetry())
            await asyncio.sleep(2.0)
            assert 30 <= len(r.telemetry()) - n <= 41  # 20 Hz again (a few late under CPU load)
            assert r.drv.reconnects == 1

    run(main())


def test_port_that_does_not_exist() -> None:
    async def main() -> None:
        async with rig(start=False) as r:
            drv = RoboteqSlide("slide", RoboteqSettings(port="/dev/ttyNOPE9"), r.drv.ctx)
            with pytest.raises(DeviceError) as ei:
                await drv.start()
            msg = str(ei.value)
            assert msg == ("slide: cannot open /dev/ttyNOPE9: No such file or directory "
                           "(config: devices.slide.settings.port)")
            assert ei.value.field == "devices.slide.settings.port"

    run(main())


@pytest.mark.parametrize("mode", ["garbage", "silent"])
def test_wrong_baud_is_detected(mode: str) -> None:
    async def main() -> None:
        async with rig(sim_kw={"mode": mode}, start=False) as r:
            t0 = r.clock.now()
            with pytest.raises(DeviceError) as ei:
                await r.drv.start()
            msg = str(ei.value)
            assert "no valid reply at 115200 baud: wrong baud rate or not a Roboteq" in msg
            assert msg.endswith("(config: devices.slide.settings.baud)")
            assert ("silent" in msg) == (mode == "silent")
            await r.until(lambda: len(r.sim.rx_lines) >= 3, timeout=1.0)
            assert [line for _, line in r.sim.rx_lines] == [b"\x05"] * 3  # 3 probes, nothing else sent
            assert r.clock.now() - t0 >= 3 * 0.25 - 1e-6  # each waited reply_timeout_s

    run(main())


def test_unarmed_watchdog_is_refused() -> None:
    async def main() -> None:
        async with rig(start=False) as r:
            r.sim._config_read = lambda name: 0  # type: ignore[method-assign]  # firmware ignoring ^RWD
            with pytest.raises(DeviceError) as ei:
                await r.drv.start()
            assert "watchdog not armed" in str(ei.value) and "RWD=0" in str(ei.value)
            assert ei.value.field == "devices.slide.settings.rwd_ms"
            assert not any(line.startswith(b"?") for _, line in r.sim.rx_lines)  # no telemetry started

    run(main())


def test_garbage_lines_are_counted_not_fatal() -> None:
    async def main() -> None:
        async with rig() as r:
            await asyncio.sleep(0.3)
            n = len(r.of(SlideTelemetry))
            r.sim.inject(b"\xff\xfe\rA=1::2\rZZZ\r")
            await r.until(lambda: r.drv.garbage_lines >= 3, timeout=1.0)
            await r.until(lambda: len(r.telemetry()) >= n + 20, timeout=2.0)
            assert r.drv.garbage_lines == 3
            assert not any(t.done() for t in r.tasks)
            assert [m.up for m in r.of(LinkState)] == [True]

    run(main())


def test_settings_validation() -> None:
    with pytest.raises(ValidationError, match="absolute device path"):
        RoboteqSettings(port="dev/ttyUSB0")
    with pytest.raises(ValidationError, match="rwd_ms"):
        RoboteqSettings(port="/dev/ttyACM0", rwd_ms=0)
    with pytest.raises(ValidationError, match="extra"):
        RoboteqSettings(port="/dev/ttyACM0", bogus=1)  # type: ignore[call-arg]
    s = RoboteqSettings(port="/dev/ttyACM0")
    assert (s.baud, s.channel, s.rwd_ms, s.telemetry_hz, s.telemetry) == (115200, 1, 500, 20.0, "stream")


# ---- end to end ----------------------------------------------------------------------------------
def test_paper_straight_with_the_real_roboteq_driver() -> None:
    from idrive.bench.simulate import simulate
    from idrive.config import validate_config
    from idrive.control.mission import load_mission

    cfg = validate_config({"devices": {"slide": {"backend": "roboteq", "simulator": "roboteq",
                                                 "settings": {"port": "/dev/roboteq-simulated"}}}})
    out = simulate(cfg, load_mission(ROOT / "configs" / "missions" / "paper-straight.toml", 1.12))
    assert out["final_state"] == "IDLE" and out["faults"] == []
    assert out["distance_m"] == pytest.approx(4.98, rel=0.05)
    assert abs(out["heading_change_deg"]) < 2.0
    assert out["duration_s"] / out["cycles"] == pytest.approx(70.0, rel=0.15)
    assert 45.0 <= out["mean_power_w"] <= 70.0  # the whole run; 75 W is while pulling (docs/model.md §6)


# ---- decode CLI and bench ------------------------------------------------------------------------
def test_decode_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import io
    import json
    import types

    from idrive.cli import main as cli_main

    capture = (b"\x06^ECHOF 1\r+\r?A 1\rA=123\r?V\rV=240:245:4980\r?FF\rFF=17\r-\r"
               b"\xff\xfe\rFID=Roboteq v1.8 SDC2130\rC=-12")
    path = tmp_path / "roboteq.bin"
    path.write_bytes(capture)
    # Fed as stdin ("-"): run_decode's open(path).read() leaves the file to the GC, which pytest's
    # filterwarnings=error turns into a ResourceWarning failure (reported; idrive/review/decode.py is shared).
    monkeypatch.setattr("sys.stdin", types.SimpleNamespace(buffer=io.BytesIO(path.read_bytes())))
    assert cli_main(["decode", "roboteq", "-"]) == 0
    items = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    kinds = [i.get("type", "error") for i in items]
    assert kinds == ["presence", "command", "ack", "command", "reply", "command", "reply", "command", "reply",
                     "nak", "error", "text", "error"]
    assert items[4]["motor_amps"] == [12.3]
    assert items[6]["battery_volts"] == 24.5 and items[6]["five_volt_volts"] == 4.98
    assert items[8]["fault_flags"] == ["emergency_stop", "overheat"]
    assert items[10] == {"error": "non-ascii", "raw": "fffe"}
    assert items[12]["raw"] == b"C=-12".hex()


def test_session_rx_capture_decodes_cleanly() -> None:
    """The rx RawFrames a session records replay through the decoder without a single error."""
    from drivers.roboteq.decode import decode_capture

    async def main() -> bytes:
        async with rig() as r:
            r.drv.drive(-0.5)
            await r.until(lambda: len(r.telemetry()) >= 10, timeout=2.0)
            return b"".join(f.data for f in r.of(RawFrame) if f.direction == "rx")

    items = list(decode_capture(run(main())))
    assert len(items) > 9 and not [i for i in items if "error" in i]
    streams = [i for i in items if i.get("type") == "stream"]
    assert len(streams) >= 9 and all(len(i["values"]) == 10 for i in streams)


def test_bench_round_trip_figures() -> None:
    from drivers.roboteq.bench import bench_round_trip

    fig = bench_round_trip(20)
    assert fig["n"] == 20
    assert 0 < fig["p50_ms"] <= fig["p99_ms"] <= fig["max_ms"]
    assert fig["round_p50_ms"] > 0
