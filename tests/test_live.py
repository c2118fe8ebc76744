"""The Foxglove live view: ``[live]`` serves foxglove.websocket.v1 from the daemon's front.

In-process on virtual time: a plain ``websockets`` client on the test's loop, as Foxglove Studio
would connect, checks the handshake, the channels, the binary frames and every payload against the
schema its channel advertised; then bad input, which gets a status error and changes nothing.
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import struct
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from websockets.asyncio.client import ClientConnection, connect

from idrive.daemon.ctl import Client
from idrive.daemon.service import Daemon
from idrive.errors import InputError
from tests.daemon_helpers import run_in_process, sim_cfg

SUBPROTOCOL = "foxglove.websocket.v1"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def live_cfg(**extra: Any) -> Any:
    return sim_cfg(**{"live.enabled": True, "live.port": free_port(), **extra})


async def open_view(d: Daemon) -> tuple[ClientConnection, dict[str, Any], dict[str, dict[str, Any]]]:
    assert d.live is not None
    await d.live.listening.wait()
    ws = await connect(f"ws://127.0.0.1:{d.live.bound_port}", subprotocols=[SUBPROTOCOL])  # type: ignore[list-item]
    info = json.loads(await ws.recv())
    adv = json.loads(await ws.recv())
    return ws, info, {c["topic"]: c for c in adv["channels"]}


async def recv_json(ws: ClientConnection) -> dict[str, Any]:
    """The next text frame (data frames in between are skipped)."""
    async with asyncio.timeout(5.0):
        while True:
            frame = await ws.recv()
            if isinstance(frame, str):
                return dict(json.loads(frame))


def test_a_viewer_gets_pose_and_status_frames_that_match_the_advertised_schemas(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        ws, info, chans = await open_view(d)
        try:
            assert ws.subprotocol == SUBPROTOCOL
            subs = {1: chans["/pose"], 2: chans["/status"], 3: chans["/tf"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sid, "channelId": ch["id"]} for sid, ch in subs.items()]}))
            got: dict[int, list[tuple[int, Any]]] = {1: [], 2: [], 3: []}
            async with asyncio.timeout(5.0):
                while len(got[1]) < 3 or len(got[2]) < 2 or not got[3]:
                    frame = await ws.recv()
                    assert isinstance(frame, bytes), frame
                    op, sid, t_ns = struct.unpack_from("<BIQ", frame)
                    assert op == 0x01
                    got[sid].append((t_ns, json.loads(frame[13:])))
            # unsubscribed: /status and /tf stop, /pose goes on. A bad op after it marks the place: the
            # server reads in order, so only frames already built before its reply may still be 2 or 3
            await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [2, 3]}))
            await ws.send(json.dumps({"op": "marker"}))
            await recv_json(ws)
            after: list[int] = []
            async with asyncio.timeout(5.0):
                while len(after) < 12:
                    frame = await ws.recv()
                    assert isinstance(frame, bytes)
                    after.append(struct.unpack_from("<I", frame, 1)[0])
            assert d.live is not None
            c = await Client.connect(tmp_path / "d.sock")
            rpc_status = await c.call("status")
            await c.close()
            return {"info": info, "chans": chans, "subs": subs, "got": got, "after": after,
                    "stats": d.live.summary(), "rpc_live": rpc_status["live"]}
        finally:
            await ws.close()

    out = run_in_process(live_cfg(), tmp_path / "d.sock", scenario)
    info, chans = out["info"], out["chans"]
    assert info["op"] == "serverInfo" and info["name"] == "idrive" and info["capabilities"] == []
    assert {"/pose", "/tf", "/log", "/status"} <= set(chans)
    assert chans["/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert chans["/tf"]["schemaName"] == "foxglove.FrameTransform"
    assert chans["/log"]["schemaName"] == "foxglove.Log"
    for ch in chans.values():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        jsonschema.Draft202012Validator.check_schema(json.loads(ch["schema"]))
    for sid, ch in out["subs"].items():
        validator = jsonschema.Draft202012Validator(json.loads(ch["schema"]))
        for t_ns, payload in out["got"][sid]:
            validator.validate(payload)
            assert t_ns > 1_500_000_000 * 10**9  # Unix time in ns
    pose = out["got"][1][-1][1]
    assert pose["frame_id"] == "world" and set(pose["pose"]) == {"position", "orientation"}
    status = out["got"][2][-1][1]
    assert status["state"] == "IDLE"
    assert set(out["after"][-8:]) == {1}
    assert out["stats"]["sent"] >= 6 and out["stats"]["bad_input"] == 1
    assert out["rpc_live"]["clients"] == 1 and out["rpc_live"]["sent"] >= out["stats"]["sent"] - 50


@pytest.mark.parametrize(("frame", "says"), [
    ("{not json", "malformed JSON"),
    ('{"op": "advertise"}', "unsupported op"),
    ('[1, 2]', "JSON object"),
    ('{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}', "no channel 999"),
    ('{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 1}]}', "unsigned 32-bit"),
    ('{"op": "subscribe", "subscriptions": 5}', "must be a list"),
    ('{"op": "unsubscribe", "subscriptionIds": [77]}', "no subscription 77"),
    (b"\x01\x00\x00\x00\x00binary", "binary"),
])
def test_bad_input_gets_a_status_error_and_the_daemon_lives(tmp_path: Path, frame: str | bytes, says: str,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        ws, _info, chans = await open_view(d)
        try:
            await ws.send(frame)
            reply = await recv_json(ws)
            # the connection still serves: a good subscribe after the bad frame gets data
            sub = {"id": 9, "channelId": chans["/status"]["id"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            async with asyncio.timeout(5.0):
                data = await ws.recv()
                while not isinstance(data, bytes):
                    data = await ws.recv()
            assert d.sup is not None and d.live is not None
            return {"reply": reply, "sid": struct.unpack_from("<I", data, 1)[0], "state": d.sup.state.value,
                    "bad": d.live.stats["bad_input"]}
        finally:
            await ws.close()

    out = run_in_process(live_cfg(), tmp_path / "d.sock", scenario)
    assert out["reply"]["op"] == "status" and out["reply"]["level"] == 2
    assert says in out["reply"]["message"]
    assert out["sid"] == 9 and out["state"] == "IDLE" and out["bad"] == 1
    assert not [r for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR]  # no traceback logged


def test_as_on_the_tablet_frames_cross_from_the_control_thread(tmp_path: Path) -> None:
    """The control loop on its own thread, real time: the bus subscription is taken and closed through
    the port, and the frames reach the front's loop."""

    async def main() -> dict[str, Any]:
        d = Daemon(live_cfg(), tmp_path / "d.sock", env={}, threaded=True)
        task = asyncio.get_running_loop().create_task(d.main())
        try:
            await asyncio.wait_for(d.wait_ready(), 30)
            ws, _info, chans = await open_view(d)
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": chans["/pose"]["id"]}, {"id": 2, "channelId": chans["/status"]["id"]}]}))
            seen: dict[int, Any] = {}
            async with asyncio.timeout(8.0):
                while len(seen) < 2:
                    frame = await ws.recv()
                    assert isinstance(frame, bytes)
                    seen[struct.unpack_from("<I", frame, 1)[0]] = json.loads(frame[13:])
            await ws.close()
            assert d.live is not None
            while d.live.clients:  # the server's side of the close
                await asyncio.sleep(0.01)
            return {"seen": seen, "chans": chans, "threaded": d.port.threaded}
        finally:
            d.request_stop("test over")
            assert await task == 0

    out = asyncio.run(main())
    assert out["threaded"] is True
    jsonschema.validate(out["seen"][1], json.loads(out["chans"]["/pose"]["schema"]))
    jsonschema.validate(out["seen"][2], json.loads(out["chans"]["/status"]["schema"]))


