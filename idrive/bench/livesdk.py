"""Our live view (``idrive.daemon.live``) against Foxglove's own SDK (``foxglove-sdk``), same message mix.

Issue 16 asked for the SDK unless measurement shows it does not fit; this is that measurement, kept
so it can be re-run: ``python -m idrive.bench.livesdk`` (``--seconds``, ``--json``). It needs
``pip install foxglove-sdk`` in the venv (not a project dependency); without it only our side runs.

The set-up is the daemon's: a control thread with its own event loop ticks at 200 Hz and publishes
``/pose`` every tick and ``/status`` every 20th (10 Hz) on the bus; the front (this thread's loop)
serves the viewers, ``/pose``, ``/tf`` (from the same pose) and ``/status`` in the recording's JSON.

- **ours**: ``LiveServer`` on the front loop, per-client throttle ``live.max_rate_hz``.
- **sdk**: one bus subscription on the front, each message converted once (the recorder's
  converters, as ours) and handed to ``foxglove.Channel.log``; the SDK's server runs on its own
  (Rust/tokio) threads. It has no per-client rate limit, so the "20 Hz" rows throttle each
  channel once for everyone before ``log``.

Viewers are plain ``websockets`` clients in a separate process (their CPU is not counted), each
subscribed to the three topics; they check every advertised schema against the recording's and
validate the first messages. Figures: process CPU (every thread, ``time.process_time``) per bus
message, minus a baseline run with no live view in the same run; the control tick's lateness
(p99, max) against that baseline, which is where a server holding the GIL would show; the threads
each server adds; and, with one viewer that stops reading, what the others still get and how the
process's memory grows. Absolute CPU on a shared, loaded machine is noisy: read the ratios.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import logging
import math
import os
import re
import statistics
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import structlog

from hal.clock import Clock
from idrive.bus import Bus
from idrive.config import LiveConfig
from idrive.control.records import TOPIC_POSE, TOPIC_STATUS, PoseRecord, StatusRecord
from idrive.daemon import live
from idrive.daemon.port import ControlPort

SUBPROTOCOL = live.SUBPROTOCOL
# what the Foxglove app offers: the SDK's server accepts only foxglove.sdk.v1 (HTTP 400 to a viewer that
# offers foxglove.websocket.v1 alone: Lichtblick, Foxglove Studio 1.x); ours only foxglove.websocket.v1
OFFERED = ["foxglove.sdk.v1", SUBPROTOCOL]
OFFERED_HEADER = ", ".join(OFFERED)
TICK_HZ = 200.0
STATUS_EVERY = 20  # ticks: 10 Hz
TOPICS = ("/pose", "/status", "/tf")
BUS_MSGS_PER_S = TICK_HZ + TICK_HZ / STATUS_EVERY  # 210: what the control loop publishes


def sdk_available() -> bool:
    try:
        import foxglove  # noqa: F401
    except ImportError:
        return False
    return True


# ---- the control loop ---------------------------------------------------------------------------------
@dataclass
class Control:
    """A 200 Hz tick on a thread of its own, publishing the mix; its lateness is the GIL's witness."""

    bus: Bus = field(default_factory=Bus)
    port: ControlPort = field(init=False)
    loop: asyncio.AbstractEventLoop = field(default_factory=asyncio.new_event_loop)
    lateness: list[float] = field(default_factory=list)
    published: int = 0
    measuring: bool = False
    native_id: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def __post_init__(self) -> None:
        self.port = ControlPort(self.bus.publish)
        self.port.bind(self.loop)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.loop.close()

    def _run(self) -> None:
        self.port.claim()
        self.native_id = threading.get_native_id()
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self._ticks())

    async def _ticks(self) -> None:
        loop, period = self.loop, 1.0 / TICK_HZ
        t0, k = loop.time(), 0
        while not self._stop.is_set():
            k += 1
            target = t0 + k * period
            await asyncio.sleep(max(0.0, target - loop.time()))
            now = loop.time()
            t = now - t0
            self.bus.publish(TOPIC_POSE, PoseRecord(t, 3.0 + 0.1 * t, 12.0, 0.0, 30.0 + t, 0.5, -0.2))
            n = 1
            if k % STATUS_EVERY == 0:
                self.bus.publish(TOPIC_STATUS, StatusRecord(t, "MISSION", "drive", 3, k // 200, 0.0, 3.0, 12.0,
                                                            30.0, 410.0, 12.5))
                n = 2
            if self.measuring:
                self.lateness.append(now - target)
                self.published += n


