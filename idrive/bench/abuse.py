"""``idrive bench abuse``: hostile local clients against ``idrive run``, and what another client still gets.

The set-up a user runs: ``idrive run`` as its own process on the real drivers (Roboteq, VN-100,
Trimble on ptys served by ``python -m idrive.bench.serve`` in a third process, and the LA25s behind
its simulated SLCAN adapter on a pty, the driver on interface ``lawicel``). Each attack
runs in its own process (``python -m idrive.bench.abuse attack NAME``) for a few seconds while this
process, as a second client, e-stops and resets the robot at 20 Hz on one connection and, once a
second, e-stops on a fresh connection as ``idrive ctl estop`` does. Per attack it prints:

- the e-stop reply latency p50 / p99 / max (persistent connection), and fresh-connection e-stops
  that failed;
- the worst lateness of the control tick during the attack (``control.timing``);
- faults raised while it ran (``/fault``), and the state after it: it must be IDLE with no reason;
- the daemon's RSS before and after, and whether it is still alive.

Goals: e-stop p99 ≤ 20 ms and tick lateness ≤ 20 ms under every attack, no fault, RSS growth ≤ 10 MB —
a stuck operator page or a script gone wrong on the tablet must never delay a stop or the control tick,
nor grow the daemon until the kernel kills it mid-mission.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from idrive.bench.abuse_doors import DOOR_ATTACKS, NOBODY, VIEWER_UID
from idrive.bench.serve import ALL_DEVICES, device_sections
from idrive.config import ROOT

ATTACKS: dict[str, str] = {
    "batch_discover": "one line: a batch of 1,500 rpc.discover notifications, again and again",
    "status_notifications": "status notifications in a loop",
    "none_role_batches": "batches of 21k {} from a peer whose role is none",
    "connect_flood": "connects and disconnects as fast as 4 processes can (~45k in 15 s before)",
    "estop_flood": "e-stops with 500-character reasons, as fast as one client can",
    "deep_and_odd": "3,000-deep nesting, NaN / 1e999 / lone-surrogate ids, over and over",
    **DOOR_ATTACKS,
}
GOAL_MS = 20.0
GOAL_RSS_MB = 10.0
# the state the robot must be in after the attack: unchanged, except where the attack is e-stops
EXPECTED_STATE: dict[str, tuple[str, ...]] = {"estop_flood": ("ESTOP",), "escaped_estop": ("ESTOP", "IDLE")}


# ---- the attackers (each in its own process) -----------------------------------------------------
def _connect(path: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    return s


def _drain(s: socket.socket) -> None:
    s.setblocking(False)
    with contextlib.suppress(BlockingIOError, OSError):
        while s.recv(1 << 20):
            pass
    s.setblocking(True)


def _send_loop(path: str, seconds: float, line: bytes) -> int:
    """Write ``line`` as fast as the daemon takes it; read (and drop) whatever comes back."""
    s = _connect(path)
    s.settimeout(1.0)
    sent = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            s.sendall(line)
            sent += 1
        except (TimeoutError, OSError):
            with contextlib.suppress(OSError):
                s.close()
            s = _connect(path)
            s.settimeout(1.0)
        _drain(s)
    s.close()
    return sent


def attack(name: str, path: str, seconds: float) -> dict[str, Any]:
    if name in DOOR_ATTACKS:
        from idrive.bench.abuse_doors import attack as door_attack

        return door_attack(name, path, seconds)
    if name == "batch_discover":
        line = json.dumps([{"jsonrpc": "2.0", "method": "rpc.discover"}] * 1500).encode() + b"\n"
        return {"lines": _send_loop(path, seconds, line)}
    if name == "status_notifications":
        return {"lines": _send_loop(path, seconds, b'{"jsonrpc":"2.0","method":"status"}\n' * 50)}
    if name == "none_role_batches":
        os.setgid(NOBODY)
        os.setuid(NOBODY)
        return {"lines": _send_loop(path, seconds, b"[" + b",".join([b"{}"] * 21000) + b"]\n")}
    if name == "estop_flood":
        reason = "x" * 500
        line = json.dumps({"jsonrpc": "2.0", "method": "estop", "params": {"reason": reason}, "id": 1}).encode()
        return {"lines": _send_loop(path, seconds, line + b"\n")}
    if name == "deep_and_odd":
        lines = (b"[" * 3000 + b"\n" + b'{"jsonrpc":"2.0","method":"status","id":NaN}\n'
                 + b'{"jsonrpc":"2.0","method":"status","id":1e999}\n'
                 + b'{"jsonrpc":"2.0","method":"status","id":"\\ud800"}\n')
        return {"lines": _send_loop(path, seconds, lines)}
    if name == "connect_flood":
        n = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                _connect(path).close()
                n += 1
            except OSError:
                time.sleep(0.0005)
        return {"connects": n}
    raise SystemExit(f"unknown attack {name!r}")


# ---- the second client ---------------------------------------------------------------------------
def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))] if s else float("nan")


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


async def _web_lockout(doors: dict[str, Any]) -> list[str]:
    """Root's own page and live view on fresh connections: each must get its role and its data."""
    from websockets.asyncio.client import connect

    out: list[str] = []
    if not doors:
        return out
    page = f"ws://127.0.0.1:{doors['operator_port']}/rpc"
    try:
        async with connect(page, origin=f"http://127.0.0.1:{doors['operator_port']}", proxy=None,  # type: ignore[arg-type]
                           open_timeout=5.0) as ws:
            hello = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
            role = (hello.get("params") or {}).get("role")
            if role in (None, "none"):
                out.append(f"page: role {role} ({(hello.get('params') or {}).get('why')})")
    except Exception as exc:
        out.append(f"page: {type(exc).__name__}: {exc}"[:200])
    try:
        async with connect(f"ws://127.0.0.1:{doors['live_port']}/", subprotocols=["foxglove.websocket.v1"],  # type: ignore[list-item]
                           proxy=None, open_timeout=5.0) as ws:
            first = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
            if first.get("op") != "serverInfo":
                out.append(f"live view: {str(first)[:120]}")
    except Exception as exc:
        out.append(f"live view: {type(exc).__name__}: {exc}"[:200])
    return out


