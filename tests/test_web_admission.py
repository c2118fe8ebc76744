"""Host and Origin admission on the daemon's two browser-facing surfaces (``idrive.daemon.admission``).

A page the tablet's browser opens may aim it at the daemon: by DNS rebinding (its own name, now
resolving to 127.0.0.1, in ``Host``; its own origin in ``Origin``) or cross-origin from another port.
These tests speak raw HTTP on loopback, so each header is exactly what a hostile page or a broken
client would send: one Host, two, none, a suffix, a trailing dot, user info, the wrong port. The
daemon runs in-process on virtual time; the real-browser cases are in ``test_web_admission_browser.py``.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
import structlog
from websockets.asyncio.client import connect
from websockets.datastructures import Headers

from idrive.config.web import host_name, web_origin
from idrive.daemon.admission import RefusalLog, Served, Verdict
from idrive.daemon.service import Daemon
from idrive.errors import InputError
from tests.daemon_helpers import run_in_process, sim_cfg
from tests.test_live import SUBPROTOCOL, free_port

TOKEN = "correct-horse-battery-staple"
SHORT = [{"maneuver": "straight", "cycles": 1, "stroke_m": 0.3}]
KEY = "dGhlIHNhbXBsZSBub25jZQ=="  # RFC 6455's sample key: any 16 bytes in base64 will do


async def raw_request(port: int, path: str, headers: list[tuple[str, str]], upgrade: bool = True,
                      subprotocol: str | None = None) -> tuple[int, dict[str, str], bytes]:
    """One request as written here, header for header; the status, the headers and the body back."""
    lines = [f"GET {path} HTTP/1.1", *(f"{k}: {v}" for k, v in headers)]
    if upgrade:
        lines += ["Upgrade: websocket", "Connection: Upgrade", f"Sec-WebSocket-Key: {KEY}",
                  "Sec-WebSocket-Version: 13"]
        if subprotocol:
            lines.append(f"Sec-WebSocket-Protocol: {subprotocol}")
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"))  # a byte per character, as sent
        async with asyncio.timeout(30.0):
            head = await reader.readuntil(b"\r\n\r\n")
            status_line, *rest = head.decode("latin-1").split("\r\n")
            hdrs = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in rest if ln)}
            status = int(status_line.split()[1])
            body = await reader.readexactly(int(hdrs.get("content-length", "0"))) if status != 101 else b""
        return status, hdrs, body
    finally:
        writer.close()


# ---- the rule itself ---------------------------------------------------------------------------------
P = 8766


def served(**kw: Any) -> Served:
    return Served("operator", P, server_names=["robot.farm", "192.168.1.20"], origin_required=True, **kw)


def check(s: Served, hosts: list[str], origins: list[str] | None = None) -> Verdict:
    h = Headers([("Host", x) for x in hosts] + [("Origin", o) for o in (origins or [])])
    return s.check(h)


@pytest.mark.parametrize(("hosts", "origins", "says"), [
    ([f"evil.example:{P}"], [f"http://evil.example:{P}"], "is not a name this server serves"),
    ([f"127.0.0.1.evil.example:{P}"], [f"http://127.0.0.1.evil.example:{P}"], "not a name this server serves"),
    ([f"localhost.:{P}"], [f"http://localhost.:{P}"], "not a name this server serves"),
    ([f"robot.farm.:{P}"], [f"http://robot.farm.:{P}"], "not a name this server serves"),
    ([f"127.0.0.1:{P + 1}"], [f"http://127.0.0.1:{P + 1}"], "not a name this server serves"),
    (["127.0.0.1"], ["http://127.0.0.1"], "not a name this server serves"),  # no port: it is not 80
    ([f"127.0.0.1:0{P}"], [f"http://127.0.0.1:{P}"], "not a name this server serves"),
    ([f"user@127.0.0.1:{P}"], [f"http://127.0.0.1:{P}"], "not a name this server serves"),
    ([f"127.0.0.1:{P}@evil.example"], [f"http://127.0.0.1:{P}"], "not a name this server serves"),
    ([f"::1:{P}"], [f"http://[::1]:{P}"], "not a name this server serves"),
    ([], [f"http://127.0.0.1:{P}"], "no Host header"),
    ([f"127.0.0.1:{P}", f"evil.example:{P}"], [f"http://127.0.0.1:{P}"], "2 Host headers"),
    ([f"127.0.0.1:{P}", f"127.0.0.1:{P}"], [f"http://127.0.0.1:{P}"], "2 Host headers"),
    ([f"127.0.0.1:{P}"], ["http://evil.example"], "cross-origin request from 'http://evil.example'"),
    ([f"127.0.0.1:{P}"], [f"http://127.0.0.1:{P}@evil.example"], "cross-origin"),
    ([f"127.0.0.1:{P}"], [f"http://127.0.0.1:{P}.evil.example"], "cross-origin"),
    ([f"127.0.0.1:{P}"], [f"https://127.0.0.1:{P}"], "cross-origin"),
    ([f"127.0.0.1:{P}"], ["null"], "cross-origin request from 'null'"),
    ([f"127.0.0.1:{P}"], ["file://"], "cross-origin"),  # the page is no desktop app's
    ([f"127.0.0.1:{P}"], [], "no Origin header"),
    ([f"127.0.0.1:{P}"], [f"http://127.0.0.1:{P}", "http://evil.example"], "2 Origin headers"),
])
def test_the_rule_refuses_every_foreign_host_and_origin(hosts: list[str], origins: list[str], says: str) -> None:
    v = check(served(), hosts, origins)
    assert not v.ok and says in v.reason and not v.loopback_host


@pytest.mark.parametrize(("hosts", "origin", "loopback"), [
    ([f"127.0.0.1:{P}"], f"http://127.0.0.1:{P}", True),
    ([f"localhost:{P}"], f"http://localhost:{P}", True),
    ([f"[::1]:{P}"], f"http://[::1]:{P}", True),
    # host names are case-insensitive (RFC 4343): LOCALHOST is this machine, not a way elsewhere
    ([f"LOCALHOST:{P}"], f"HTTP://LocalHost:{P}", True),
    ([f"127.0.0.1:{P}"], f"http://localhost:{P}", True),  # both are this server: one machine, one daemon
    ([f"robot.farm:{P}"], f"http://robot.farm:{P}", False),
    ([f"Robot.Farm:{P}"], f"http://robot.farm:{P}", False),
    ([f"192.168.1.20:{P}"], f"http://192.168.1.20:{P}", False),
])
def test_the_rule_admits_the_served_names(hosts: list[str], origin: str, loopback: bool) -> None:
    v = check(served(), hosts, [origin])
    assert v.ok and v.reason == "" and v.loopback_host is loopback and v.host == hosts[0]


def test_a_specific_listen_host_is_served_and_port_80_may_be_left_out() -> None:
    s = Served("live", 80, listen_host="10.0.0.7")
    for host in ("10.0.0.7", "10.0.0.7:80", "localhost", "127.0.0.1:80"):
        assert s.check(Headers([("Host", host)])).ok, host
    assert s.check(Headers([("Host", "10.0.0.7:80"), ("Origin", "http://10.0.0.7")])).ok
    assert not s.check(Headers([("Host", "10.0.0.7:8080")])).ok
    assert Served("live", 8765, listen_host="0.0.0.0").names == ["localhost:8765", "127.0.0.1:8765", "[::1]:8765"]


def test_the_live_view_takes_no_origin_a_desktop_viewer_and_listed_pages() -> None:
    s = Served("live", 8765, allowed_origins=["file://", "https://app.foxglove.dev"])
    host = ("Host", "127.0.0.1:8765")
    assert s.check(Headers([host])).ok  # no browser: nothing to check
    assert s.check(Headers([host, ("Origin", "file://")])).ok
    assert s.check(Headers([host, ("Origin", "https://app.foxglove.dev")])).ok
    assert s.check(Headers([host, ("Origin", "http://127.0.0.1:8765")])).ok
    for bad in ("null", "https://evil.example", "http://127.0.0.1:9999", "https://app.foxglove.dev.evil.example"):
        v = s.check(Headers([host, ("Origin", bad)]))
        assert not v.ok and "live.allowed_origins" in v.reason, bad
    v = s.check(Headers([("Host", "evil.example:8765")]))
    assert not v.ok and "live.server_names" in v.reason


def test_the_journal_gets_a_line_per_refusal_up_to_a_burst_then_a_count() -> None:
    t = [0.0]
    with structlog.testing.capture_logs() as logs:
        rl = RefusalLog(structlog.get_logger("t"), "refused", burst=3, window_s=10.0, clock=lambda: t[0])
        v = check(served(), [f"evil.example:{P}"], [f"http://evil.example:{P}"])
        for _ in range(10):
            rl("127.0.0.1:5000", v, f"/rpc?token={TOKEN}")
        t[0] = 10.0
        rl("127.0.0.1:5000", v, "/rpc")
    assert len(logs) == 4
    assert logs[0]["host"] == f"'evil.example:{P}'" and logs[0]["origin"] == f"'http://evil.example:{P}'"
    assert logs[0]["path"] == "/rpc" and TOKEN not in json.dumps(logs)  # the query (a token) is never logged
    assert "suppressed" not in logs[2] and logs[3]["suppressed"] == 7


# ---- the config keys ---------------------------------------------------------------------------------
def test_server_names_are_normalised_as_a_browser_sends_them() -> None:
    assert host_name("Robot.Farm") == "robot.farm"
    assert host_name("FD00::1") == "[fd00::1]" and host_name("[fd00:0::2]") == "[fd00::2]"
    assert host_name("192.168.1.20") == "192.168.1.20"
    assert web_origin("HTTPS://App.Foxglove.dev/") == "https://app.foxglove.dev"
    assert web_origin("http://robot.farm:80") == "http://robot.farm"
    assert web_origin("http://[FD00::1]:8080") == "http://[fd00::1]:8080"
    assert web_origin("file://") == "file://"
    cfg = sim_cfg(**{"operator.server_names": ["Robot.Farm"], "live.allowed_origins": ["https://app.foxglove.dev"]})
    assert cfg.operator.server_names == ["robot.farm"] and cfg.live.allowed_origins == ["https://app.foxglove.dev"]
    assert cfg.live.server_names == [] and sim_cfg().live.allowed_origins == []  # off by default


@pytest.mark.parametrize(("key", "value", "says"), [
    ("operator.server_names", "", "empty"),
    ("operator.server_names", "*.farm", "no wildcards"),
    ("operator.server_names", "*", "no wildcards"),
    ("operator.server_names", "http://robot.farm", "without a scheme"),
    ("operator.server_names", "robot.farm:8766", "no port"),
    ("operator.server_names", "robot.farm.", "no trailing dot"),
    ("operator.server_names", "admin@robot.farm", "without user info"),
    ("operator.server_names", "robot farm", "white space"),
    ("operator.server_names", "999.1.1.1", "not a valid IPv4 address"),
    ("live.server_names", "-robot", "not a host name"),
    ("live.allowed_origins", "null", "sandboxed frame"),
    ("live.allowed_origins", "*", "no wildcards"),
    ("live.allowed_origins", "https://*.foxglove.dev", "no wildcards"),
    ("live.allowed_origins", "app.foxglove.dev", "not an origin"),
    ("live.allowed_origins", "https://app.foxglove.dev/studio", "without user info, path or query"),
    ("live.allowed_origins", "https://u@app.foxglove.dev", "without user info"),
    ("live.allowed_origins", "https://", "needs a host"),
    ("live.allowed_origins", "https://app.foxglove.dev:99999", "port"),
])
def test_bad_names_and_origins_are_refused_with_the_field(key: str, value: str, says: str) -> None:
    with pytest.raises(InputError) as err:
        sim_cfg(**{key: [value]})
    assert any(e.startswith(f"{key}.0: ") and says in e for e in err.value.errors), err.value.errors


@pytest.mark.parametrize(("section", "extra"), [("operator", {"operator.token": TOKEN}),
                                                ("live", {"live.allow_remote": True})])
def test_every_interface_without_a_server_name_is_refused(section: str, extra: dict[str, Any]) -> None:
    with pytest.raises(InputError) as err:
        sim_cfg(**{f"{section}.host": "0.0.0.0", **extra})
    assert any(e.startswith(f"{section}.host: ") and f"{section}.server_names is empty" in e
               for e in err.value.errors), err.value.errors
    named = sim_cfg(**{f"{section}.host": "0.0.0.0", f"{section}.server_names": ["robot.farm"], **extra})
    assert getattr(named, section).server_names == ["robot.farm"]


# ---- the operator page, over real sockets -------------------------------------------------------------
def page_cfg(**extra: Any) -> Any:
    return sim_cfg(**{"operator.enabled": True, "operator.port": free_port(), **extra})


REBINDING = [  # (Host, Origin) a page on evil.example sends once its name resolves to 127.0.0.1
    ("evil.example:{p}", "http://evil.example:{p}"),
    ("127.0.0.1.evil.example:{p}", "http://127.0.0.1.evil.example:{p}"),
    ("localhost.:{p}", "http://localhost.:{p}"),
]


@pytest.mark.parametrize("token", [True, False], ids=["token-set", "no-token"])
def test_a_rebinding_page_gets_403_and_the_robot_stays(tmp_path: Path, token: bool) -> None:
    """The README's LAN set-up (a token) must not open the loopback's role to any name."""

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.operator is not None and d.sup is not None
        await d.operator.listening.wait()
        p = d.operator.bound_port
        assert p is not None
        out: dict[str, Any] = {"ws": [], "pages": []}
        for host, origin in REBINDING:
            h, o = host.format(p=p), origin.format(p=p)
            for query in ("", f"?token={TOKEN}"):  # the token proves a person, not the page asking
                out["ws"].append((h, await raw_request(p, f"/rpc{query}", [("Host", h), ("Origin", o)])))
            for path in ("/", "/app.js", "/style.css"):  # the page itself: what rebinding would read
                out["pages"].append((h, path, await raw_request(p, path, [("Host", h)], upgrade=False)))
        out["own"] = await raw_request(p, "/", [("Host", f"127.0.0.1:{p}")], upgrade=False)
        out["state"] = d.sup.state.value
        out["summary"] = d.operator.summary()
        return out

    extra = {"operator.token": TOKEN} if token else {}
    with structlog.testing.capture_logs() as logs:
        out = run_in_process(page_cfg(**extra), tmp_path / "d.sock", scenario)
    for host, (status, headers, body) in out["ws"]:
        assert status == 403, (host, status, body)
        assert body.decode().count("\n") == 1 and "not a name this server serves" in body.decode()
        assert f"Host '{host}'" in body.decode() and headers["content-type"].startswith("text/plain")
    for host, path, (status, _h, body) in out["pages"]:
        assert status == 403 and b"not a name this server serves" in body and b"<html" not in body, (host, path)
    assert out["own"][0] == 200 and b'id="estop"' in out["own"][2]
    assert out["state"] == "IDLE"
    s = out["summary"]
    assert s["clients"] == 0 and s["connections"] == 0 and s["refused_http"] == 3 * 2 + 3 * 3 and s["pages"] == 1
    refused = [e for e in logs if e["event"] == "operator_refused"]
    assert len(refused) >= 10 and all(e["log_level"] == "warning" for e in refused)  # past the burst: counted
    first_host = out["ws"][0][0]
    assert refused[0]["host"] == f"'{first_host}'" and refused[0]["origin"] == f"'http://{first_host}'"
    assert refused[0]["path"] == "/rpc" and refused[2]["path"] == "/" and refused[2]["origin"] == "(none)"
    assert TOKEN not in json.dumps(logs)
    assert not [e for e in logs if e.get("exc_info") or e["log_level"] in ("error", "critical")]


@pytest.mark.parametrize(("headers", "says"), [
    ([], "no Host header"),
    ([("Host", "127.0.0.1:{p}"), ("Host", "evil.example:{p}")], "2 Host headers"),
    ([("Host", "user@127.0.0.1:{p}")], "not a name this server serves"),
    ([("Host", "127.0.0.1:{p}@evil.example")], "not a name this server serves"),
    ([("Host", "127.0.0.1:{q}")], "not a name this server serves"),  # another port
    ([("Host", "127.0.0.1:{p}")], "no Origin header"),
    ([("Host", "127.0.0.1:{p}"), ("Origin", "http://127.0.0.1:{q}")], "cross-origin"),
    ([("Host", "127.0.0.1:{p}"), ("Origin", "null")], "cross-origin"),
    ([("Host", "\xff" + "x" * 2000 + ":{p}")], "Host '\\xffxxx"),  # odd bytes: shown escaped, cut short
])
def test_malformed_handshakes_are_refused_with_their_reason(tmp_path: Path, headers: list[tuple[str, str]],
                                                            says: str) -> None:
    async def scenario(d: Daemon) -> tuple[int, bytes, dict[str, Any]]:
        assert d.operator is not None
        await d.operator.listening.wait()
        p = d.operator.bound_port
        assert p is not None
        hdrs = [(k, v.format(p=p, q=p + 1)) for k, v in headers]
        status, _h, body = await raw_request(p, f"/rpc?token={TOKEN}", hdrs)
        return status, body, d.operator.summary()

    status, body, summary = run_in_process(page_cfg(**{"operator.token": TOKEN}), tmp_path / "d.sock", scenario)
    assert status == 403 and says in body.decode() and len(body) < 300 and summary["connections"] == 0


def test_the_token_admits_a_listed_lan_name_and_the_uid_table_wants_a_loopback_name(tmp_path: Path) -> None:
    """On the tablet, ``robot.farm`` may resolve to this machine (Debian maps its own name to 127.0.1.1):
    the peer is then on loopback, but a LAN name is the LAN's way in, and that is the token."""

    async def open_page(p: int, name: str, query: str = "") -> tuple[Any, dict[str, Any]]:
        ws = await connect(f"ws://{name}:{p}/rpc{query}", host="127.0.0.1", port=p,
                           origin=f"http://{name}:{p}")  # type: ignore[arg-type]
        hello = json.loads(await ws.recv())
        return ws, hello["params"]

    async def call(ws: Any, method: str, params: Any) -> dict[str, Any]:
        await ws.send(json.dumps({"jsonrpc": "2.0", "id": 1, "method": method, "params": params}))
        async with asyncio.timeout(30.0):
            while True:
                msg = json.loads(await ws.recv())
                if "id" in msg:
                    return dict(msg)

    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.operator is not None
        await d.operator.listening.wait()
        p = d.operator.bound_port
        assert p is not None
        lan, lan_session = await open_page(p, "robot.farm", f"?token={TOKEN}")
        bare, bare_session = await open_page(p, "robot.farm")
        own, own_session = await open_page(p, "127.0.0.1")
        try:
            start = await call(lan, "mission.start", {"name": "lan", "steps": SHORT})
            bare_status = await call(bare, "status", {})
            await call(lan, "estop", {"reason": "test over"})
            return {"lan": lan_session, "bare": bare_session, "own": own_session, "start": start,
                    "bare_status": bare_status}
        finally:
            for ws in (lan, bare, own):
                await ws.close()

    cfg = page_cfg(**{"operator.token": TOKEN, "operator.server_names": ["robot.farm"]})
    out = run_in_process(cfg, tmp_path / "d.sock", scenario)
    assert out["lan"]["role"] == "operator" and out["lan"]["token_accepted"] is True
    assert out["start"]["result"]["state"] == "RUNNING"
    assert out["bare"]["role"] == "none" and "by the name 'robot.farm:" in out["bare"]["why"]
    assert out["bare_status"]["error"]["message"].endswith("only estop is served")
    assert out["own"]["role"] == "maintainer"  # 127.0.0.1: the user's own role, as before


