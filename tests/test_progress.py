"""Progress on a terminal, silence otherwise: ``soak`` and ``bench`` show a progress line on
stderr when it is a tty (tested through a pty), nothing when it is not; ``bench`` prints rounded figures
for people and every digit under ``--json``."""

from __future__ import annotations

import io
import json
import os
import select
import subprocess
import sys
import time
from typing import Any

import pytest

from idrive.bench import figures
from idrive.config import ROOT
from idrive.console.progress import Progress


def _read_all(fd: int, proc: subprocess.Popen[bytes], timeout_s: float = 90.0) -> bytes:
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # the pty's other end closed
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    return bytes(out)


def test_soak_shows_progress_on_a_terminal_and_nothing_when_piped() -> None:
    cmd = [sys.executable, "-m", "idrive", "soak", "--hours", "0.05", "--no-record"]
    master, slave = os.openpty()
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, cwd=ROOT)
        os.close(slave)
        slave = -1
        tty = _read_all(master, proc)
        stdout = proc.communicate(timeout=90)[0]
    finally:
        os.close(master)
        if slave >= 0:
            os.close(slave)
    assert proc.returncode == 0
    assert b"\rsoak seed 1:   0 %" in tty and b"of 0.05 simulated h" in tty
    assert json.loads(stdout)["clean"] is True  # stdout stays the report's alone
    piped = subprocess.run(cmd, capture_output=True, cwd=ROOT, timeout=90)
    assert piped.returncode == 0 and b"\r" not in piped.stderr and b"soak seed" not in piped.stderr
    assert json.loads(piped.stdout)["clean"] is True


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_rewrites_one_line_and_wipes_it() -> None:
    s = _Tty()
    p = Progress(200, "reading x")
    p.stream, p.on = s, True
    for done in (0, 1, 100, 100, 200):
        p.update(done)
    p.close()
    assert s.getvalue() == ("\rreading x:   0 %\rreading x:  50 %\rreading x: 100 %" + "\r" + " " * 16 + "\r")
    quiet = io.StringIO()
    q = Progress(200, "x", stream=quiet)
    q.update(100)
    q.close()
    assert quiet.getvalue() == ""  # not a terminal


def test_bench_progress_counts_the_figures_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    """The measurements replaced by fixed figures: this is about the lines around them."""
    raw = {"mb_per_s": 2.976182404216357, "frames_per_s": 123456.789, "ok": True}
    monkeypatch.setattr(figures, "EXTRA", {"vn100_decode": ("x", "y", {})})
    monkeypatch.setattr(figures, "QUICK", {"vn100_decode": {}})
    monkeypatch.setattr(figures, "_run_extra", lambda name, kw: dict(raw))
    sim = {"mission": "one-cycle", "config": "sim.toml", "sim_per_wall": 1234.5678, "simulated_s": 80.0,
           "wall_s": 0.07, "aim_sim_per_wall": 2000, "cpu_s_per_sim_s": 0.000812345}
    monkeypatch.setattr(figures, "bench_simulation", lambda *a, **k: dict(sim))
    monkeypatch.setattr(figures, "bench_full_rate", lambda *a, **k: {"cpu_s_per_sim_s": 0.0021,
                                                                    "rates_hz": {"imu": 400.0, "prism": 20.0}})
    err = _Tty()
    monkeypatch.setattr(sys, "stderr", err)
    lines: list[str] = []
    result: dict[str, Any] = figures.run_bench(quick=True, out=lines.append)
    shown = err.getvalue()
    assert "\rbench:   0 %  1/4 simulation" in shown and "4/4 peak_rss" in shown
    assert shown.endswith("\r")  # wiped before each result line
    vn = next(x for x in lines if x.startswith("vn100_decode"))
    assert vn == "vn100_decode: mb_per_s 2.976, frames_per_s 1.235e+05, ok true"
    assert result["vn100_decode"]["mb_per_s"] == 2.976182404216357  # every digit for --json
    table = figures.headline_table(result)
    assert "vn100_mb_per_s" in table and "2.976" in table and "2.97618" not in table
