"""A real Mosquitto on a free loopback port and simulated daemons (``idrive.fleet.simrobot``) driven by
hand over MQTT, for the fleet's tests; ``close`` ends every process and the broker."""

from __future__ import annotations

import asyncio
import json
import ssl
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import aiomqtt

from idrive.config import DEFAULT_CONFIG
from idrive.fleet.broker import COORDINATOR_USER, Broker
from idrive.fleet.plan import FieldPlan
from idrive.fleet.simulate import robot_config, stop_processes
from idrive.wire.fleet import NODELAY, Topics, dumps


class Robots:
    """Broker and simulated daemons for one test. Daemons are named (the name is the robot id unless
    ``spawn`` is given another), each with its own socket, config and log."""

    def __init__(self, tmp: Path, fleet: dict[str, dict[str, Any]], speed: float, **broker_kw: Any) -> None:
        self.tmp = tmp
        (tmp / "broker").mkdir()
        self.broker = Broker([*fleet, "intruder"], workdir=tmp / "broker", **broker_kw)
        self.plan = FieldPlan("hand", (0.0, 0.0), 90.0, 0.75, max(1, len(fleet)), 20.0)
        self.fleet = fleet
        self.speed = speed
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.sockets: dict[str, Path] = {}
        self.logs: dict[str, Path] = {}
        self.topics = Topics(self.broker.prefix)
        self.client_tls: ssl.SSLContext | None = None  # what the test's own clients show a TLS broker

    def start(self, spawn: bool = True) -> Robots:
        self.broker.start()
        if spawn:
            for i, (rid, over) in enumerate(self.fleet.items()):
                self.spawn(rid, rid, i, over)
        return self

    def spawn(self, name: str, rid: str, row: int, over: dict[str, Any]) -> None:
        work = self.tmp / name if name != rid else self.tmp
        work.mkdir(exist_ok=True)
        base = tomllib.loads(Path(DEFAULT_CONFIG).read_text())
        cfg = robot_config(base, self.plan, rid, row, self.broker, work, seed=row + 1, fleet=over)
        self.sockets[name] = work / f"{rid}.sock"
        self.logs[name] = work / f"{rid}.log"
        with open(self.logs[name], "wb") as out:
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "idrive.fleet.simrobot", "--config", str(cfg), "--speed", str(self.speed)],
                stdout=out, stderr=subprocess.STDOUT)

    def close(self) -> None:
        stop_processes(self.procs.values())
        self.broker.close()

    def client(self, user: str | None = COORDINATOR_USER, password: str | None = None,
               identifier: str | None = None) -> aiomqtt.Client:
        pw = password if password is not None else self.broker.passwords.get(user or "", None)
        return aiomqtt.Client("127.0.0.1", self.broker.port, username=user, password=pw, timeout=10,
                              identifier=identifier, protocol=aiomqtt.ProtocolVersion.V5, socket_options=NODELAY,
                              tls_context=self.client_tls)

    async def rpc(self, name: str, method: str = "status") -> Any:
        r, w = await asyncio.open_unix_connection(str(self.sockets.get(name, self.tmp / f"{name}.sock")))
        try:
            w.write(json.dumps({"jsonrpc": "2.0", "id": 1, "method": method}).encode() + b"\n")
            await w.drain()
            return json.loads(await asyncio.wait_for(r.readline(), 20))["result"]
        finally:
            w.close()

    async def states(self, client: aiomqtt.Client, until: Any, timeout: float) -> dict[str, dict[str, Any]]:
        """Robots' retained states as they come, until ``until(states)`` holds."""
        seen: dict[str, dict[str, Any]] = {}
        async with asyncio.timeout(timeout):
            async for msg in client.messages:
                who = self.topics.robot_of(msg.topic.value)
                if who and who[1] == "state":
                    seen[who[0]] = json.loads(msg.payload)
                    if until(seen):
                        return seen
        raise AssertionError("unreachable")

    async def ping(self, client: aiomqtt.Client, rid: str, tag: str, timeout: float = 30) -> dict[str, Any]:
        """A ``status`` command and its reply: whatever the robot read before it has been handled (one reader,
        in order). ``client`` must be subscribed to the robot's replies."""
        await client.publish(self.topics.cmd(rid), dumps({"jsonrpc": "2.0", "id": tag, "method": "status"}), qos=1)
        async with asyncio.timeout(timeout):
            async for msg in client.messages:
                if msg.topic.value == self.topics.reply(rid):
                    reply = json.loads(msg.payload)
                    if reply.get("id") == tag:
                        return dict(reply)
        raise AssertionError("unreachable")


def all_of(seen: dict[str, dict[str, Any]], ids: list[str], pred: Any) -> bool:
    return all(rid in seen and pred(seen[rid]) for rid in ids)
