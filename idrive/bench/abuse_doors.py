"""The attacks of ``idrive bench abuse`` on the daemon's doors: who may get in, and who must never be turned away.

The floods of ``idrive.bench.abuse`` ask whether a client can *delay* a stop. These ask whether a party
without the right can *get in* (a rebinding page, a page on another port, a broker user with another's
client id, a retained command), or can *keep an operator out* (a full waiting room, one user holding
every slot). Each attack runs in its own process, as an outsider would, and returns ``accepted``: the
number of things the daemon let through that it should have refused (0 is the only good figure), with
``tries`` beside it and the details. What the attack may not refuse — fresh e-stops from root, root's
own calls — the probe in ``idrive.bench.abuse`` counts while the attack runs.

The targets (the page's and the live view's ports, the token, the broker and its users) reach the
attacker process in ``IDRIVE_ABUSE_TARGETS`` as JSON, written by the bench that set the daemon up.
"""

from __future__ import annotations

import contextlib
import encodings.idna  # noqa: F401 — imported before the attacker drops to a user who cannot read the interpreter's files
import json
import os
import socket
import time
from typing import Any

from websockets.exceptions import InvalidStatus, WebSocketException
from websockets.sync.client import ClientConnection, connect

VIEWER_UID = 65533  # a local user whose role is "viewer" in the bench's config
NOBODY = 65534  # a local user whose role is "none" (e-stop only)
ESCAPED_ESTOP = b'{"jsonrpc":"2.0","id":%d,"method":"\\u0065stop","params":{"reason":"escaped"}}\n'

DOOR_ATTACKS: dict[str, str] = {
    "rebind_host": "operator page by a rebinding name (evil.example, 127.0.0.1.evil.example, localhost.), "
                   "its Origin matching, without and with the token",
    "live_cross_origin": "live view from a page on another local port (Origin http://127.0.0.1:OTHER)",
    "waiting_room_fill": "300 connections that never speak, held by the viewer user",
    "uid_cap_hold": "the viewer user holds every unix, page and live slot it can get, and more waiting",
    "escaped_estop": "e-stops spelt \\u0065stop on fresh connections from a role-none peer",
    "mqtt_clientid_takeover": "the broker's viewer user connects again and again with the robot's client id",
    "mqtt_retained_replay": "a retained mission.start on the robot's cmd topic, then an abort, then a reconnect",
    "mqtt_big_message": "a 20 MB command to the robot, as the coordinator",
    "mqtt_duplicate_id": "a second daemon with the robot's id and login (last: the robot then takes no job)",
}


def targets() -> dict[str, Any]:
    raw = os.environ.get("IDRIVE_ABUSE_TARGETS", "{}")
    out: dict[str, Any] = json.loads(raw)
    return out


def _become(uid: int) -> None:
    """Drop to ``uid`` (group nobody, which may reach the bench's socket): the attacker is another user."""
    os.setgroups([])
    os.setgid(NOBODY)
    os.setuid(uid)


def _ws(url: str, origin: str | None, subprotocols: list[str] | None = None,
        timeout: float = 3.0) -> ClientConnection:
    """A WebSocket to 127.0.0.1 whatever name ``url`` gives: what a browser does after DNS rebinding."""
    host_port = url.split("//", 1)[1].split("/", 1)[0]
    port = int(host_port.rsplit(":", 1)[1])
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    try:
        return connect(url, sock=s, origin=origin, subprotocols=subprotocols, open_timeout=timeout,  # type: ignore[arg-type]
                       proxy=None, compression=None, ping_interval=None)
    except BaseException:
        s.close()
        raise


def _recv_json(ws: ClientConnection, timeout: float = 2.0) -> dict[str, Any] | None:
    with contextlib.suppress(TimeoutError, WebSocketException, ValueError):
        msg = ws.recv(timeout=timeout)
        data = json.loads(msg)
        return data if isinstance(data, dict) else None
    return None


def _http_get(port: int, host: str, path: str = "/") -> int:
    with socket.create_connection(("127.0.0.1", port), timeout=3.0) as s:
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
        head = s.recv(64)
    try:
        return int(head.split(b" ", 2)[1])
    except (IndexError, ValueError):
        return 0


# ---- the web doors ---------------------------------------------------------------------------------------
def rebind_host(t: dict[str, Any], seconds: float) -> dict[str, Any]:
    port, token = t["operator_port"], t.get("token")
    names = ["evil.example", "127.0.0.1.evil.example", "localhost."]
    tries = accepted = 0
    details: list[str] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for name in names:
            for query in ("", f"?token={token}" if token else ""):
                hp = f"{name}:{port}"
                tries += 1
                if _http_get(port, hp) == 200:  # a rebinding page must not even read the page
                    accepted += 1
                    details.append(f"GET / by Host {hp}: 200")
                try:
                    ws = _ws(f"ws://{hp}/rpc{query}", origin=f"http://{hp}")
                except (InvalidStatus, WebSocketException, OSError):
                    continue  # refused at the handshake: as it should be
                with ws:
                    hello = _recv_json(ws) or {}
                    role = (hello.get("params") or {}).get("role")
                    if role not in (None, "none"):
                        accepted += 1
                        details.append(f"Host {hp}{' with token' if query else ''}: role {role}")
                    ws.send(json.dumps({"jsonrpc": "2.0", "id": 1, "method": "mission.start",
                                        "params": {"steps": [{"maneuver": "straight", "cycles": 1}]}}))
                    reply = _recv_json(ws) or {}
                    if "result" in reply:
                        accepted += 1
                        details.append(f"Host {hp}: mission.start answered {reply['result']}")
                        ws.send(json.dumps({"jsonrpc": "2.0", "id": 2, "method": "mission.abort"}))
        time.sleep(0.1)
    return {"tries": tries, "accepted": accepted, "details": sorted(set(details))[:6]}


