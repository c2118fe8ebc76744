"""The fleet's door in ``idrive bench abuse``: a farm broker (Mosquitto, persistence on, as Debian ships it)
with the robot on it, and broker users who try what they have no right to.

The robot is ``r1``; the broker has the coordinator's, a viewer's and the robot's own logins. Each attack
counts in ``accepted`` what the robot or the broker let through: a kick of the robot by another user's
client id, a retained command run, a message over the codec's bound delivered, a second daemon with the
robot's id not named. The duplicate comes last: a robot that found its id in use takes no job until it
restarts, which is the point.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from pathlib import Path
from typing import Any

import aiomqtt

from idrive.wire.fleet import Topics

ROBOT = "r1"
PREFIX = "idrive/fleet"


def start_broker(tmp: Path, doors: dict[str, Any]) -> Any:
    """Mosquitto for the robot, with the daemon's ``[fleet]`` lines and the attackers' logins in ``doors``."""
    from idrive.fleet.broker import COORDINATOR_USER, VIEWER_USER, Broker

    broker = Broker([ROBOT], prefix=PREFIX, workdir=tmp / "broker", persistence=True)
    (tmp / "broker").mkdir()
    broker.start()
    doors["fleet_lines"] = ["[fleet]", f'broker = "{broker.url}"', f'robot_id = "{ROBOT}"', f'username = "{ROBOT}"',
                            f'password_file = "{broker.password_file(ROBOT)}"', f'topic_prefix = "{PREFIX}"', ""]
    doors["mqtt"] = {"port": broker.port, "users": {u: broker.passwords[u] for u in
                                                    (COORDINATOR_USER, VIEWER_USER, ROBOT)}}
    return broker


def _client(m: dict[str, Any], user: str, client_id: str | None = None) -> aiomqtt.Client:
    return aiomqtt.Client("127.0.0.1", m["port"], username=user, password=m["users"][user],
                          identifier=client_id or user, protocol=aiomqtt.ProtocolVersion.V5, timeout=5)


class Watch:
    """The coordinator's view of the robot while an attack runs: its state messages and its replies."""

    def __init__(self) -> None:
        self.offline = 0
        self.online_seen = 0
        self.replies: list[dict[str, Any]] = []
        self.started = time.monotonic()

    async def run(self, client: aiomqtt.Client) -> None:
        topics = Topics(PREFIX)
        await client.subscribe(topics.state(ROBOT))
        await client.subscribe(topics.reply(ROBOT))
        async for msg in client.messages:
            if msg.retain:
                continue  # what the broker kept from before the attack
            with contextlib.suppress(ValueError):
                data = json.loads(bytes(msg.payload)) if msg.payload else {}
                if str(msg.topic).endswith("/state"):
                    if data.get("online") is False:
                        self.offline += 1
                    else:
                        self.online_seen += 1
                elif isinstance(data, dict):
                    self.replies.append(data)


async def _watched(m: dict[str, Any], attack: Any) -> dict[str, Any]:
    watch = Watch()
    async with _client(m, "coordinator") as coord:
        task = asyncio.create_task(watch.run(coord))
        await asyncio.sleep(0.3)
        try:
            result: dict[str, Any] = await attack(coord, watch)
        finally:
            await asyncio.sleep(1.0)  # the robot's last answers
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await task
    return result


async def clientid_takeover(m: dict[str, Any], seconds: float) -> dict[str, Any]:
    async def go(_coord: aiomqtt.Client, watch: Watch) -> dict[str, Any]:
        tries = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for cid in (ROBOT, f"idrive-{ROBOT}"):
                tries += 1
                with contextlib.suppress(aiomqtt.MqttError):
                    async with _client(m, "viewer", cid):
                        await asyncio.sleep(0.3)
        await asyncio.sleep(1.0)
        return {"tries": tries, "accepted": watch.offline, "robot_kicked": watch.offline}
    return await _watched(m, go)