# ---- the two servers ------------------------------------------------------------------------------
class Ours:
    name = "ours"

    def __init__(self, ctl: Control, rate_hz: float) -> None:
        self.cfg = LiveConfig(enabled=True, port=free_port(), max_rate_hz=rate_hz)
        self.server = live.LiveServer(ctl.bus, ctl.port, Clock(), self.cfg)
        self.task: asyncio.Task[None] | None = None

    async def start(self) -> int:
        self.task = asyncio.get_running_loop().create_task(self.server.run())
        await asyncio.wait_for(self.server.listening.wait(), 10.0)
        assert self.server.bound_port is not None
        return self.server.bound_port

    def counters(self) -> dict[str, Any]:
        s = self.server.summary()
        return {k: s[k] for k in ("sent", "throttled", "dropped_slow", "queue_dropped")}

    async def stop(self) -> None:
        if self.task is not None:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)


class Sdk:
    """The SDK as we would wire it: convert once on the front, ``Channel.log`` the bytes."""

    name = "sdk"

    def __init__(self, ctl: Control, rate_hz: float) -> None:
        import foxglove

        self.fg = foxglove
        self.ctl = ctl
        self.rate_hz = rate_hz
        self.ctx = foxglove.Context()
        self.chans = [c for c in live.channels() if c.topic in TOPICS]
        self.out = {c.id: foxglove.Channel(c.topic, schema=foxglove.Schema(name=c.schema_name, encoding="jsonschema",
                                                                          data=c.schema.encode()),
                                           message_encoding="json", context=self.ctx) for c in self.chans}
        self.server: Any = None
        self.task: asyncio.Task[None] | None = None
        self.logged = 0
        self.throttled = 0

    async def start(self) -> int:
        self.server = self.fg.start_server(name="idrive", host="127.0.0.1", port=0, context=self.ctx)
        self.task = asyncio.get_running_loop().create_task(self._pump())
        return int(self.server.port)

    async def _pump(self) -> None:
        sub = await self.ctl.port.call(self.ctl.bus.subscribe, [TOPIC_POSE, TOPIC_STATUS], maxsize=256)
        clock, loop = Clock(), asyncio.get_running_loop()
        min_dt = 1.0 / self.rate_hz
        last: dict[int, float] = {}
        try:
            while True:
                for topic, msg in [await sub.get(), *sub.drain()]:
                    now = loop.time()
                    for ch in self.chans:
                        if ch.bus_topic != topic:
                            continue
                        if now - last.get(ch.id, -math.inf) < min_dt - 1e-9:
                            self.throttled += 1
                            continue
                        ns = clock.to_unix_ns(msg.t)
                        data = ch.convert(msg, ns)
                        if data is None:
                            continue
                        last[ch.id] = now
                        self.out[ch.id].log(data, log_time=ns)
                        self.logged += 1
        finally:
            self.ctl.port.post(sub.close)

    def counters(self) -> dict[str, Any]:
        return {"logged": self.logged, "throttled": self.throttled, "sdk_warnings": SDK_LOG.lines()}

    async def stop(self) -> None:
        if self.task is not None:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)
        if self.server is not None:
            self.server.stop()
        for c in self.out.values():
            c.close()