# ---- the live view, over real sockets -----------------------------------------------------------------
def test_the_live_view_refuses_foreign_pages_before_a_client_slot_is_taken(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> dict[str, Any]:
        assert d.live is not None
        await d.live.listening.wait()
        p = d.live.bound_port
        assert p is not None
        own = ("Host", f"127.0.0.1:{p}")
        out: dict[str, Any] = {}
        for name, hdrs in {
            "other_port": [own, ("Origin", f"http://127.0.0.1:{p + 1}")],
            "null": [own, ("Origin", "null")],
            "site": [own, ("Origin", "https://evil.example")],
            "rebinding": [("Host", f"evil.example:{p}"), ("Origin", f"http://evil.example:{p}")],
            "rebinding_no_origin": [("Host", f"evil.example:{p}")],
            "trailing_dot": [("Host", f"localhost.:{p}")],
            "no_host": [],
        }.items():
            out[name] = await raw_request(p, "/", hdrs, subprotocol=SUBPROTOCOL)
        out["refused_summary"] = d.live.summary()
        for name, hdrs in {"no_origin": [own], "desktop": [own, ("Origin", "file://")]}.items():
            out[name] = await raw_request(p, "/", hdrs, subprotocol=SUBPROTOCOL)
        return out

    cfg = sim_cfg(**{"live.enabled": True, "live.port": free_port()})
    with structlog.testing.capture_logs() as logs:
        out = run_in_process(cfg, tmp_path / "d.sock", scenario)
    for name in ("other_port", "null", "site", "rebinding", "rebinding_no_origin", "trailing_dot", "no_host"):
        status, _h, body = out[name]
        assert status == 403 and body.count(b"\n") == 1, (name, status, body)
    assert b"live.allowed_origins" in out["null"][2] and b"live.server_names" in out["rebinding"][2]
    s = out["refused_summary"]
    assert s["clients"] == 0 and s["connections"] == 0 and s["refused_http"] == 7
    for name in ("no_origin", "desktop"):
        assert out[name][0] == 101 and out[name][1]["sec-websocket-protocol"] == SUBPROTOCOL, name
    refused = [e for e in logs if e["event"] == "live_refused"]
    assert len(refused) == 7 and refused[0]["origin"] == f"'http://127.0.0.1:{s['port'] + 1}'"
    assert refused[3]["host"] == f"'evil.example:{s['port']}'"
    assert not [e for e in logs if e.get("exc_info") or e["log_level"] in ("error", "critical")]


def test_a_web_viewer_is_admitted_once_its_origin_is_listed(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> list[int]:
        assert d.live is not None
        await d.live.listening.wait()
        p = d.live.bound_port
        assert p is not None
        out = []
        for origin in ("https://app.foxglove.dev", "https://app.foxglove.dev.evil.example", "http://app.foxglove.dev"):
            status, _h, _b = await raw_request(p, "/", [("Host", f"localhost:{p}"), ("Origin", origin)],
                                               subprotocol=SUBPROTOCOL)
            out.append(status)
        return out

    cfg = sim_cfg(**{"live.enabled": True, "live.port": free_port(), "live.allowed_origins": ["https://app.foxglove.dev"]})
    assert run_in_process(cfg, tmp_path / "d.sock", scenario) == [101, 403, 403]


def test_frames_over_64_kb_still_close_the_live_view(tmp_path: Path) -> None:
    async def scenario(d: Daemon) -> tuple[int | None, int]:
        assert d.live is not None
        await d.live.listening.wait()
        ws = await connect(f"ws://127.0.0.1:{d.live.bound_port}", subprotocols=[SUBPROTOCOL])  # type: ignore[list-item]
        await ws.recv()
        await ws.send("x" * (64 * 1024 + 1))
        async with asyncio.timeout(30.0):
            await ws.wait_closed()
        while d.live.clients:
            await asyncio.sleep(0.01)
        return ws.close_code, len(d.live.clients)

    code, left = run_in_process(sim_cfg(**{"live.enabled": True, "live.port": free_port()}), tmp_path / "d.sock",
                                scenario)
    assert code == 1009 and left == 0  # message too big