async def _probe(path: Path, seconds: float, doors: dict[str, Any] | None = None) -> dict[str, Any]:
    """E-stop + reset at 20 Hz on one connection; an e-stop on a fresh connection each second."""
    from idrive.daemon.ctl import Client, CtlError
    from idrive.daemon.ctl import estop as ctl_estop

    client = await Client.connect(path)
    lat: list[float] = []
    failed = 0
    fresh_ok, fresh_failed, fresh_lat = 0, 0, []
    calls_ok, lockouts = 0, 0  # root's own calls on a fresh connection: never "too many clients"
    fresh_errors: list[str] = []
    faults: list[str] = []
    watcher = await Client.connect(path)
    await watcher.call("subscribe", {"topics": ["/fault"], "max_rate_hz": None})
    t_start = (await client.call("control.timing"))["t"]
    end = time.monotonic() + seconds
    next_fresh = time.monotonic() + 0.5
    while time.monotonic() < end:
        t0 = time.perf_counter()
        try:
            await client.call("estop", {"reason": "bench probe"}, timeout=5.0)
            lat.append(time.perf_counter() - t0)
            await client.call("estop.reset", timeout=5.0)
        except CtlError:
            failed += 1
        if time.monotonic() >= next_fresh:
            next_fresh += 1.0
            t1 = time.perf_counter()
            try:  # as `idrive ctl estop` does it: a fresh connection, again until the daemon answers
                await ctl_estop(path, {"reason": "bench fresh"}, timeout=5.0, err=io.StringIO())
                fresh_lat.append(time.perf_counter() - t1)
                fresh_ok += 1
                await client.call("estop.reset", timeout=5.0)
            except CtlError as exc:
                fresh_failed += 1
                fresh_errors.append(str(exc)[:200])
            try:
                c = await Client.connect(path)
                try:
                    await c.call("status", timeout=5.0)
                    calls_ok += 1
                finally:
                    await c.close()
            except CtlError as exc:
                lockouts += 1
                fresh_errors.append(f"status: {str(exc)[:200]}")
            web = await _web_lockout(doors or {})
            lockouts += len(web)
            fresh_errors.extend(web)
        await asyncio.sleep(0.05)
    timing = await client.call("control.timing")
    while not watcher.notifications.empty():
        note = watcher.notifications.get_nowait()
        msg = note.get("params", {}).get("msg", {})
        faults.append(f"{msg.get('cause') or msg.get('device')}: {msg.get('reason')}")
    st = await client.call("status")
    await watcher.close()
    await client.close()
    late = [ms for sec, ms in timing["by_second"] if sec >= int(t_start)]
    ms = [x * 1e3 for x in lat]
    return {
        "estop_p50_ms": round(_pct(ms, 0.5), 2), "estop_p99_ms": round(_pct(ms, 0.99), 2),
        "estop_max_ms": round(max(ms), 2) if ms else None, "estops": len(ms), "estop_failures": failed,
        "fresh_estops": fresh_ok, "fresh_estop_failures": fresh_failed, "fresh_errors": fresh_errors[:3],
        "fresh_calls": calls_ok, "lockouts": lockouts,
        "fresh_estop_p50_ms": round(1e3 * statistics.median(fresh_lat), 2) if fresh_lat else None,
        "fresh_estop_max_ms": round(1e3 * max(fresh_lat), 2) if fresh_lat else None,
        "tick_late_max_ms": round(max(late), 2) if late else None,
        "faults": faults, "state_after": st["state"], "reasons_after": st["reasons"],
        "gc": timing.get("gc"),  # the daemon's collector pauses so far (cumulative over the attacks)
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _write_config(tmp: Path, endpoints: dict[str, Any], doors: dict[str, Any]) -> Path:
    """The LAN set-up the README gives: the page with a token, the live view, a viewer user beside root."""
    lines = ["[daemon]", "log_dir = \"\"", "",  # no recording: the attacks measure the front, not the disk
             "[rpc]", "default_role = \"none\"", f"uid_roles = {{ {VIEWER_UID} = \"viewer\" }}", "",
             "[operator]", "enabled = true", f"port = {doors['operator_port']}", f"token = \"{doors['token']}\"", "",
             "[live]", "enabled = true", f"port = {doors['live_port']}", "",
             *doors.get("fleet_lines", []),
             "[sim]", "seed = 1", "", *device_sections(endpoints)]
    p = tmp / "abuse.toml"
    p.write_text("\n".join(lines), encoding="utf-8")
    return p


UNIT = ROOT / "systemd" / "idrive.service"


def unit_nice(unit: Path = UNIT) -> int:
    """The ``Nice=`` the service unit gives the daemon (0 when it sets none)."""
    for raw in unit.read_text(encoding="utf-8").splitlines():
        key, _, value = raw.strip().partition("=")
        if key == "Nice":
            return int(value)
    return 0


def _niced(nice: int) -> Any:
    """A ``preexec_fn`` that puts the child at ``nice`` (what systemd does for the unit), if allowed."""
    def apply() -> None:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    return apply


def _nice_of(pid: int) -> int:
    try:
        return os.getpriority(os.PRIO_PROCESS, pid)
    except OSError:
        return 0


def run_abuse(seconds: float = 10.0, attacks: list[str] | None = None,
              out: Any = None) -> dict[str, Any]:
    say = out or (lambda s: print(s, file=sys.stderr))
    names = attacks or list(ATTACKS)
    results: dict[str, Any] = {"seconds_per_attack": seconds, "set_up": (
        "idrive run (own process) on the Roboteq, VN-100, Trimble and LA25 drivers against their protocol "
        "simulators in a third process (python -m idrive.bench.serve; the LA25s behind a simulated SLCAN adapter, "
        "the driver on interface lawicel)")}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory(prefix="idrive-abuse-") as tmp_s:
        tmp = Path(tmp_s)
        os.chmod(tmp, 0o711)  # the "none" attacker (uid nobody) may reach the socket inside
        # the daemon at the unit's priority, as systemd starts it; the simulators stand in for hardware,
        # which no local client can starve, so they get the same; the attackers run at the caller's
        nice = unit_nice()
        own_nice = _nice_of(0)
        serve = subprocess.Popen([sys.executable, "-m", "idrive.bench.serve", "--devices", ALL_DEVICES],
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=ROOT,
                                 preexec_fn=_niced(nice))
        daemon: subprocess.Popen[bytes] | None = None
        broker: Any = None
        stack = contextlib.ExitStack()  # the daemon's log file
        try:
            assert serve.stdout is not None
            endpoints = json.loads(serve.stdout.readline())
            doors: dict[str, Any] = {"operator_port": _free_port(), "live_port": _free_port(),
                                     "token": os.urandom(12).hex()}
            broker = _start_broker(tmp, doors) if any(n.startswith("mqtt_") for n in names) else None
            env["IDRIVE_ABUSE_TARGETS"] = json.dumps(doors)
            cfg = _write_config(tmp, endpoints, doors)
            sock = tmp / "idrive.sock"
            log = stack.enter_context(open(tmp / "daemon.log", "wb"))  # noqa: SIM115 — the stack closes it
            daemon = subprocess.Popen([sys.executable, "-m", "idrive.cli", "run", "--config", str(cfg),
                                       "--socket", str(sock)], stdout=log, stderr=subprocess.STDOUT, env=env,
                                      cwd=ROOT, preexec_fn=_niced(nice))
            try:
                asyncio.run(_wait_ready(sock, daemon))
            except RuntimeError as exc:  # say why: the daemon's own last words
                tail = (tmp / "daemon.log").read_text(errors="replace").strip().splitlines()[-5:]
                raise RuntimeError(f"{exc}; its log ends: " + " | ".join(tail)) from None
            results["daemon_nice"] = _nice_of(daemon.pid)
            results["unit_nice"] = nice
            # the second client (this process) at the daemon's priority too, as an operator panel or an
            # e-stop bridge on the tablet would be: what is measured is what the daemon adds, not how
            # long a default-priority process waits for its share of two cores beside four busy ones
            _niced(nice)()
            results["probe_nice"] = _nice_of(0)
            if results["daemon_nice"] != nice:
                say(f"note: the daemon runs at nice {results['daemon_nice']}, not the unit's {nice} "
                    "(lowering a nice value needs root): a flood of same-priority processes shares its CPU")
            os.chown(sock, -1, NOBODY)  # group nobody may connect (0660): the role-"none" peer
            for name in names:
                rss0 = _rss_mb(daemon.pid)
                attacker = subprocess.Popen([sys.executable, "-m", "idrive.bench.abuse", "attack", name, str(sock),
                                             str(seconds)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                            env=env, cwd=ROOT, preexec_fn=_niced(own_nice))
                helpers = [subprocess.Popen([sys.executable, "-m", "idrive.bench.abuse", "attack", name, str(sock),
                                             str(seconds)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                            env=env, cwd=ROOT, preexec_fn=_niced(own_nice))
                           for _ in range(3 if name == "connect_flood" else 0)]
                time.sleep(0.3)
                probe = asyncio.run(_probe(sock, max(1.0, seconds - 0.6), doors))
                a_out, a_err = attacker.communicate(timeout=seconds + 30)
                for h in helpers:
                    h.wait(timeout=seconds + 30)
                alive = daemon.poll() is None
                got = _last_json(a_out)
                r = {"attack": ATTACKS[name], **probe, "attacker": got or a_err.decode()[-300:],
                     "accepted": got.get("accepted", 0) if isinstance(got, dict) else None,
                     "load_1min": round(os.getloadavg()[0], 2),
                     "rss_before_mb": round(rss0, 1), "rss_after_mb": round(_rss_mb(daemon.pid), 1) if alive else None,
                     "daemon_alive": alive}
                r["rss_growth_mb"] = round(r["rss_after_mb"] - rss0, 1) if alive else None
                late = probe["tick_late_max_ms"] or 0.0
                r["ok"] = bool(alive and probe["estop_p99_ms"] <= GOAL_MS and late <= GOAL_MS
                               and not probe["faults"] and probe["state_after"] in EXPECTED_STATE.get(name, ("IDLE",))
                               and not probe["fresh_estop_failures"] and not probe["lockouts"]
                               and r["accepted"] == 0 and r["rss_growth_mb"] <= GOAL_RSS_MB)
                results[name] = r
                say(_line(name, r))
                for f in probe["faults"][:3]:
                    say(f"    fault: {f}")
                if not alive:
                    break
        finally:
            _niced(own_nice)()  # lowering it again is allowed only to root: a no-op otherwise
            if broker is not None:
                broker.stop()
            for p in (daemon, serve):
                if p is not None and p.poll() is None:
                    p.terminate()
                    try:
                        p.wait(10)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
            if serve.stdout is not None:
                serve.stdout.close()
            stack.close()
    results["all_ok"] = all(results[n]["ok"] for n in names if n in results)
    return results


def _last_json(raw: bytes) -> Any:
    with contextlib.suppress(ValueError, IndexError):
        return json.loads(raw.decode().strip().splitlines()[-1])
    return None


async def _wait_ready(sock: Path, daemon: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
    from idrive.daemon.ctl import Client, CtlError

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if daemon.poll() is not None:
            raise RuntimeError(f"idrive run exited with {daemon.returncode}")
        if sock.exists():
            with contextlib.suppress(CtlError, OSError):
                c = await Client.connect(sock)
                try:
                    if (await c.call("status"))["ready"]:
                        return
                finally:
                    await c.close()
        await asyncio.sleep(0.2)
    raise RuntimeError("idrive run did not become ready")


def _start_broker(tmp: Path, doors: dict[str, Any]) -> Any:
    from idrive.bench.abuse_mqtt import start_broker

    return start_broker(tmp, doors)


def _line(name: str, r: dict[str, Any]) -> str:
    return (f"{name:<22} load {r['load_1min']:5.2f}  accepted {r['accepted']}  "
            f"estop p50 {r['estop_p50_ms']:6.2f} ms p99 {r['estop_p99_ms']:6.2f} ms "
            f"(fresh: {r['fresh_estops']} ok, {r['fresh_estop_failures']} failed; lock-outs {r['lockouts']})  "
            f"tick late max "
            f"{r['tick_late_max_ms']} ms  faults {len(r['faults'])}  after {r['state_after']}  "
            f"RSS {r['rss_before_mb']} -> {r['rss_after_mb']} MB  alive {r['daemon_alive']}  "
            f"{'ok' if r['ok'] else 'MISSED'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m idrive.bench.abuse")
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("attack")
    a.add_argument("name", choices=sorted(ATTACKS))
    a.add_argument("socket")
    a.add_argument("seconds", type=float)
    args = p.parse_args(argv)
    print(json.dumps(attack(args.name, args.socket, args.seconds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