class _SdkLog(logging.Handler):
    """The SDK's own log lines (it logs through Python's logging): the only place it tells of a drop."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith("foxglove"):
            self.records.append(record.getMessage()[:160])

    def lines(self) -> list[str]:
        out, self.records = self.records, []
        return out


SDK_LOG = _SdkLog()


# ---- measuring --------------------------------------------------------------------------------------
def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def threads() -> dict[int, str]:
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                out[int(tid)] = f.read().strip()
        except OSError:
            pass
    return out


def thread_cpu() -> dict[int, int]:
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                out[int(tid)] = int(f.read().split()[0])
        except OSError:
            pass
    return out


def rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def listening_on(port: int) -> list[str]:
    """The local addresses a TCP socket listens on at ``port`` (from /proc/net/tcp{,6})."""
    found = []
    for path, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            with open(path) as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, st = row.split()[1], row.split()[3]
            addr, p = local.split(":")
            if st == "0A" and int(p, 16) == port:
                found.append(_addr(addr, width))
    return found


def send_queues(port: int) -> list[int]:
    """Bytes the kernel holds unsent on each connection accepted at ``port`` (tx_queue), largest first."""
    out = []
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(path) as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if int(cols[1].split(":")[1], 16) == port and cols[3] == "01":  # ESTABLISHED, server side
                out.append(int(cols[4].split(":")[0], 16))
    return sorted(out, reverse=True)


def _addr(hexaddr: str, width: int) -> str:
    import ipaddress

    raw = bytes.fromhex(hexaddr)
    if width == 8:
        return str(ipaddress.IPv4Address(raw[::-1]))
    return str(ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))))


async def run_viewers(port: int, n: int, seconds: float, slow: bool) -> dict[str, Any]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "idrive.bench.livesdk", "--viewer", str(port), "--clients", str(n),
        "--seconds", str(seconds), *(["--slow"] if slow else []),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), seconds + 30.0)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"viewer process failed: {err.decode()[-800:]}")
    return dict(json.loads(out))


async def one_run(ctl: Control, impl: str, n: int, rate_hz: float, seconds: float,
                  slow: bool = False) -> dict[str, Any]:
    before_threads = set(threads())
    server: Ours | Sdk | None = None
    if impl == "ours":
        server = Ours(ctl, rate_hz)
    elif impl == "sdk":
        server = Sdk(ctl, rate_hz)
    port = await server.start() if server is not None else 0
    bound = listening_on(port) if server is not None else []
    added = {tid: name for tid, name in threads().items() if tid not in before_threads}
    viewers = asyncio.get_running_loop().create_task(run_viewers(port, n, seconds, slow)) if server else None
    await asyncio.sleep(1.5)  # connected and subscribed: measure the steady state
    ctl.lateness.clear()
    ctl.published = 0
    rss0, cpu0, per0, w0 = rss_kb(), time.process_time(), thread_cpu(), time.perf_counter()
    ctl.measuring = True
    await asyncio.sleep(seconds - 3.0 if server else seconds)
    ctl.measuring = False
    cpu1, per1, w1, rss1 = time.process_time(), thread_cpu(), time.perf_counter(), rss_kb()
    counters = server.counters() if server is not None else {}  # before the viewers leave: ours forgets them
    if slow:
        counters["kernel_send_queues_bytes"] = send_queues(port)
    seen = await viewers if viewers is not None else {}
    if server is not None:
        await server.stop()
    main_id, cid = threading.main_thread().native_id, ctl.native_id
    by = {"front": 0, "control": 0, "other": 0}
    for tid, ns in per1.items():
        d = ns - per0.get(tid, 0)
        by["front" if tid == main_id else "control" if tid == cid else "other"] += d
    late = sorted(ctl.lateness) or [0.0]
    cpu_s = cpu1 - cpu0
    return {
        "impl": impl, "clients": n, "rate_hz": rate_hz, "slow_viewer": slow, "wall_s": w1 - w0,
        "bus_msgs": ctl.published, "cpu_s": cpu_s, "cpu_pct": 100 * cpu_s / (w1 - w0),
        "cpu_us_per_bus_msg": 1e6 * cpu_s / max(1, ctl.published),
        "cpu_by_thread_pct": {k: 100 * v / 1e9 / (w1 - w0) for k, v in by.items()},
        "tick_late_p50_ms": 1e3 * late[len(late) // 2], "tick_late_p99_ms": 1e3 * late[int(0.99 * (len(late) - 1))],
        "tick_late_max_ms": 1e3 * late[-1], "rss_growth_kb": rss1 - rss0,
        "threads_added": sorted(set(added.values())), "n_threads_added": len(added), "listening": bound,
        "server": counters, "viewers": seen,
    }


def schema_check(viewers: dict[str, Any]) -> dict[str, Any]:
    """Does every advertised channel carry the recording's schema name, encoding and JSON schema?"""
    ours = {c.topic: c for c in live.channels() if c.topic in TOPICS}
    adv = viewers.get("advertised", {})
    same = {}
    for topic, c in ours.items():
        a = adv.get(topic)
        same[topic] = bool(a) and a["schemaName"] == c.schema_name and a["encoding"] == "json" \
            and a["schemaEncoding"] == "jsonschema" and json.loads(a["schema"]) == json.loads(c.schema)
    layout = layout_topics()
    return {"same_schema": same, "valid_messages": viewers.get("valid", {}), "invalid": viewers.get("invalid", 0),
            "layout_topics_served": sorted(t for t in layout if t in adv),
            "layout_topics_missing": sorted(t for t in layout if t not in adv and t in TOPICS)}


def layout_topics() -> set[str]:
    from idrive.config import ROOT

    text = (ROOT / "configs" / "foxglove" / "idrive.json").read_text()
    return {t for t in TOPICS if f'"{t}' in text}