async def retained_replay(m: dict[str, Any], seconds: float) -> dict[str, Any]:
    topics = Topics(PREFIX)

    async def go(coord: aiomqtt.Client, watch: Watch) -> dict[str, Any]:
        start = {"jsonrpc": "2.0", "id": "replay-start", "method": "mission.start",
                 "params": {"steps": [{"maneuver": "straight", "cycles": 1}]}}
        await coord.publish(topics.cmd(ROBOT), json.dumps(start), qos=1, retain=True)
        await coord.publish(topics.cmd(ROBOT), json.dumps({"jsonrpc": "2.0", "id": "replay-abort",
                                                           "method": "mission.abort"}), qos=1)
        await asyncio.sleep(0.5)
        # the robot cut off once, by its own login (a stolen password, a second box): it reconnects and
        # its subscription is sent the retained command again
        with contextlib.suppress(aiomqtt.MqttError):
            async with _client(m, ROBOT):
                await asyncio.sleep(0.3)
        end = time.monotonic() + max(2.0, seconds - 1.0)
        while time.monotonic() < end and not watch.online_seen:
            await asyncio.sleep(0.1)
        await asyncio.sleep(1.5)
        await coord.publish(topics.cmd(ROBOT), b"", qos=1, retain=True)  # leave the broker as found
        ran = [r for r in watch.replies if r.get("id") == "replay-start"]
        return {"tries": 1, "accepted": len(ran), "robot_back": bool(watch.online_seen),
                "details": [str(r)[:160] for r in ran[:2]]}
    return await _watched(m, go)


async def big_message(m: dict[str, Any], seconds: float) -> dict[str, Any]:
    topics = Topics(PREFIX)

    async def go(coord: aiomqtt.Client, watch: Watch) -> dict[str, Any]:
        blob = json.dumps({"jsonrpc": "2.0", "id": "big", "method": "status", "params": {"x": "y" * (20 << 20)}})
        tries = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end and tries < 3:
            tries += 1
            with contextlib.suppress(aiomqtt.MqttError):
                await coord.publish(topics.cmd(ROBOT), blob, qos=0)
            await asyncio.sleep(1.0)
        delivered = [r for r in watch.replies if r.get("id") == "big"]
        return {"tries": tries, "bytes": len(blob), "accepted": len(delivered)}
    try:
        return await _watched(m, go)
    except aiomqtt.MqttError as exc:  # the broker cut the sender off: the message went nowhere
        return {"tries": 1, "accepted": 0, "sender_cut_off": str(exc)[:120]}


async def duplicate_id(m: dict[str, Any], path: str, seconds: float) -> dict[str, Any]:
    """A second daemon with the robot's id and login: it says so in its state, as a daemon does."""
    from idrive.daemon.ctl import Client

    topics = Topics(PREFIX)
    other = "bench-host:4242:dup"
    with contextlib.suppress(aiomqtt.MqttError):
        async with _client(m, ROBOT) as twin:
            await twin.publish(topics.state(ROBOT), json.dumps({"robot": ROBOT, "online": True, "instance": other}),
                               qos=1, retain=True)
            await asyncio.sleep(min(2.0, seconds / 2))
    end = time.monotonic() + max(3.0, seconds / 2)
    named: Any = None
    while time.monotonic() < end and not named:
        await asyncio.sleep(0.5)
        c = await Client.connect(Path(path))
        try:
            st = await c.call("status")
        finally:
            await c.close()
        named = (st.get("fleet") or {}).get("duplicate")
    return {"tries": 1, "accepted": 0 if named else 1, "named": str(named)[:200] if named else None}


def attack(name: str, t: dict[str, Any], path: str, seconds: float) -> dict[str, Any]:
    m = t.get("mqtt")
    if not m:
        raise SystemExit("no broker: the bench starts one only for the mqtt attacks")
    if name == "mqtt_clientid_takeover":
        return asyncio.run(clientid_takeover(m, seconds))
    if name == "mqtt_retained_replay":
        return asyncio.run(retained_replay(m, seconds))
    if name == "mqtt_big_message":
        return asyncio.run(big_message(m, seconds))
    if name == "mqtt_duplicate_id":
        return asyncio.run(duplicate_id(m, path, seconds))
    raise SystemExit(f"unknown attack {name!r}")
