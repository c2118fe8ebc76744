"""``idrive run``: the long-running daemon on the tablet.

Two loops on real time. The **control loop** runs on a thread of its own (``idrive-control``):
the supervisor's TaskGroup with the devices, the tick, the failsafe and the recorder's hand-off.
The **front** runs on the main thread: the JSON-RPC server, the readiness announcement, the
signal handlers, and when configured the Foxglove live view and the operator page. The front
reaches the control loop only through the ``ControlPort`` (``idrive.daemon.port``), so a client
that floods the socket costs the front, never a tick (the GIL gives the control thread the
interpreter at least every 5 ms). A failure on either side
stops both through the supervisor's one safe-stop path.

On virtual time (``--sim-speed``, and the in-process tests) both sides share the one loop and the
port calls straight through: the simulator's clock has no second thread to keep in step with.

Logs are structlog JSON lines on stdout for journald (with the ``<N>`` syslog-level
prefix when stdout is the journal, so ``journalctl -p warning`` works). High-rate data goes to the
recording, not to the journal (journald rate-limits a service at 10 000 lines per 30 s).

SIGTERM / SIGINT: ``STOPPING=1``, the supervisor's safe stop (slide stopped, actuators held),
devices closed, the recording flushed and closed, exit 0.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import importlib.util
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import Any

import structlog

from hal.clock import Clock, sleep_to_grid
from idrive.bus import Bus
from idrive.config import DEVICES, AppConfig
from idrive.config.front import RpcConfig
from idrive.control.supervisor import MissionFinished, Supervisor
from idrive.daemon.gcwatch import GcWatch
from idrive.daemon.live import LiveServer
from idrive.daemon.methods import build_dispatcher
from idrive.daemon.operator import OperatorServer
from idrive.daemon.port import ControlPort
from idrive.daemon.sdnotify import Notifier
from idrive.daemon.seats import LIVE
from idrive.daemon.server import RpcServer
from idrive.errors import InputError

log = structlog.get_logger("idrive.daemon")

SWITCH_INTERVAL_S = 0.001
FRONT_BEAT_S = 0.25  # the front loop's heartbeat, which the systemd watchdog thread checks
def default_socket_path(env: MutableMapping[str, str] | None = None) -> Path:
    """A socket in a directory only its user can write to, never a name others can take first.

    ``$RUNTIME_DIRECTORY/idrive.sock`` under systemd; else ``$XDG_RUNTIME_DIR/idrive/idrive.sock``;
    else ``/run/idrive/idrive.sock`` for root; else ``/tmp/idrive-<uid>/idrive.sock``. The daemon
    creates a missing directory 0700 and refuses one that others could write to
    (``RpcServer.check_path``).
    """
    e = env if env is not None else os.environ
    if e.get("RUNTIME_DIRECTORY"):
        return Path(e["RUNTIME_DIRECTORY"].split(":")[0]) / "idrive.sock"
    if e.get("XDG_RUNTIME_DIR"):
        return Path(e["XDG_RUNTIME_DIR"]) / "idrive" / "idrive.sock"
    if os.getuid() == 0:
        return Path("/run/idrive/idrive.sock")
    return Path(f"/tmp/idrive-{os.getuid()}/idrive.sock")


def socket_path_for(cfg: AppConfig, override: str | None = None) -> Path:
    if override:
        return Path(override)
    if cfg.daemon.socket:
        return Path(cfg.daemon.socket)
    return default_socket_path()


def default_log_dir(env: MutableMapping[str, str] | None = None) -> Path | None:
    """Where the daemon records when ``daemon.log_dir`` is not set: every message goes to MCAP unless a
    config says ``log_dir = ""``.

    ``$STATE_DIRECTORY/recordings`` under systemd (the unit's ``StateDirectory=``: its first directory);
    else ``$XDG_STATE_HOME/idrive/recordings`` (an absolute path only, as the XDG spec asks); else
    ``$HOME/.local/state/idrive/recordings``. None when the environment names no home at all (an
    embedding that passes an empty environment): then the daemon says so and does not record."""
    e = env if env is not None else os.environ
    if e.get("STATE_DIRECTORY"):
        return Path(e["STATE_DIRECTORY"].split(":")[0]) / "recordings"
    xdg = e.get("XDG_STATE_HOME", "")
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / "idrive" / "recordings"
    if e.get("HOME"):
        return Path(e["HOME"]) / ".local" / "state" / "idrive" / "recordings"
    return None


def all_simulated(cfg: AppConfig) -> bool:
    return all(getattr(cfg.devices, n).backend == "sim" and getattr(cfg.devices, n).simulator is None
               for n in DEVICES)


class Daemon:
    """The pieces of one daemon run, kept reachable for tests (they run it in-process too)."""

    def __init__(self, cfg: AppConfig, socket_path: str | Path, env: MutableMapping[str, str] | None = None,
                 bus: Bus | None = None, threaded: bool | None = None) -> None:
        self.cfg = cfg
        self.socket_path = Path(socket_path)
        self.env = env if env is not None else os.environ
        self.bus = bus or Bus()
        self.rpc_cfg: RpcConfig = getattr(cfg, "rpc", None) or RpcConfig()
        self.notifier = Notifier(self.env)
        self.sup: Supervisor | None = None
        self.server: RpcServer | None = None
        self.live: LiveServer | None = None  # the Foxglove live view, when [live] enabled
        self.operator: OperatorServer | None = None  # the operator page, when [operator] enabled
        self.fleet: Any = None  # idrive.daemon.mqtt.FleetClient, when [fleet] is set
        self.recorder: Any = None
        self._stop: asyncio.Event | None = None
        self.stop_reason = ""
        self.threaded = threaded  # None: a thread of its own unless the loop runs on virtual time
        self.port = ControlPort(self.bus.publish)
        self.gcwatch = GcWatch()
        self.control_thread: threading.Thread | None = None
        self.front_beat = time.monotonic()

    async def wait_ready(self) -> None:
        """Until the socket listens and every device has reported; from the front's loop, either way."""
        while self.server is None or self.sup is None or not self.server.listening.is_set() or not self.sup.ready:
            await asyncio.sleep(0.01)

    def request_stop(self, reason: str = "requested") -> None:
        if self._stop is not None and not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    def _open_recorder(self, clock: Clock) -> None:
        """Start recording to ``daemon.log_dir`` (unset: ``default_log_dir``), or refuse to start: a robot
        does not drive unrecorded because a directory was unusable (the config check only knew the
        path's shape). ``log_dir = ""`` is the one way to run without a recording."""
        configured = self.cfg.daemon.log_dir
        if configured == "":
            log.info("recording_off", reason='daemon.log_dir = "" in the config')
            return
        default = default_log_dir(self.env) if configured is None else None
        if configured is None and default is None:
            log.warning("recording_off", reason="daemon.log_dir is not set and the environment has no "
                                                "$STATE_DIRECTORY, $XDG_STATE_HOME or $HOME to record under")
            return
        log_dir = configured or str(default)
        if importlib.util.find_spec("idrive.recording.recorder") is None:
            log.error("recording_unavailable", reason="idrive.recording.recorder is not installed", log_dir=log_dir)
            if configured is None:
                return  # the default asked nothing of this build; a configured log_dir did
            raise InputError("daemon.log_dir", [f"{log_dir}: recording is not installed in this tree"])
        from idrive.recording.recorder import Recorder

        try:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            if not os.access(log_dir, os.W_OK | os.X_OK):
                raise PermissionError(f"{log_dir} is not writable by uid {os.getuid()}")
            self.recorder = Recorder.for_daemon(log_dir, clock, self.cfg)
            # structlog events come from both threads: the port routes the front's to the control loop
            self.recorder.attach(self.bus, machine=self.sup.fsm if self.sup is not None else None,
                                 log_publish=self.port.publish)
            self.recorder.start()  # now: every message from here on is recorded
        except Exception as exc:
            log.error("recording_failed", log_dir=log_dir, error=repr(exc))
            if self.recorder is not None:
                with contextlib.suppress(Exception):
                    self.recorder.close()
            self.recorder = None
            reason = f"{exc.strerror}" if isinstance(exc, OSError) and exc.strerror else str(exc)
            where = log_dir if configured else f"{log_dir} (the default: set daemon.log_dir, or \"\" for none)"
            raise InputError("daemon.log_dir", [f"{where}: cannot record there: {reason}"]) from None
        log.info("recording", log_dir=log_dir)

    async def main(self) -> int:
        from idrive.vtime import VirtualTimeLoop

        front = asyncio.get_running_loop()
        threaded = self.threaded if self.threaded is not None else not isinstance(front, VirtualTimeLoop)
        self._stop = asyncio.Event()
        control = asyncio.new_event_loop() if threaded else front
        clock = Clock(control, wall_epoch=None)
        sup = self.sup = Supervisor(self.cfg, self.bus, clock)
        server = self.server = RpcServer(sup, self.socket_path, build_dispatcher, self.rpc_cfg, self.port)
        try:
            server.check_path()  # fail before anything starts: no half-started daemon
        except OSError as exc:
            log.error("socket_unusable", socket=str(self.socket_path), error=str(exc))
            if threaded:
                control.close()
            raise InputError("socket", [f"{self.socket_path}: {exc}"]) from None
        self.notifier.add_check("rpc server serving", server.is_serving)
        if threaded:
            self.notifier.add_check("front loop alive", lambda: time.monotonic() - self.front_beat < 2.0)
        sup.on_tick.append(self.notifier.on_tick)
        try:
            self._open_recorder(clock)
        except InputError:
            if threaded:
                control.close()
            raise
        server.extra["gcwatch"] = self.gcwatch
        if self.cfg.live.enabled:
            from idrive.recording.recorder import software_version

            self.live = LiveServer(self.bus, self.port, clock, self.cfg.live, software_version(),
                                   geo_origin=self.cfg.field.geo_origin)
            self.live.admit = server.seats.web_admit(LIVE, self.cfg.live.max_clients, "live viewers",
                                                     "live.max_clients")  # its seats are counted with the others
            server.extra["live"] = self.live
        if self.cfg.operator.enabled:
            self.operator = OperatorServer(server, self.cfg.operator, self.rpc_cfg)
            server.extra["operator"] = self.operator
        if self.cfg.fleet is not None:  # the robot's seat in a swarm: an MQTT client on the front
            from idrive.daemon.mqtt import FleetClient

            self.fleet = server.extra["fleet"] = FleetClient(server, self.cfg.fleet)
        if self.recorder is not None:
            server.extra["recorder"] = self.recorder
            rec = self.recorder
            # the writer thread alive, unless the recorder stopped on purpose (disk full: a fault, published)
            self.notifier.add_check("recorder alive", lambda: rec.alive() or rec.failed is not None)
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):  # ValueError: not main thread
                front.add_signal_handler(sig, self.request_stop, sig.name)
        log.info("starting", socket=str(self.socket_path), pid=os.getpid(), threaded=threaded,
                 devices={n: getattr(self.cfg.devices, n).backend for n in DEVICES})
        code = 0
        try:
            if threaded:
                code = await self._run_split(control)
            else:
                code = await self._run_one_loop()
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                with contextlib.suppress(Exception):
                    front.remove_signal_handler(sig)
            if self.recorder is not None:
                with contextlib.suppress(Exception):
                    self.recorder.close()
        log.info("stopped", code=code, state=sup.state.value)
        return code

    def _front_tasks(self) -> tuple[Callable[[], Any], Callable[[], Any], Callable[[], Any]]:
        assert self.server is not None and self.sup is not None and self._stop is not None
        server, sup, stop = self.server, self.sup, self._stop

        async def rpc() -> None:
            await server.run()

        async def announce() -> None:
            await server.listening.wait()
            self.notifier.status("waiting for devices (HAL self-test)")
            while not sup.ready:  # the control loop's flag, read across threads
                await asyncio.sleep(0.02)
            self.notifier.ready(sup.state.value)
            log.info("ready", socket=str(self.socket_path), state=sup.state.value)
            while True:  # the front's heartbeat, for the watchdog's "front loop alive" check
                self.front_beat = time.monotonic()
                await sleep_to_grid(FRONT_BEAT_S)  # the lease watch (lease_s / 8) shares it at its default

        async def stopper() -> None:
            await stop.wait()
            log.info("stopping", reason=self.stop_reason, state=sup.state.value)
            self.notifier.stopping(f"stopping ({self.stop_reason})")
            raise MissionFinished

        return rpc, announce, stopper

    async def _run_one_loop(self) -> int:
        """Virtual time: the supervisor's TaskGroup holds the front's tasks too."""
        assert self.sup is not None
        rpc, announce, stopper = self._front_tasks()
        code = 0
        try:
            extra: list[Callable[[Supervisor], Any]] = [lambda _s: rpc(), lambda _s: announce(), lambda _s: stopper()]
            if self.live is not None:
                live = self.live
                extra.append(lambda _s: live.run())
            if self.operator is not None:
                page = self.operator
                extra.append(lambda _s: page.run())
            if self.fleet is not None:
                fleet = self.fleet
                extra.append(lambda _s: fleet.run())
            await self.sup.run(None, until_done=False, extra_tasks=extra)
        except* Exception as eg:
            for failure in eg.exceptions:
                log.error("daemon_failed", error=f"{type(failure).__name__}: {failure}")
            code = 1
        return code

    async def _run_split(self, control: asyncio.AbstractEventLoop) -> int:
        """Real time: the control loop on its own thread, the front here; either one ending ends both."""
        assert self.sup is not None
        sup = self.sup
        done: concurrent.futures.Future[int] = concurrent.futures.Future()
        control_stop = asyncio.Event()  # set on the control loop, by the port

        async def control_stopper(_sup: Supervisor) -> None:
            await control_stop.wait()
            raise MissionFinished

        def control_main() -> None:
            asyncio.set_event_loop(control)
            self.port.claim()
            try:
                if self.recorder is not None:
                    control.run_until_complete(_rebind_recorder(self.recorder))
                control.run_until_complete(sup.run(None, until_done=False, extra_tasks=[control_stopper]))
                done.set_result(0)
            except BaseException as exc:
                failures = exc.exceptions if isinstance(exc, BaseExceptionGroup) else [exc]
                for failure in failures:
                    if not isinstance(failure, MissionFinished):
                        log.error("control_failed", error=f"{type(failure).__name__}: {failure}")
                done.set_result(1)
            finally:
                with contextlib.suppress(Exception):
                    control.run_until_complete(control.shutdown_asyncgens())
                control.close()

        self.port.bind(control)
        sys.setswitchinterval(SWITCH_INTERVAL_S)  # the longest the front can hold the interpreter from a tick
        self.gcwatch.install(freeze=True)  # a full collection then walks only what came after start-up
        self.control_thread = threading.Thread(target=control_main, name="idrive-control", daemon=True)
        self.control_thread.start()
        rpc, announce, stopper = self._front_tasks()
        code = 0
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(rpc(), name="rpc")
                tg.create_task(announce(), name="announce")
                tg.create_task(stopper(), name="stopper")
                if self.live is not None:
                    tg.create_task(self.live.run(), name="live")
                if self.operator is not None:
                    tg.create_task(self.operator.run(), name="operator")
                if self.fleet is not None:
                    tg.create_task(self.fleet.run(), name="fleet")

                async def watch_control() -> None:
                    nonlocal code
                    # shielded: the group cancelling this task (SIGTERM, the front failing) must not
                    # cancel ``done`` itself, or the finally below would take the control loop for
                    # ended and never ask it for its safe stop
                    code = await asyncio.shield(asyncio.wrap_future(done))
                    log.info("control_loop_ended", code=code, state=sup.state.value)
                    raise MissionFinished

                tg.create_task(watch_control(), name="control")
        except* MissionFinished:
            pass
        except* Exception as eg:
            for failure in eg.exceptions:
                log.error("daemon_failed", error=f"{type(failure).__name__}: {failure}")
            code = 1
        finally:
            if not done.done():
                with contextlib.suppress(RuntimeError):
                    control.call_soon_threadsafe(control_stop.set)  # the supervisor's safe stop runs there
                await asyncio.shield(asyncio.wrap_future(done))
            self.gcwatch.uninstall()
            self.control_thread.join(10.0)
        return code


async def _rebind_recorder(rec: Any) -> None:
    rec.rebind()  # on the control loop: the recorder's fault reports are posted there from now on


def run_daemon(cfg: AppConfig, socket_path: str | Path, sim_speed: float | None = None) -> int:
    """Run until SIGTERM/SIGINT. ``sim_speed`` runs on a VirtualTimeLoop (all-simulated configs only)."""
    daemon = Daemon(cfg, socket_path)
    if sim_speed is None:
        return asyncio.run(daemon.main())
    if not all_simulated(cfg):
        raise InputError("--sim-speed", ["only valid when every device uses the sim backend "
                                         "(real hardware runs on real time)"])
    if not sim_speed > 0:
        raise InputError("--sim-speed", [f"must be > 0 (got {sim_speed})"])
    from idrive.vtime import VirtualTimeLoop

    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(sim_speed)) as runner:
        return runner.run(daemon.main())