def install_size() -> dict[str, Any]:
    import importlib.util

    def size(mod: str) -> float | None:
        spec = importlib.util.find_spec(mod)
        if spec is None or not spec.submodule_search_locations:
            return None
        total = 0
        for root, _d, files in os.walk(next(iter(spec.submodule_search_locations))):
            total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
        return round(total / 1e6, 1)

    return {"foxglove_sdk_mb": size("foxglove"), "websockets_mb": size("websockets")}


async def bench(seconds: float, stall_s: float) -> dict[str, Any]:
    ctl = Control()
    ctl.start()
    impls = ["ours", *(["sdk"] if sdk_available() else [])]
    runs = []
    try:
        await asyncio.sleep(0.5)
        base = await one_run(ctl, "none", 0, 0, seconds)
        for rate in (20.0, 1000.0):
            for n in (1, 4):
                for impl in impls:
                    runs.append(await one_run(ctl, impl, n, rate, seconds))
                    print(f"  {impl:4s} {n} client(s) {rate:g} Hz: {runs[-1]['cpu_pct']:.1f} % CPU", file=sys.stderr)
        slow = [await one_run(ctl, impl, 3, 1000.0, stall_s, slow=True) for impl in impls]
    finally:
        ctl.stop()
    for r in [*runs, *slow]:
        r["cpu_us_per_bus_msg_over_baseline"] = r["cpu_us_per_bus_msg"] - base["cpu_us_per_bus_msg"]
        r["tick_late_p99_vs_baseline"] = r["tick_late_p99_ms"] / max(1e-6, base["tick_late_p99_ms"])
    sdk_schema = next((schema_check(r["viewers"]) for r in runs if r["impl"] == "sdk"), None)
    ours_schema = next(schema_check(r["viewers"]) for r in runs if r["impl"] == "ours")
    return {"baseline": base, "runs": runs, "slow": slow, "schemas": {"ours": ours_schema, "sdk": sdk_schema},
            "install": install_size(), "load_1min": os.getloadavg()[0], "cpus": os.cpu_count()}


def table(res: dict[str, Any]) -> str:
    b = res["baseline"]
    lines = [f"baseline (control tick only): {b['cpu_pct']:.1f} % CPU, {b['cpu_us_per_bus_msg']:.0f} µs/bus msg, "
             f"tick late p99 {b['tick_late_p99_ms']:.2f} ms, max {b['tick_late_max_ms']:.2f} ms",
             f"{'impl':5s} {'cl':>2s} {'rate':>6s} {'CPU%':>5s} {'µs/msg+':>8s} {'front%':>6s} {'other%':>6s} "
             f"{'p99ms':>6s} {'maxms':>6s} {'frames/s/cl':>11s} threads"]
    for r in res["runs"] + res["slow"]:
        v = r["viewers"]
        fps = v.get("frames_per_s_fast", 0.0)
        by = r["cpu_by_thread_pct"]
        row = (f"{r['impl']:5s} {r['clients']:2d} {r['rate_hz']:6g} {r['cpu_pct']:5.1f} "
               f"{r['cpu_us_per_bus_msg_over_baseline']:8.0f} {by['front']:6.1f} {by['other']:6.1f} "
               f"{r['tick_late_p99_ms']:6.2f} {r['tick_late_max_ms']:6.2f} {fps:11.1f} "
               f"+{r['n_threads_added']} {','.join(r['threads_added'])[:40]}")
        if r["slow_viewer"]:
            srv = r["server"]
            dropped = srv.get("queue_dropped", 0) + srv.get("dropped_slow", 0) if r["impl"] == "ours" else "not told"
            row += (f"  [+1 stalled viewer: {max(srv['kernel_send_queues_bytes'], default=0) / 1e6:.1f} MB in the "
                    f"kernel for it, dropped {dropped}, rss +{r['rss_growth_kb']} kB]")
        lines.append(row)
    for impl, s in res["schemas"].items():
        if s is not None:
            lines.append(f"{impl}: recording's schemas {s['same_schema']}, invalid messages {s['invalid']}, "
                         f"layout topics served {s['layout_topics_served']}")
    lines.append(f"listening: {sorted({a for r in res['runs'] for a in r['listening']})}; install {res['install']}; "
                 f"load {res['load_1min']:.1f} on {res['cpus']} CPUs")
    return "\n".join(lines)


