"""``idrive run``: the long-running daemon on the tablet.

One supervisor on the real-time loop, with the RPC server, the readiness announcement and the stop
watcher as its extra tasks, so a failure of any of them takes the one safe-stop path of the
supervisor. Logs are structlog JSON lines on stdout for journald (with the ``<N>`` syslog-level
prefix when stdout is the journal, so ``journalctl -p warning`` works). High-rate data goes to the
recording, not to the journal (journald rate-limits a service at 10 000 lines per 30 s).

SIGTERM / SIGINT: ``STOPPING=1``, the supervisor's safe stop (slide stopped, actuators held),
devices closed, the recording flushed and closed, exit 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import logging
import os
import signal
import sys
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import Any, TextIO

import structlog

from hal.clock import Clock
from idrive.bus import Bus
from idrive.config import DEVICES, AppConfig, RpcConfig
from idrive.control.supervisor import MissionFinished, Supervisor
from idrive.daemon.methods import build_dispatcher
from idrive.daemon.sdnotify import Notifier
from idrive.daemon.server import RpcServer
from idrive.errors import InputError

log = structlog.get_logger("idrive.daemon")

SYSLOG_LEVEL = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "warn": 4, "info": 6, "debug": 7}


class SyslogPrefix:
    """Wraps a renderer: ``<N>`` in front of each line, which journald turns into PRIORITY."""

    def __init__(self, renderer: Callable[..., Any]) -> None:
        self.renderer = renderer

    def __call__(self, logger: Any, name: str, event: MutableMapping[str, Any]) -> str:
        level = SYSLOG_LEVEL.get(str(event.get("level", name)), 6)
        return f"<{level}>{self.renderer(logger, name, event)}"


def configure_logging(stream: TextIO | None = None, level: int = logging.INFO, journal: bool | None = None) -> None:
    """structlog JSON lines; the syslog prefix when stdout is connected to the journal."""
    if journal is None:
        journal = bool(os.environ.get("JOURNAL_STREAM"))
    renderer: Any = structlog.processors.JSONRenderer(sort_keys=False)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.dict_tracebacks,
            SyslogPrefix(renderer) if journal else renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(level),
        logger_factory=structlog.PrintLoggerFactory(stream or sys.stdout),
        cache_logger_on_first_use=False,
    )


def default_socket_path(env: MutableMapping[str, str] | None = None) -> Path:
    """``$RUNTIME_DIRECTORY/idrive.sock`` under systemd; else the user's runtime dir; else /tmp."""
    e = env if env is not None else os.environ
    if e.get("RUNTIME_DIRECTORY"):
        return Path(e["RUNTIME_DIRECTORY"].split(":")[0]) / "idrive.sock"
    if e.get("XDG_RUNTIME_DIR"):
        return Path(e["XDG_RUNTIME_DIR"]) / "idrive.sock"
    return Path(f"/tmp/idrive-{os.getuid()}.sock")


def socket_path_for(cfg: AppConfig, override: str | None = None) -> Path:
    if override:
        return Path(override)
    if cfg.daemon.socket:
        return Path(cfg.daemon.socket)
    return default_socket_path()


def all_simulated(cfg: AppConfig) -> bool:
    return all(getattr(cfg.devices, n).backend == "sim" and getattr(cfg.devices, n).simulator is None
               for n in DEVICES)


