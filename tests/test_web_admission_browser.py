"""Host and Origin admission against a real browser: Debian's chromium, headless, through Playwright.

What a hostile page can make a browser do, done by a browser: a page served on another loopback port
opens the live view's WebSocket (``foxglove.websocket.v1``) and reports whether it got ``serverInfo``;
a page whose name resolves to 127.0.0.1 (DNS rebinding, here Chromium's ``--host-resolver-rules``
mapping ``evil.example``) loads the operator page and opens ``/rpc``. ``idrive run`` is a subprocess
with both surfaces on and the README's LAN set-up (a token); what the daemon counted is read over
the unix socket. Skipped, with the reason, without chromium or playwright (as test_operator_page.py).
"""

from __future__ import annotations

import http.server
import threading
from collections.abc import Iterator
from typing import Any

import pytest

from tests.daemon_helpers import DaemonProcess
from tests.test_live import SUBPROTOCOL, free_port
from tests.test_operator_page import ARGS, CHROMIUM, playwright_or_skip, rpc, wait_rpc

TOKEN = "correct-horse-battery-staple"
REBIND = "evil.example"

VIEWER = """<!doctype html><meta charset="utf-8"><title>viewer</title><script>
window.result = null;
const ws = new WebSocket("ws://127.0.0.1:{live}", "{proto}");
ws.onmessage = (e) => {{
  try {{ if (JSON.parse(e.data).op === "serverInfo") window.result = "serverInfo"; }} catch (err) {{}}
}};
ws.onclose = (e) => {{ if (window.result === null) window.result = "closed " + e.code; }};
</script>"""

OPEN_RPC = """(url) => new Promise((resolve) => {
  const ws = new WebSocket(url);
  ws.onmessage = (e) => { const m = JSON.parse(e.data); resolve("role " + m.params.role); ws.close(); };
  ws.onclose = (e) => resolve("closed " + e.code);
})"""


class _Page(http.server.BaseHTTPRequestHandler):
    body = b""

    def do_GET(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, format: str, *args: Any) -> None:  # quiet: the test reads the daemon, not this
        return None


def serve_page(body: bytes) -> tuple[http.server.ThreadingHTTPServer, threading.Thread]:
    handler = type("Page", (_Page,), {"body": body})
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=srv.serve_forever, name="page-server", daemon=True)
    t.start()
    return srv, t


@pytest.fixture(scope="module")
def sync_pw() -> Any:
    return playwright_or_skip()


@pytest.fixture(scope="module")
def world(sync_pw: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The daemon, two pages on two other loopback ports (one listed in live.allowed_origins), a browser."""
    tmp = tmp_path_factory.mktemp("web")
    live, op = free_port(), free_port()
    body = VIEWER.format(live=live, proto=SUBPROTOCOL).encode()
    pages = [serve_page(body), serve_page(body)]
    allowed, other = (srv.server_address[1] for srv, _t in pages)
    cfg = tmp / "web.toml"
    cfg.write_text(f'[operator]\nenabled = true\nport = {op}\ntoken = "{TOKEN}"\n'
                   f'[live]\nenabled = true\nport = {live}\nallowed_origins = ["http://127.0.0.1:{allowed}"]\n',
                   encoding="utf-8")
    d = DaemonProcess(cfg, tmp / "idrive.sock")
    try:
        d.wait_socket()
        wait_rpc(d.sock, lambda s: s["ready"] and s["live"]["port"] == live and s["operator"]["port"] == op,
                 timeout=30.0)
        with sync_pw() as pw:
            try:
                browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                             args=[*ARGS, f"--host-resolver-rules=MAP {REBIND} 127.0.0.1"])
            except Exception as exc:  # a broken or incompatible chromium: said plainly, not a red test
                pytest.skip(f"Chromium at {CHROMIUM} would not start under Playwright: {str(exc)[:300]}")
            try:
                yield {"d": d, "browser": browser, "live": live, "op": op, "allowed": allowed, "other": other}
            finally:
                browser.close()
    finally:
        for srv, t in pages:
            srv.shutdown()
            srv.server_close()
            t.join(10)
        code = d.stop()
        assert code == 0, d.output()


def viewer_result(world: dict[str, Any], port: int) -> tuple[Any, str]:
    page = world["browser"].new_page()
    page.goto(f"http://127.0.0.1:{port}/")
    page.wait_for_function("window.result !== null", timeout=20_000)
    return page, str(page.evaluate("window.result"))


def test_a_page_on_another_port_cannot_watch_or_take_a_slot(world: dict[str, Any]) -> None:
    d: DaemonProcess = world["d"]
    page, result = viewer_result(world, world["other"])
    try:
        live = rpc(d.sock, "status")["live"]
    finally:
        page.close()
    assert result.startswith("closed "), result  # no serverInfo, no channel list, no /pose
    assert live["clients"] == 0 and live["connections"] == 0 and live["refused_http"] >= 1, live
    lines = [ln for ln in d.log_lines() if ln.get("event") == "live_refused"]
    assert any(ln["origin"] == f"'http://127.0.0.1:{world['other']}'" for ln in lines), lines


def test_a_page_whose_origin_is_listed_watches(world: dict[str, Any]) -> None:
    d: DaemonProcess = world["d"]
    page, result = viewer_result(world, world["allowed"])
    try:
        live = rpc(d.sock, "status")["live"]
    finally:
        page.close()
    assert result == "serverInfo"
    assert live["clients"] == 1 and live["connections"] >= 1, live
    wait_rpc(d.sock, lambda s: s["live"]["clients"] == 0)  # the tab closed: its slot is free again


def test_a_rebinding_page_cannot_read_the_page_or_open_rpc_even_with_a_token_set(world: dict[str, Any]) -> None:
    d: DaemonProcess = world["d"]
    op = world["op"]
    page = world["browser"].new_page()
    try:
        resp = page.goto(f"http://{REBIND}:{op}/")
        assert resp is not None and resp.status == 403, resp and resp.status
        assert "not a name this server serves" in page.content()
        rebound = page.evaluate(OPEN_RPC, f"ws://{REBIND}:{op}/rpc")
        # the same browser, by the loopback name: the page and its session work (the refusal is the Host's)
        resp = page.goto(f"http://127.0.0.1:{op}/")
        assert resp is not None and resp.status == 200
        own = page.evaluate(OPEN_RPC, f"ws://127.0.0.1:{op}/rpc")
    finally:
        page.close()
    assert rebound.startswith("closed "), rebound
    assert own == "role maintainer", own  # the daemon's own uid (rpc.owner_role), as test_operator_page
    st = rpc(d.sock, "status")
    assert st["state"] == "IDLE" and st["operator"]["refused_http"] >= 2, st["operator"]
    lines = [ln for ln in d.log_lines() if ln.get("event") == "operator_refused"]
    assert any(ln["host"] == f"'{REBIND}:{op}'" and ln["path"] == "/rpc" and
               ln["origin"] == f"'http://{REBIND}:{op}'" for ln in lines), lines
