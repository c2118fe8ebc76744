"""The operator page's bridge: JSON-RPC over a WebSocket, with the socket's roles and leases.

In-process on virtual time, a plain ``websockets`` client on the test's loop stands in for the
browser. The peer's role comes from the kernel's socket table on loopback (``idrive.daemon.webpeer``)
and from ``operator.token`` otherwise; a peer off loopback is simulated by telling the server its
peer is not loopback (tests bind to loopback only).
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import InvalidStatus

import idrive.daemon.operator as operator_mod
from idrive.config import ROOT
from idrive.control.mission import load_mission
from idrive.daemon.ctl import Client, CtlError
from idrive.daemon.missions import field_rows, list_missions
from idrive.daemon.operator import load_static
from idrive.daemon.service import Daemon
from idrive.daemon.webpeer import loopback_owner, socket_owner_uid
from idrive.errors import InputError
from idrive.wire.jsonrpc import AppError
from tests.daemon_helpers import run_in_process, sim_cfg
from tests.test_live import free_port

TOKEN = "correct-horse-battery-staple"
SHORT = [{"maneuver": "straight", "cycles": 1, "stroke_m": 0.3}]


def page_cfg(**extra: Any) -> Any:
    return sim_cfg(**{"operator.enabled": True, "operator.port": free_port(), **extra})


class Page:
    """A browser's side of /rpc: requests by id, notifications kept apart."""

    def __init__(self, ws: ClientConnection, session: dict[str, Any]) -> None:
        self.ws = ws
        self.session = session
        self.ids = 0
        self.notes: list[dict[str, Any]] = []

    @classmethod
    async def open(cls, d: Daemon, query: str = "") -> Page:
        assert d.operator is not None
        await d.operator.listening.wait()
        port = d.operator.bound_port
        ws = await connect(f"ws://127.0.0.1:{port}/rpc{query}", origin=f"http://127.0.0.1:{port}")  # type: ignore[arg-type]
        hello = json.loads(await ws.recv())
        assert hello["method"] == "session"
        return cls(ws, hello["params"])

    async def send_raw(self, frame: str) -> Any:
        await self.ws.send(frame)
        return await self.reply()

    async def reply(self) -> Any:
        """The next reply (an object, or a batch's list); notifications on the way are kept."""
        async with asyncio.timeout(5.0):
            while True:
                msg = json.loads(await self.ws.recv())
                if isinstance(msg, dict) and "method" in msg:
                    self.notes.append(msg)
                    continue
                return msg

    async def call(self, method: str, params: Any = None) -> dict[str, Any]:
        self.ids += 1
        return dict(await self.send_raw(json.dumps({"jsonrpc": "2.0", "id": self.ids, "method": method,
                                               "params": params or {}})))

    async def close(self) -> None:
        await self.ws.close()