class Daemon:
    """The pieces of one daemon run, kept reachable for tests (they run it in-process too)."""

    def __init__(self, cfg: AppConfig, socket_path: str | Path, env: MutableMapping[str, str] | None = None,
                 bus: Bus | None = None) -> None:
        self.cfg = cfg
        self.socket_path = Path(socket_path)
        self.env = env if env is not None else os.environ
        self.bus = bus or Bus()
        self.rpc_cfg: RpcConfig = getattr(cfg, "rpc", None) or RpcConfig()
        self.notifier = Notifier(self.env)
        self.sup: Supervisor | None = None
        self.server: RpcServer | None = None
        self.recorder: Any = None
        self._stop: asyncio.Event | None = None
        self.stop_reason = ""

    def request_stop(self, reason: str = "requested") -> None:
        if self._stop is not None and not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    def _open_recorder(self, clock: Clock) -> None:
        """Start recording to ``daemon.log_dir``, or refuse to start: a config that asks for a black box
        does not get a robot that drives unrecorded (the config check only knew the path's shape)."""
        log_dir = self.cfg.daemon.log_dir
        if not log_dir:
            return
        if importlib.util.find_spec("idrive.recording.recorder") is None:
            log.error("recording_unavailable", reason="idrive.recording.recorder is not installed", log_dir=log_dir)
            raise InputError("daemon.log_dir", [f"{log_dir}: recording is not installed in this tree"])
        from idrive.recording.recorder import Recorder

        try:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            if not os.access(log_dir, os.W_OK | os.X_OK):
                raise PermissionError(f"{log_dir} is not writable by uid {os.getuid()}")
            self.recorder = Recorder.for_daemon(log_dir, clock, self.cfg)
            self.recorder.attach(self.bus, machine=self.sup.fsm if self.sup is not None else None)
            self.recorder.start()
        except Exception as exc:
            log.error("recording_failed", log_dir=log_dir, error=repr(exc))
            if self.recorder is not None:
                with contextlib.suppress(Exception):
                    self.recorder.close()
            self.recorder = None
            reason = f"{exc.strerror}" if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise InputError("daemon.log_dir", [f"{log_dir}: cannot record there: {reason}"]) from None
        log.info("recording", log_dir=log_dir)

    async def main(self) -> int:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        clock = Clock(wall_epoch=None)
        sup = self.sup = Supervisor(self.cfg, self.bus, clock)
        server = self.server = RpcServer(sup, self.socket_path, build_dispatcher, self.rpc_cfg)
        try:
            server._remove_stale()  # fail before anything starts: no half-started daemon
            self.socket_path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            log.error("socket_unusable", socket=str(self.socket_path), error=str(exc))
            raise InputError("socket", [f"{self.socket_path}: {exc}"]) from None
        self.notifier.add_check("rpc server serving", server.is_serving)
        sup.on_tick.append(self.notifier.on_tick)
        self._open_recorder(clock)
        if self.recorder is not None:
            server.extra["recorder"] = self.recorder
            rec = self.recorder
            # the writer thread alive, unless the recorder stopped on purpose (disk full: a fault, published)
            self.notifier.add_check("recorder alive", lambda: rec.alive() or rec.failed is not None)
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):  # ValueError: not main thread
                loop.add_signal_handler(sig, self.request_stop, sig.name)

        async def rpc(sup: Supervisor) -> None:
            await server.run()

        async def announce(sup: Supervisor) -> None:
            await server.listening.wait()
            self.notifier.status("waiting for devices (HAL self-test)")
            await sup.wait_ready()
            self.notifier.ready(sup.state.value)
            log.info("ready", socket=str(self.socket_path), state=sup.state.value)

        async def stopper(sup: Supervisor) -> None:
            assert self._stop is not None
            await self._stop.wait()
            log.info("stopping", reason=self.stop_reason, state=sup.state.value)
            self.notifier.stopping(f"stopping ({self.stop_reason})")
            raise MissionFinished

        log.info("starting", socket=str(self.socket_path), pid=os.getpid(),
                 devices={n: getattr(self.cfg.devices, n).backend for n in DEVICES})
        code = 0
        try:
            await sup.run(None, until_done=False, extra_tasks=[rpc, announce, stopper])
        except* Exception as eg:
            for failure in eg.exceptions:
                log.error("daemon_failed", error=f"{type(failure).__name__}: {failure}")
            code = 1
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                with contextlib.suppress(Exception):
                    loop.remove_signal_handler(sig)
            if self.recorder is not None:
                with contextlib.suppress(Exception):
                    self.recorder.close()
        log.info("stopped", code=code, state=sup.state.value)
        return code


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
