"""The recorder's slim copies (``[recorder] slim``): each closed file gets ``NAME.slim.mcap`` beside it.

The copy is ``idrive log slim`` (``idrive.review.slim``), run as a child process, niced, started by the
writer thread once a file is closed (a rotation, the stop; not a file closed for lack of space). Not in the daemon's
own process: slimming an hour's file is many seconds of Python, which on a thread of the daemon would
hold the interpreter lock against the control loop; a child of its own runs on the other core, or after
the control loop, and its failure costs only the copy. Its exit and its last words go to the journal.
At stop the recorder waits for the copies still running (``wait``, bounded): under systemd the unit's
remaining processes are killed once the daemon has exited. A copy cut short leaves only its hidden
temporary file (the copy is renamed into place when finished), which the next start removes, and writes
the copy again (``catch_up``).
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import IO

import structlog

log = structlog.get_logger("idrive.recorder")

DEFAULT_RATE_HZ = 5.0  # [recorder] slim_rate_hz, and `idrive log slim --rate`
MAX_RATE_HZ = 1000.0
SLIM_SUFFIX = ".slim"
NICE = 10
PATTERN = "idrive-*.mcap"  # the daemon's own recordings (as retention has them)
CATCH_UP = 3
# The child lowers its own priority (the control loop comes first): a preexec_fn would run between fork and
# exec in a process with threads, which Python warns may deadlock.
CHILD = (f"import os, sys; os.nice({NICE}); from idrive.cli import main; sys.exit(main(sys.argv[1:]))")


def slim_path_for(path: Path) -> Path:
    """The slim copy's name beside a full recording: ``NAME.slim.mcap``."""
    return path.with_name(f"{path.stem}{SLIM_SUFFIX}{path.suffix or '.mcap'}")


def is_slim(path: Path) -> bool:
    return path.stem.endswith(SLIM_SUFFIX)


class SlimJobs:
    """The child processes writing slim copies: started one per closed file, reaped as they end."""

    def __init__(self, rate_hz: float, python: str = sys.executable) -> None:
        self.rate_hz = rate_hz
        self.python = python
        self.pending: deque[Path] = deque()  # closed files waiting for their copy, oldest first
        # one at a time (the tablet has 2 cores): its output path, the process, and its stderr (a file: a pipe
        # nobody reads while it runs could fill and stop it)
        self.running: tuple[Path, subprocess.Popen[bytes], IO[bytes]] | None = None
        self.written: list[Path] = []
        self.failed: list[tuple[Path, str]] = []
        self._cleaned: set[Path] = set()

    def start(self, path: Path) -> None:
        """Queue the slim copy of the closed recording ``path``, and start it if none is running."""
        if not is_slim(path):
            self.pending.append(path)
        self.pump()

    def catch_up(self, log_dir: Path, newest: int = CATCH_UP) -> list[Path]:
        """Queue the copies the last run did not finish (killed at its stop): of the ``newest`` closed
        recordings in ``log_dir``, those without one. Only the newest: turning ``slim`` on must not set
        the tablet slimming a season of old recordings."""
        found = sorted((p for p in log_dir.glob(PATTERN) if not is_slim(p)), key=lambda p: p.name)[-newest:]
        todo = [p for p in found if not slim_path_for(p).exists()]
        self.pending.extend(todo)
        return todo

    def pump(self) -> None:
        """Note a copy that has ended; start the next one waiting."""
        if self.running is not None:
            out, proc, err = self.running
            code = proc.poll()
            if code is None:
                return
            self.running = None
            self._ended(out, code, err)
        while self.pending and self.running is None:
            self._spawn(self.pending.popleft())

    def _spawn(self, path: Path) -> None:
        if not path.exists():
            return
        self._clean(path.parent)
        out = slim_path_for(path)
        cmd = [self.python, "-c", CHILD, "log", "slim", str(path), str(out), "--rate", f"{self.rate_hz:g}", "--force"]
        err = tempfile.TemporaryFile()  # noqa: SIM115 — closed when the child has ended
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                    close_fds=True)
        except OSError as exc:
            err.close()
            self.failed.append((path, str(exc)))
            log.error("slim_not_started", file=str(path), error=exc.strerror or str(exc))
            return
        self.running = (out, proc, err)

    def wait(self, timeout: float) -> None:
        """Finish the copies queued and running, up to ``timeout`` seconds in all; what is left then runs
        on alone (the one started) or waits for the next start (``catch_up``)."""
        deadline = time.monotonic() + timeout
        self.pump()
        while self.running is not None:
            out, proc, _err = self.running
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("slim_still_running", file=str(out), pid=proc.pid, waited_s=timeout)
                return
            self.pump()

    def _ended(self, out: Path, code: int, err: IO[bytes]) -> None:
        text = b""
        with contextlib.suppress(OSError, ValueError):
            err.seek(0)
            text = err.read()[-4000:]
        err.close()
        last = text.decode("utf-8", "replace").strip().splitlines()[-1:] or [""]
        if code in (0, 6) and out.exists():  # 6: the source was damaged; the copy holds what was readable
            self.written.append(out)
            log.info("slim_written", file=str(out), bytes=out.stat().st_size, partial=code == 6)
        else:
            self.failed.append((out, f"exit {code}: {last[0]}"))
            log.error("slim_failed", file=str(out), exit=code, error=last[0])

    def _clean(self, log_dir: Path) -> None:
        """Remove what a copy cut short (the daemon killed while it ran) left: its hidden temporary file."""
        if log_dir in self._cleaned:
            return
        self._cleaned.add(log_dir)
        for p in log_dir.glob(f".idrive-*{SLIM_SUFFIX}.mcap.*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()