def test_bad_json_and_unknown_methods_are_answered_and_the_page_goes_on(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        p = await Page.open(d)
        try:
            out = {"session": p.session, "bad": await p.send_raw("{not json"),
                   "unknown": await p.call("no.such.method"), "not_obj": await p.send_raw("[1, 2]"),
                   "empty_batch": await p.send_raw("[]"), "status": await p.call("status")}
            return out
        finally:
            await p.close()

    out = run_in_process(page_cfg(), tmp_path / "d.sock", scenario)
    assert out["session"]["role"] == "maintainer"  # root, or the daemon's own uid: rpc.owner_role
    assert out["session"]["why"] == f"loopback, uid {os.getuid()}"
    assert out["bad"]["error"]["code"] == -32700 and out["bad"]["id"] is None
    assert out["unknown"]["error"]["code"] == -32601 and "no.such.method" in out["unknown"]["error"]["message"]
    assert [e["error"]["code"] for e in out["not_obj"]] == [-32600, -32600]
    assert out["empty_batch"]["error"]["code"] == -32600
    st = out["status"]["result"]
    assert st["state"] == "IDLE" and st["operator"]["clients"] == 1 and st["rpc"]["clients"] == 1


def test_a_peer_off_loopback_without_the_token_gets_the_estop_and_nothing_else(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(operator_mod, "is_loopback_peer", lambda ip: False)  # as if from the farm's LAN

    async def scenario(d: Daemon) -> dict[str, Any]:
        pages = [await Page.open(d), await Page.open(d, "?token=wrong-token-wrong-token")]
        try:
            out: dict[str, Any] = {"sessions": [p.session for p in pages]}
            out["status"] = await pages[0].call("status")
            out["start"] = await pages[1].call("mission.start", {"steps": SHORT})
            out["estop"] = await pages[0].call("estop", {"reason": "from the LAN"})
            assert d.sup is not None and d.operator is not None
            out["state"] = d.sup.state.value
            out["stats"] = dict(d.operator.stats)
            return out
        finally:
            for p in pages:
                await p.close()

    out = run_in_process(page_cfg(**{"operator.token": TOKEN}), tmp_path / "d.sock", scenario)
    (none, wrong) = out["sessions"]
    assert none["role"] == "none" and "no token (operator.token)" in none["why"]
    assert wrong["role"] == "none" and "wrong token" in wrong["why"]
    for r in (out["status"], out["start"]):
        assert r["error"]["code"] == AppError.FORBIDDEN and "only estop is served" in r["error"]["message"]
    assert "no token" in out["status"]["error"]["message"]
    assert out["estop"]["result"]["state"] == "ESTOP" and out["state"] == "ESTOP"
    assert out["stats"]["estop_only"] == 2 and out["stats"]["bad_token"] == 1


def test_roles_are_the_sockets_and_the_token_lifts_them(tmp_path: Path) -> None:
    """Our uid mapped to viewer (as on the socket): status yes, motion no, e-stop yes; with the token,
    the token's role."""

    async def scenario(d: Daemon) -> dict[str, Any]:
        viewer = await Page.open(d)
        lifted = await Page.open(d, f"?token={TOKEN}")
        c = await Client.connect(tmp_path / "d.sock")
        try:
            out: dict[str, Any] = {"roles": (viewer.session["role"], lifted.session["role"]),
                                   "token_accepted": lifted.session["token_accepted"]}
            out["v_status"] = (await viewer.call("status"))["result"]["state"]
            out["v_start"] = await viewer.call("mission.start", {"steps": SHORT})
            out["v_reset"] = await viewer.call("estop.reset")
            try:
                await c.call("mission.start", {"steps": SHORT})
            except CtlError as exc:
                out["socket_start"] = exc.code
            out["o_start"] = await lifted.call("mission.start", {"name": "from the page", "steps": SHORT})
            out["o_config"] = await lifted.call("config.get", {"section": "operator"})
            out["v_estop"] = await viewer.call("estop", {"reason": "viewer stops it"})
            return out
        finally:
            await c.close()
            await viewer.close()
            await lifted.close()

    cfg = page_cfg(**{"operator.token": TOKEN, "rpc.uid_roles": {str(os.getuid()): "viewer"}})
    out = run_in_process(cfg, tmp_path / "d.sock", scenario)
    assert out["roles"] == ("viewer", "operator") and out["token_accepted"] is True
    assert out["v_status"] == "IDLE"
    for r in (out["v_start"], out["v_reset"]):
        assert r["error"]["code"] == AppError.FORBIDDEN and "needs the operator role" in r["error"]["message"]
    assert out["socket_start"] == AppError.FORBIDDEN  # the same uid on the socket: the same answer
    assert out["o_start"]["result"]["state"] == "RUNNING"
    assert out["o_config"]["error"]["code"] == AppError.FORBIDDEN  # operator, not maintainer
    assert out["v_estop"]["result"]["state"] == "ESTOP"


def test_the_page_and_the_socket_share_one_lease(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        p = await Page.open(d)
        c = await Client.connect(tmp_path / "d.sock")
        try:
            out: dict[str, Any] = {"start": await p.call("mission.start", {"name": "page", "steps": SHORT})}
            await p.call("mission.pause")
            try:
                await c.call("mission.resume")
            except CtlError as exc:
                out["held"] = (exc.code, exc.message)
            out["take"] = await c.call("lease.take")
            out["resume"] = await c.call("mission.resume")
            out["page_resume"] = await p.call("mission.resume")
            out["lost"] = [n for n in p.notes if n["method"] == "lease.lost"]
            await p.call("estop")
            return out
        finally:
            await c.close()
            await p.close()

    out = run_in_process(page_cfg(), tmp_path / "d.sock", scenario)
    page_id = out["take"]["previous"]
    assert out["start"]["result"]["state"] == "RUNNING"
    assert out["held"][0] == AppError.LEASE_HELD and f"leased to client {page_id}" in out["held"][1]
    assert out["take"]["held"] is True and out["resume"]["state"] == "RUNNING"
    assert out["page_resume"]["error"]["code"] == AppError.LEASE_HELD
    assert "took this client's lease" in out["page_resume"]["error"]["message"]
    assert len(out["lost"]) == 1 and out["lost"][0]["params"]["holder"] == out["take"]["holder"]


def test_estop_through_the_bridge_stops_the_slide(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        p = await Page.open(d)
        try:
            await p.call("mission.start", {"name": "page", "steps": [{"maneuver": "straight", "cycles": 2}]})
            t0 = asyncio.get_running_loop().time()
            while True:  # heartbeats: the page's status poll renews its lease
                st = (await p.call("status"))["result"]
                if st["phase"] == "contracting" and abs(st["slide_speed_mps"] or 0.0) > 0.01:
                    break
                assert asyncio.get_running_loop().time() - t0 < 600
                await asyncio.sleep(0.2)
            moving = st["slide_speed_mps"]
            est = await p.send_raw('{"jsonrpc":"2.0","id":"stop","method":"estop","params":{"reason":"page"}}')
            await asyncio.sleep(2.0)
            after = (await p.call("status"))["result"]
            reset = await p.call("estop.reset")
            return {"moving": moving, "estop": est, "after": after, "reset": reset}
        finally:
            await p.close()

    out = run_in_process(page_cfg(), tmp_path / "d.sock", scenario)
    assert abs(out["moving"]) > 0.01
    assert out["estop"]["id"] == "stop" and out["estop"]["result"]["state"] == "ESTOP"
    assert out["estop"]["result"]["reasons"] == ["page"]
    assert out["after"]["state"] == "ESTOP" and out["after"]["slide_speed_mps"] == 0.0
    assert out["reset"]["result"]["state"] == "IDLE"


def test_over_max_clients_a_page_still_gets_the_estop(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        first = await Page.open(d)
        second = await Page.open(d)
        try:
            return {"roles": (first.session["role"], second.session["role"]), "why": second.session["why"],
                    "status": await second.call("status"), "estop": await second.call("estop")}
        finally:
            await first.close()
            await second.close()

    out = run_in_process(page_cfg(**{"operator.max_clients": 1}), tmp_path / "d.sock", scenario)
    assert out["roles"] == ("maintainer", "none") and "operator.max_clients = 1" in out["why"]
    assert out["status"]["error"]["code"] == AppError.FORBIDDEN
    assert out["estop"]["result"]["state"] == "ESTOP"


def test_static_files_and_cross_origin_handshakes(tmp_path: Path) -> None:
    async def get(port: int, path: str) -> tuple[int, dict[str, str], bytes]:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
        raw = await reader.read()
        writer.close()
        head, _, body = raw.partition(b"\r\n\r\n")
        lines = head.decode().split("\r\n")
        headers = {k.lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])}
        return int(lines[0].split()[1]), headers, body

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.operator is not None
        await d.operator.listening.wait()
        port = d.operator.bound_port
        assert port is not None
        out: dict[str, Any] = {f: await get(port, f) for f in ("/", "/app.js", "/style.css", "/nope", "/../x")}
        try:
            await connect(f"ws://127.0.0.1:{port}/rpc", origin="http://evil.example")  # type: ignore[arg-type]
        except InvalidStatus as exc:
            out["evil"] = (exc.response.status_code, exc.response.body)
        same = await connect(f"ws://127.0.0.1:{port}/rpc", origin=f"http://127.0.0.1:{port}")  # type: ignore[arg-type]
        out["same"] = json.loads(await same.recv())["params"]["role"]
        await same.close()
        return out

    out = run_in_process(page_cfg(), tmp_path / "d.sock", scenario)
    code, headers, body = out["/"]
    assert code == 200 and headers["content-type"].startswith("text/html") and b'id="estop"' in body
    assert "script-src 'self'" in headers["content-security-policy"]
    assert out["/app.js"][0] == 200 and out["/app.js"][1]["content-type"].startswith("text/javascript")
    assert out["/style.css"][0] == 200
    assert out["/nope"][0] == 404 and out["/../x"][0] == 404
    assert out["evil"][0] == 403 and b"cross-origin" in out["evil"][1]
    assert out["same"] == "maintainer"


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "robot.local", "::"])
def test_a_host_off_loopback_needs_a_token(host: str) -> None:
    with pytest.raises(InputError) as err:
        sim_cfg(**{"operator.host": host})
    assert any(e.startswith("operator.host: ") and "operator.token" in e for e in err.value.errors)
    lan = {"operator.host": host, "operator.token": TOKEN, "operator.server_names": ["robot.farm"]}
    assert sim_cfg(**lan).operator.host == host


def test_a_short_token_is_refused_and_never_echoed() -> None:
    with pytest.raises(InputError) as err:
        sim_cfg(**{"operator.token": "hunter2"})
    assert err.value.errors == ["operator.token: at least 16 characters: a token is all that keeps the farm's "
                                "network from the robot (value not shown)"]
    cfg = sim_cfg(**{"operator.token": TOKEN})
    assert TOKEN not in json.dumps(cfg.model_dump(mode="json"))  # config.get shows it masked


def test_the_kernel_table_gives_the_loopback_peers_uid(tmp_path: Path) -> None:
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        cli = socket.create_connection(srv.getsockname())
        conn, _ = srv.accept()
        try:
            owner = loopback_owner(conn)
        finally:
            conn.close()
            cli.close()
    assert owner is not None and owner.uid == os.getuid()
    # another user's browser: the table as the kernel prints it (x86: words in host byte order)
    table = ("  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
             "   0: 0100007F:1F8E 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 1 1\n"
             "   1: 0100007F:A4B2 0100007F:1F8E 01 00000000:00000000 00:00000000 00000000  1234        0 2 1\n"
             "   2: 0100007F:1F8E 0100007F:A4B2 01 00000000:00000000 00:00000000 00000000     0        0 3 1\n")
    if socket.htonl(1) == 1:  # a big-endian machine prints the address the other way round
        table = table.replace("0100007F", "7F000001")
    (tmp_path / "tcp").write_text(table, encoding="ascii")
    assert socket_owner_uid(("127.0.0.1", 0xA4B2), ("127.0.0.1", 0x1F8E), tmp_path) == 1234
    assert socket_owner_uid(("127.0.0.1", 0xA4B3), ("127.0.0.1", 0x1F8E), tmp_path) is None
    cfg = sim_cfg(**{"rpc.uid_roles": {"1234": "viewer"}}).rpc
    assert cfg.role_for(1234, (), os.getuid()) == "viewer"


def test_missions_are_listed_validated_and_drawn(tmp_path: Path) -> None:
    shipped = list_missions(ROOT / "configs" / "missions", 1.12)
    files = {m["file"]: m for m in shipped["missions"]}
    assert shipped["errors"] == [] and {"demo.toml", "field.toml", "row.toml"} <= set(files)
    assert files["demo.toml"]["summary"] == "straight ×5 · turn left 180° · straight ×5"
    assert files["demo.toml"]["rows"] == []
    rows = files["field.toml"]["rows"]
    assert len(rows) == 6 and rows == field_rows(load_mission(ROOT / "configs" / "missions" / "field.toml", 1.12))
    # field.toml: rows along +y (heading 90°), 0.75 m apart to the left (−x), 30 m long
    for i, (x0, y0, x1, y1) in enumerate(rows):
        assert x0 == pytest.approx(-0.75 * i, abs=1e-6) and y0 == pytest.approx(0.0, abs=1e-6)
        assert x1 == pytest.approx(x0, abs=1e-6) and y1 == pytest.approx(30.0, abs=1e-6)
    (tmp_path / "ok.toml").write_text('name = "ok"\n[[steps]]\nmaneuver = "straight"\ncycles = 1\n', encoding="utf-8")
    (tmp_path / "long.toml").write_text('[[steps]]\nmaneuver = "straight"\ncycles = 1\nstroke_m = 5.0\n',
                                        encoding="utf-8")
    (tmp_path / "bad.toml").write_text("steps = [", encoding="utf-8")
    (tmp_path / "notes.txt").write_text("not a mission", encoding="utf-8")
    got = list_missions(tmp_path, 1.12)
    assert [m["file"] for m in got["missions"]] == ["ok.toml"]
    errors = {e["file"]: e["error"] for e in got["errors"]}
    assert set(errors) == {"bad.toml", "long.toml"}
    assert "not valid TOML" in errors["bad.toml"] and "steps.0.stroke_m" in errors["long.toml"]


def test_the_page_ships_as_package_data() -> None:
    files = load_static()
    assert set(files) == {"/", "/index.html", "/app.js", "/style.css"}
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    shipped = sorted(p.name for p in (ROOT / "idrive" / "daemon" / "operator_static").iterdir())
    assert shipped == ["app.js", "index.html", "style.css"]
    for ext in ("html", "css", "js"):
        assert f'"operator_static/*.{ext}"' in pyproject
    # the page loads nothing from elsewhere (the CSP would block it, and the tablet may be offline)
    for _name, (body, _ctype) in files.items():
        assert b"http://" not in body and b"https://" not in body


def test_a_busy_port_costs_the_page_not_the_daemon(tmp_path: Path) -> None:
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]

        async def scenario(d: Daemon) -> dict[str, Any]:
            assert d.operator is not None
            await asyncio.sleep(0.5)
            c = await Client.connect(tmp_path / "d.sock")
            try:
                return {"listening": d.operator.listening.is_set(), "status": await c.call("status")}
            finally:
                await c.close()

        out = run_in_process(page_cfg(**{"operator.port": port}), tmp_path / "d.sock", scenario)
    assert out["listening"] is False
    assert out["status"]["state"] == "IDLE" and out["status"]["operator"]["port"] is None
