"""Benchmark: an ``estop`` request on the socket → the stop command on the wire, under load.

The daemon runs in-process on the real-time loop, with the real Roboteq driver against its pty
protocol simulator (when both are installed; otherwise the simulated slide, and the figure is the
request → ``SlideCommand(kind="estop")`` on the bus, which the result says). Ten subscribers take
every bus topic at full rate from another thread while one client sends ``estop`` then
``estop.reset``, over and over. Latency is measured on ``time.monotonic`` from the client's write
to the simulator's receipt of ``!EX`` from the pty (and, beside it, to the reply and to the
driver's write).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import json
import selectors
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from hal.messages import RawFrame, SlideCommand
from idrive.config import validate_config


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))] if xs else float("nan")


def _figures(xs: list[float]) -> dict[str, float]:
    ms = [x * 1e3 for x in xs]
    return {"p50_ms": round(_pct(ms, 0.5), 3), "p99_ms": round(_pct(ms, 0.99), 3),
            "max_ms": round(max(ms), 3) if ms else float("nan"),
            "mean_ms": round(statistics.fmean(ms), 3) if ms else float("nan")}


def bench_estop(samples: int = 200, subscribers: int = 10, wire: bool | None = None) -> dict[str, Any]:
    from idrive.daemon.service import Daemon

    if wire is None:
        wire = all(importlib.util.find_spec(m) is not None
                   for m in ("drivers.roboteq.backend", "sim_backends.roboteq_sim"))
    data: dict[str, Any] = {"devices": {"slide": {"backend": "roboteq", "simulator": "roboteq",
                                                  "settings": {"port": "/dev/roboteq-simulated"}}}} if wire else {}
    # the subscribers and the e-stop client are one process of one uid: let them all in
    data["rpc"] = {"max_clients_per_uid": subscribers + 2, "max_clients": max(16, subscribers + 2)}
    cfg = validate_config(data, "bench")
    wire_t: list[float] = []
    restore: Any = None
    if wire:
        from sim_backends.roboteq_sim import RoboteqSimulator

        original = RoboteqSimulator._execute

        def spy(self: Any, line: bytes) -> bytes:
            if line.startswith(b"!EX"):
                wire_t.append(time.monotonic())
            return original(self, line)

        RoboteqSimulator._execute = spy  # type: ignore[method-assign]

        def restore() -> None:
            RoboteqSimulator._execute = original  # type: ignore[method-assign]

    bus_t: list[float] = []
    tx_t: list[float] = []

    def on_cmd(topic: str, msg: Any) -> None:
        if isinstance(msg, SlideCommand) and msg.kind == "estop":
            bus_t.append(time.monotonic())
        elif isinstance(msg, RawFrame) and msg.direction == "tx" and msg.data.startswith(b"!EX"):
            tx_t.append(time.monotonic())

    sent: list[float] = []
    replied: list[float] = []
    received = [0]

    def clients(path: str) -> None:
        """In a separate process, so the clients do not share the daemon's GIL (as on the robot)."""
        r = subprocess.run([sys.executable, "-m", "idrive.bench.daemon", "--clients", path, str(samples),
                            str(subscribers)], capture_output=True, text=True, timeout=600)
        if r.returncode != 0:  # say what the client process said, not only its exit code
            tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
            raise RuntimeError(f"the bench's client process exited {r.returncode}: {' | '.join(tail)}")
        out = json.loads(r.stdout)
        sent.extend(out["sent"])
        replied.extend(out["replied"])
        received[0] = out["received"]

    async def main(path: Path) -> dict[str, Any]:
        d = Daemon(cfg, path, env={})
        d.bus.listen(on_cmd, ["/slide/cmd", "/slide/raw"])
        task = asyncio.get_running_loop().create_task(d.main())
        await d.wait_ready()
        await asyncio.to_thread(clients, str(path))
        assert d.server is not None
        stats = d.server.summary()
        d.request_stop("bench over")
        await task
        return stats

    try:
        with tempfile.TemporaryDirectory() as tmp:
            stats = asyncio.run(main(Path(tmp) / "bench.sock"))
    finally:
        if restore is not None:
            restore()

    def after(ts: list[float]) -> list[float]:
        out, j = [], 0
        for t0 in sent:
            while j < len(ts) and ts[j] < t0:
                j += 1
            if j < len(ts):
                out.append(ts[j] - t0)
        return out

    target = wire_t if wire else bus_t
    result: dict[str, Any] = {
        "measured": "estop request -> !EX received by the Roboteq pty simulator" if wire
        else "estop request -> SlideCommand(kind='estop') on the bus (no Roboteq driver/simulator here)",
        "samples": len(after(target)), "subscribers": subscribers,
        **_figures(after(target)),
        "reply": _figures(replied),
        "telemetry_bytes_to_subscribers": received[0],
        "telemetry_dropped": stats.get("telemetry_dropped", 0),
        "aim_p99_ms": 5.0,
    }
    if wire:
        result["driver_write"] = _figures(after(tx_t))
    return result


def run_clients(path: str, samples: int, subscribers: int) -> dict[str, Any]:
    """The load and the probe: subscribers taking everything, one client sending estop / reset."""
    subs = []
    for _ in range(subscribers):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(path)
        s.sendall(b'{"jsonrpc":"2.0","method":"subscribe","params":{"max_rate_hz":null},"id":1}\n')
        subs.append(s)
    stop = threading.Event()
    received = [0]

    def drain() -> None:
        sel = selectors.DefaultSelector()
        for s in subs:
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ)
        while not stop.is_set():
            for key, _ in sel.select(0.05):
                with contextlib.suppress(BlockingIOError):
                    received[0] += len(key.fileobj.recv(1 << 16))  # type: ignore[union-attr]
        sel.close()

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    time.sleep(1.0)  # let the telemetry flow
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.connect(path)
    f = c.makefile("rb")
    sent, replied = [], []
    for i in range(samples):
        t0 = time.monotonic()
        c.sendall(b'{"jsonrpc":"2.0","method":"estop","params":{"reason":"bench"},"id":%d}\n' % i)
        f.readline()
        replied.append(time.monotonic() - t0)
        sent.append(t0)
        c.sendall(b'{"jsonrpc":"2.0","method":"estop.reset","id":"r"}\n')
        f.readline()
        time.sleep(0.02)
    stop.set()
    reader.join(2)
    for s in [*subs, c]:
        s.close()
    return {"sent": sent, "replied": replied, "received": received[0]}


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--clients":
        print(json.dumps(run_clients(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))))
    else:
        print(json.dumps(bench_estop(), indent=2))