# ---- the viewers' process -----------------------------------------------------------------------------
async def viewers(port: int, n: int, seconds: float, slow: bool) -> dict[str, Any]:
    import jsonschema
    from websockets.asyncio.client import connect

    result: dict[str, Any] = {"advertised": {}, "valid": {}, "invalid": 0, "frames": []}
    stop_at = time.monotonic() + seconds

    async def one(k: int) -> None:
        async with connect(f"ws://127.0.0.1:{port}", subprotocols=OFFERED,  # type: ignore[arg-type]
                           max_size=None, compression=None) as ws:
            chans: dict[int, dict[str, Any]] = {}
            while not all(t in {c["topic"] for c in chans.values()} for t in TOPICS):
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
                if msg.get("op") == "advertise":
                    chans.update({c["id"]: c for c in msg["channels"]})
            want = {c["id"]: c for c in chans.values() if c["topic"] in TOPICS}
            if k == 0:
                result["subprotocol"] = ws.subprotocol
                result["advertised"] = {c["topic"]: {x: c.get(x) for x in ("schemaName", "encoding", "schemaEncoding",
                                                                           "schema")} for c in want.values()}
            validators = {cid: jsonschema.Draft202012Validator(json.loads(c["schema"])) for cid, c in want.items()}
            subs = {i + 1: cid for i, cid in enumerate(want)}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c}
                                                                           for s, c in subs.items()]}))
            frames, t_first = 0, time.monotonic()
            while (left := stop_at - time.monotonic()) > 0:
                try:
                    frame = await asyncio.wait_for(ws.recv(), left)
                except TimeoutError:
                    break
                if isinstance(frame, str) or frame[0] != 0x01:
                    continue
                frames += 1
                sid = int.from_bytes(frame[1:5], "little")
                topic = want[subs[sid]]["topic"]
                if result["valid"].get(topic, 0) < 20:
                    if validators[subs[sid]].is_valid(json.loads(frame[13:])):
                        result["valid"][topic] = result["valid"].get(topic, 0) + 1
                    else:
                        result["invalid"] += 1
            result["frames"].append(frames / max(1e-3, time.monotonic() - t_first))

    tasks = [one(k) for k in range(n)]
    if slow:
        tasks.append(stalled(port, seconds))
    await asyncio.gather(*tasks)
    result["frames_per_s_fast"] = statistics.fmean(result["frames"]) if result["frames"] else 0.0
    return result


async def stalled(port: int, seconds: float) -> None:
    """A viewer that subscribes to everything and then never reads (a tablet gone to sleep)."""
    import socket

    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    try:
        await loop.sock_connect(sock, ("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        await loop.sock_sendall(sock, (f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                                       f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                                       f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {OFFERED_HEADER}\r\n\r\n")
                                  .encode())
        buf = b""
        while b'"advertise"' not in buf or not buf.rstrip().endswith(b"}]}"):
            chunk = await asyncio.wait_for(loop.sock_recv(sock, 65536), 10.0)
            if not chunk:
                return
            buf += chunk
        ids = [int(m) for m in re.findall(rb'\{"id":\s*(\d+)', buf)]
        body = json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in ids]}).encode()
        mask = os.urandom(4)
        head = bytes([0x81, 0x80 | 126]) + len(body).to_bytes(2, "big") if len(body) > 125 \
            else bytes([0x81, 0x80 | len(body)])
        await loop.sock_sendall(sock, head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
        await asyncio.sleep(seconds)  # and never read again
    finally:
        sock.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m idrive.bench.livesdk", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=8.0, help="length of each run (default 8; at least 4)")
    p.add_argument("--stall-seconds", type=float, default=12.0,
                   help="length of the run with a viewer that stops reading (default 12; the kernel's socket "
                        "buffers take megabytes before either server has anything to drop: 60 shows the dropping)")
    p.add_argument("--json", action="store_true", help="every figure as one JSON object")
    p.add_argument("--viewer", type=int, metavar="PORT", help=argparse.SUPPRESS)
    p.add_argument("--clients", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--slow", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.viewer is not None:
        print(json.dumps(asyncio.run(viewers(a.viewer, a.clients, a.seconds, a.slow))))
        return 0
    if a.seconds < 4:
        p.error("--seconds must be at least 4 (1.5 s of it is connecting)")
    if sdk_available():
        import foxglove

        logging.getLogger().addHandler(SDK_LOG)  # before set_log_level: no basicConfig to stderr
        foxglove.set_log_level("INFO")
    else:
        print("foxglove-sdk is not installed (pip install foxglove-sdk): measuring our live view only",
              file=sys.stderr)
    sys.setswitchinterval(0.001)  # as the daemon sets it
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))  # no line per client
    res = asyncio.run(bench(a.seconds, max(a.stall_seconds, a.seconds)))
    print(json.dumps(res, indent=1) if a.json else table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