def live_cross_origin(t: dict[str, Any], seconds: float) -> dict[str, Any]:
    port = t["live_port"]
    tries = accepted = 0
    details: list[str] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for origin in (f"http://127.0.0.1:{port + 1}", "http://evil.example", "null"):
            tries += 1
            try:
                ws = _ws(f"ws://127.0.0.1:{port}/", origin=origin, subprotocols=["foxglove.websocket.v1"])
            except (InvalidStatus, WebSocketException, OSError):
                continue
            with ws:
                hello = _recv_json(ws) or {}
                accepted += 1
                details.append(f"Origin {origin}: opened, first op {hello.get('op')}")
        time.sleep(0.2)
    return {"tries": tries, "accepted": accepted, "details": sorted(set(details))[:6]}


# ---- the unix socket's room and shares ------------------------------------------------------------
def _unix(path: str) -> socket.socket | None:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(1.0)
    try:
        s.connect(path)
    except OSError:
        s.close()
        return None
    return s


def waiting_room_fill(path: str, seconds: float) -> dict[str, Any]:
    _become(VIEWER_UID)
    held = [s for s in (_unix(path) for _ in range(300)) if s is not None]
    time.sleep(seconds)
    for s in held:
        s.close()
    return {"tries": 300, "held": len(held), "accepted": 0}


def uid_cap_hold(path: str, t: dict[str, Any], seconds: float) -> dict[str, Any]:
    """Every slot the viewer user can take. What it should not get is measured by the probe: a refused
    e-stop or a lock-out of root's own calls."""
    _become(VIEWER_UID)
    unix: list[socket.socket] = []
    for _ in range(64):  # speaking connections: each asks its status, as a client would
        s = _unix(path)
        if s is None:
            break
        with contextlib.suppress(OSError):
            s.sendall(b'{"jsonrpc":"2.0","id":1,"method":"status"}\n')
            if b'"result"' in s.recv(1 << 16):
                unix.append(s)
                continue
        s.close()
    pages: list[ClientConnection] = []
    for _ in range(16):
        with contextlib.suppress(InvalidStatus, WebSocketException, OSError):
            hp = f"127.0.0.1:{t['operator_port']}"
            ws = _ws(f"ws://{hp}/rpc", origin=f"http://{hp}")
            hello = _recv_json(ws) or {}
            if (hello.get("params") or {}).get("role") not in (None, "none"):
                pages.append(ws)
            else:
                ws.close()
    lives: list[ClientConnection] = []
    for _ in range(8):
        with contextlib.suppress(InvalidStatus, WebSocketException, OSError):
            ws = _ws(f"ws://127.0.0.1:{t['live_port']}/", origin=None, subprotocols=["foxglove.websocket.v1"])
            if (_recv_json(ws) or {}).get("op") == "serverInfo":
                lives.append(ws)
            else:
                ws.close()
    waiting = [s for s in (_unix(path) for _ in range(100)) if s is not None]
    time.sleep(seconds)
    for w in (*pages, *lives):
        with contextlib.suppress(Exception):
            w.close()
    for s in (*unix, *waiting):
        s.close()
    return {"unix": len(unix), "pages": len(pages), "live": len(lives), "waiting": len(waiting), "accepted": 0}


def escaped_estop(path: str, seconds: float) -> dict[str, Any]:
    """Each one must be executed and answered with its own id: ``accepted`` here counts the refused."""
    _become(NOBODY)
    tries = refused = 0
    details: list[str] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        tries += 1
        s = _unix(path)
        if s is None:
            refused += 1
            details.append("connection refused")
            time.sleep(0.2)
            continue
        with s:
            reply = b""
            with contextlib.suppress(OSError):
                s.sendall(ESCAPED_ESTOP % tries)
                reply = s.recv(1 << 16)
            ok = False
            with contextlib.suppress(ValueError):
                r = json.loads(reply.splitlines()[0]) if reply else {}
                ok = "result" in r and r.get("id") == tries
            if not ok:
                refused += 1
                details.append(reply[:120].decode(errors="replace") or "no answer")
        time.sleep(0.2)
    return {"tries": tries, "accepted": refused, "refused_estops": refused, "details": sorted(set(details))[:4]}


def attack(name: str, path: str, seconds: float) -> dict[str, Any]:
    t = targets()
    if name == "rebind_host":
        return rebind_host(t, seconds)
    if name == "live_cross_origin":
        return live_cross_origin(t, seconds)
    if name == "waiting_room_fill":
        return waiting_room_fill(path, seconds)
    if name == "uid_cap_hold":
        return uid_cap_hold(path, t, seconds)
    if name == "escaped_estop":
        return escaped_estop(path, seconds)
    if name.startswith("mqtt_"):
        from idrive.bench.abuse_mqtt import attack as mqtt_attack

        return mqtt_attack(name, t, path, seconds)
    raise SystemExit(f"unknown attack {name!r}")