def test_clients_over_the_limit_are_told_and_closed(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        first, _i, _c = await open_view(d)
        try:
            assert d.live is not None
            second = await connect(f"ws://127.0.0.1:{d.live.bound_port}", subprotocols=[SUBPROTOCOL])  # type: ignore[list-item]
            reply = json.loads(await second.recv())
            await second.wait_closed()
            return {"reply": reply, "code": second.close_code, "refused": d.live.stats["refused_clients"]}
        finally:
            await first.close()

    out = run_in_process(live_cfg(**{"live.max_clients": 1}), tmp_path / "d.sock", scenario)
    assert out["reply"]["level"] == 2 and "live.max_clients = 1" in out["reply"]["message"]
    assert out["code"] == 1013 and out["refused"] == 1


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "robot.local", "::"])
def test_a_host_off_loopback_is_refused_unless_allowed(host: str) -> None:
    with pytest.raises(InputError) as err:
        sim_cfg(**{"live.host": host})
    assert any(e.startswith("live.host: ") and "loopback" in e and "allow_remote" in e for e in err.value.errors)
    lan = {"live.host": host, "live.allow_remote": True, "live.server_names": ["robot.farm"]}
    assert sim_cfg(**lan).live.host == host


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_loopback_hosts_are_accepted(host: str) -> None:
    assert sim_cfg(**{"live.host": host}).live.host == host


