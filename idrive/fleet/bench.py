"""``idrive fleet bench``: how long the fleet e-stop takes from its publish to every robot's slide stop.

N daemons (``idrive run`` on real time, each in its own process, the control loop on its own thread
as on the tablet) joined to a Mosquitto on loopback. Each try publishes one e-stop on ``P/estop``
(QoS 1) and takes ``CLOCK_MONOTONIC`` just before; each robot acknowledges with the monotonic time
read on its control loop right after the supervisor gave the slide its stop command (one machine:
the clocks are one). Between tries every robot is reset through its command topic. The baseline is
an MQTT round trip through the same broker (publish, receive our own message), measured in the same
run; on a loaded machine the tails are noisy, which is why the ratio is printed too.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import aiomqtt

from idrive.config import DEFAULT_CONFIG
from idrive.fleet.broker import COORDINATOR_USER, Broker
from idrive.fleet.plan import FieldPlan
from idrive.fleet.simulate import robot_config, stop_processes
from idrive.wire.fleet import NODELAY, Topics, dumps


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return round(s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))], 2)


async def wait_online(client: aiomqtt.Client, topics: Topics, robots: list[str], timeout: float) -> None:
    seen: set[str] = set()
    async with asyncio.timeout(timeout):
        async for msg in client.messages:
            who = topics.robot_of(msg.topic.value)
            if who and who[1] == "state":
                st = json.loads(msg.payload)
                if st.get("online") and st.get("state") == "IDLE":
                    seen.add(who[0])
                if seen >= set(robots):
                    return


async def bench_estop(robots: int = 3, tries: int = 50) -> dict[str, Any]:
    ids = [f"r{i + 1}" for i in range(robots)]
    plan = FieldPlan("bench", (0.0, 0.0), 90.0, 0.75, robots, 5.0)
    with tempfile.TemporaryDirectory(prefix="idrive-fleet-bench-") as tmp:
        work = Path(tmp)
        (work / "broker").mkdir()
        broker = Broker(ids, workdir=work / "broker")
        procs: list[subprocess.Popen[bytes]] = []
        try:
            broker.start()
            base = tomllib.loads(Path(DEFAULT_CONFIG).read_text())
            for i, rid in enumerate(ids):
                cfg = robot_config(base, plan, rid, i, broker, work, seed=i + 1)
                with open(work / f"{rid}.log", "wb") as out:
                    procs.append(subprocess.Popen([sys.executable, "-m", "idrive", "run", "--config", str(cfg)],
                                                  stdout=out, stderr=subprocess.STDOUT, env={**os.environ}))
            return await _measure(broker, ids, tries)
        finally:
            stop_processes(procs)
            broker.close()


async def _measure(broker: Broker, ids: list[str], tries: int) -> dict[str, Any]:
    topics = Topics(broker.prefix)
    async with aiomqtt.Client("127.0.0.1", broker.port, username=COORDINATOR_USER,
                              password=broker.passwords[COORDINATOR_USER], identifier="idrive-bench",
                              protocol=aiomqtt.ProtocolVersion.V5, socket_options=NODELAY, timeout=30) as client:
        await client.subscribe(topics.all_robots("state"), qos=1)
        await client.subscribe(topics.all_robots("event"), qos=1)
        await client.subscribe(topics.all_robots("reply"), qos=1)
        await client.subscribe(f"{broker.prefix}/bench/echo", qos=1)
        await wait_online(client, topics, ids, 60)
        worst: list[float] = []
        every: list[float] = []
        rtt: list[float] = []
        for seq in range(1, tries + 1):
            t0 = time.monotonic()
            await client.publish(topics.estop, dumps({"reason": f"bench {seq}", "seq": seq}), qos=1)
            acks: dict[str, float] = {}
            async with asyncio.timeout(10):
                async for msg in client.messages:
                    who = topics.robot_of(msg.topic.value)
                    if who and who[1] == "event":
                        ev = json.loads(msg.payload)
                        if ev.get("kind") == "estop_ack" and ev.get("seq") == seq:
                            acks[who[0]] = 1e3 * (ev["mono"] - t0)
                    if len(acks) == len(ids):
                        break
            every += acks.values()
            worst.append(max(acks.values()))
            # reset every robot, each answering before the next try
            for rid in ids:
                await client.publish(topics.cmd(rid), dumps({"jsonrpc": "2.0", "id": f"reset{seq}",
                                                             "method": "estop.reset", "params": {}}), qos=1)
            replies = 0
            async with asyncio.timeout(10):
                async for msg in client.messages:
                    who = topics.robot_of(msg.topic.value)
                    if who and who[1] == "reply" and json.loads(msg.payload).get("id") == f"reset{seq}":
                        replies += 1
                        if replies == len(ids):
                            break
            e0 = time.monotonic()
            await client.publish(f"{broker.prefix}/bench/echo", b"{}", qos=1)
            async with asyncio.timeout(10):
                async for msg in client.messages:
                    if msg.topic.value.endswith("/bench/echo"):
                        rtt.append(1e3 * (time.monotonic() - e0))
                        break
            await asyncio.sleep(0.05)
        with contextlib.suppress(Exception):
            await client.publish(f"{broker.prefix}/bench/echo", b"{}", qos=0)
    p50, p99 = _pct(worst, 0.5), _pct(worst, 0.99)
    return {"robots": len(ids), "tries": tries, "p50_ms": p50, "p99_ms": p99, "max_ms": round(max(worst), 2),
            "all_p50_ms": _pct(every, 0.5), "all_p99_ms": _pct(every, 0.99), "rtt_p50_ms": _pct(rtt, 0.5),
            "rtt_p99_ms": _pct(rtt, 0.99), "ratio_p50": round(p50 / max(_pct(rtt, 0.5), 1e-3), 2),
            "goal_ms": 250, "within_goal": max(worst) <= 250}