@pytest.mark.parametrize(("key", "value"), [("live.port", 0), ("live.port", 70000), ("live.max_rate_hz", 0.0),
                                            ("live.max_rate_hz", float("inf")), ("live.max_clients", 0)])
def test_live_numbers_are_ranged(key: str, value: Any) -> None:
    with pytest.raises(InputError) as err:
        sim_cfg(**{key: value})
    assert any(e.startswith(f"{key}: ") for e in err.value.errors)


def test_the_live_view_is_off_by_default(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> bool:
        return d.live is None

    assert run_in_process(sim_cfg(), tmp_path / "d.sock", scenario) is True


def test_with_a_geo_origin_the_map_channels_are_live_and_the_rows_latched(tmp_path: Path) -> None:
    origin = {"lat": 48.137, "lon": 11.575, "alt": 520.0, "heading_deg": 20.0}
    field = {"origin": [0.0, 0.0], "heading_deg": 90.0, "row_spacing_m": 0.75}

    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(tmp_path / "d.sock")
        try:
            await c.call("mission.start", {"name": "rows", "field": field,
                                           "steps": [{"maneuver": "field", "rows": 3, "length_m": 10.0}]})
            await asyncio.sleep(1.0)
            ws, _info, chans = await open_view(d)  # connected after the mission began: the rows are latched
            try:
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": 1, "channelId": chans["/field/rows"]["id"]},
                    {"id": 2, "channelId": chans["/position/location"]["id"]}]}))
                got: dict[int, list[Any]] = {1: [], 2: []}
                async with asyncio.timeout(8.0):
                    while not got[1] or len(got[2]) < 2:
                        frame = await ws.recv()
                        assert isinstance(frame, bytes)
                        got[struct.unpack_from("<I", frame, 1)[0]].append(json.loads(frame[13:]))
            finally:
                await ws.close()
            await c.call("mission.abort")
            return {"chans": chans, "got": got}
        finally:
            await c.close()

    out = run_in_process(live_cfg(**{"field.geo_origin": origin}), tmp_path / "d.sock", scenario)
    chans, got = out["chans"], out["got"]
    assert chans["/position/location"]["schemaName"] == "foxglove.LocationFix"
    assert chans["/field/rows"]["schemaName"] == "foxglove.GeoJSON"
    upstream = Path(__file__).parent / "data" / "foxglove"
    jsonschema.validate(got[1][0], json.loads((upstream / "GeoJSON.json").read_text()))
    assert len(json.loads(got[1][0]["geojson"])["features"]) == 3
    for loc in got[2]:
        jsonschema.validate(loc, json.loads((upstream / "LocationFix.json").read_text()))
        assert loc["latitude"] == pytest.approx(48.137, abs=1e-3)
        assert loc["longitude"] == pytest.approx(11.575, abs=1e-3)


def test_without_a_geo_origin_no_map_channel_is_offered(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> set[str]:
        ws, _info, chans = await open_view(d)
        await ws.close()
        return set(chans)

    topics = run_in_process(live_cfg(), tmp_path / "d.sock", scenario)
    assert "/pose" in topics and not {"/position/location", "/field/rows"} & topics
