"""The operator page in a real browser: Debian's chromium, headless, driven by Playwright.

``idrive run`` as a subprocess on the sim config, on real time as on the tablet (the control loop
on its own thread); the simulated robot's physics are sped up (a full stroke in ~2.5 s, an actuator
move in ~0.3 s), so a cycle of ``configs/missions/demo.toml`` takes seconds, not 70 s. The browser
starts the mission, watches the state, the cycle and the track change, presses the e-stop, and the
robot's standstill is checked over the unix socket, not on the page.

Playwright's own browsers are never downloaded: ``executable_path`` is Debian's ``/usr/bin/chromium``
(``make test`` installs it when it can); without it, or without the ``playwright`` package, the test
is skipped and says why. The screenshots go to ``test-artifacts/`` (ignored by git): among them
``operator-page-1024x600.png``, ``-1280x800.png`` and ``-800x1280.png``, taken after the e-stop with a
mission chosen and the Missions list scrolled, where Battery, Faults (the e-stop's reason) and the STOP
button are asserted whole on the screen, not only pictured.

A second test drives the page against a daemon played inside the browser (Playwright's WebSocket
route, the page's clock under the test's hand): what it shows before the first status, when the
status stops and when the link drops, and a stopped mission's figures with the cause of the stop.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from idrive.daemon.ctl import Client
from idrive.daemon.operator import CSP, load_static
from tests.daemon_helpers import ROOT, DaemonProcess
from tests.test_live import free_port

CHROMIUM = os.environ.get("IDRIVE_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = ROOT / "test-artifacts"
FAST = """
[sim]
slide_speed_mps = 0.5
slide_accel_mps2 = 4.0
actuator_speed_mmps = 400.0
"""


def playwright_or_skip() -> Any:
    """Playwright's sync entry point, or a skip that says what is missing (before a daemon is started)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[test]')")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"no Chromium at {CHROMIUM} (Debian: apt-get install chromium; or set IDRIVE_CHROMIUM)")
    return sync_playwright


@pytest.fixture
def sync_pw() -> Any:
    return playwright_or_skip()


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[tuple[DaemonProcess, int]]:
    port = free_port()
    cfg = tmp_path / "page.toml"
    cfg.write_text(FAST + f"\n[operator]\nenabled = true\nport = {port}\n", encoding="utf-8")
    d = DaemonProcess(cfg, tmp_path / "idrive.sock")
    try:
        d.wait_socket()
        yield d, port
    finally:
        code = d.stop()
        assert code == 0, d.output()


def rpc(sock: Path, method: str, params: dict[str, Any] | None = None) -> Any:
    """One call over the unix socket, on a thread of its own: Playwright's sync API holds this
    thread's event loop."""

    async def go() -> Any:
        c = await Client.connect(sock)
        try:
            return await c.call(method, params or {})
        finally:
            await c.close()

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, go()).result(30)


def wait_rpc(sock: Path, pred: Any, timeout: float = 20.0) -> dict[str, Any]:
    t0 = time.monotonic()
    while True:
        st = rpc(sock, "status")
        if pred(st):
            return dict(st)
        assert time.monotonic() - t0 < timeout, f"timed out; last status {st}"
        time.sleep(0.05)


TABLETS = ((1024, 600), (1280, 800), (800, 1280))  # a 7" landscape tablet, a 10" one, the 10" in portrait


def inside(box: dict[str, float] | None, w: int, h: int) -> bool:
    """The whole of an element's box on the screen (a box clipped by the viewport's edge is not)."""
    return (box is not None and box["width"] > 0 and box["height"] > 0 and box["x"] >= 0 and box["y"] >= 0
            and box["x"] + box["width"] <= w + 0.5 and box["y"] + box["height"] <= h + 0.5)


def check_panes_in_view(page: Any, w: int, h: int, fault: str) -> dict[str, Any]:
    """At one tablet size: choose the last mission (Playwright scrolls it into view first, as a finger
    would drag to it), scroll the Missions list to its end, then Battery, Faults with ``fault`` in it, the
    state and the STOP button must all be whole on the screen, and the page itself unscrolled."""
    page.set_viewport_size({"width": w, "height": h})
    last = page.locator("#missions button").last
    last.click()
    assert last.get_attribute("aria-pressed") == "true"
    page.locator("#missions").hover()
    page.mouse.wheel(0, 3000)
    page.wait_for_function("() => { const e = document.getElementById('missions');"
                           " return e.scrollTop + e.clientHeight >= e.scrollHeight - 1; }", timeout=5_000)
    geo = page.evaluate("""() => {
        const m = document.getElementById('missions'), side = document.getElementById('side');
        return {scrollY: window.scrollY, doc: document.scrollingElement.scrollTop, side: side.scrollTop,
                main: document.querySelector('main').scrollTop, list: m.clientHeight, listFull: m.scrollHeight,
                listTop: m.scrollTop};
    }""")
    page.screenshot(path=str(ARTIFACTS / f"operator-page-{w}x{h}.png"))  # before the checks: kept when one fails
    assert geo["scrollY"] == 0 and geo["doc"] == 0 and geo["side"] == 0 and geo["main"] == 0, (w, h, geo)
    boxes = {sel: page.locator(sel).bounding_box() for sel in ("#state", "#battery", "#soc", "#faults-pane", "#estop")}
    boxes["fault"] = page.locator("#faults li", has_text=fault).first.bounding_box()
    boxes["chosen"] = last.bounding_box()
    out = [k for k, b in boxes.items() if not inside(b, w, h)]
    assert not out, (w, h, out, boxes)
    assert geo["list"] >= 64, (w, h, geo)  # room for a whole mission button: a target, not a sliver
    return geo


def test_operator_page_runs_demo_estops_and_resets(sync_pw: Any, daemon: tuple[DaemonProcess, int]) -> None:
    from playwright.sync_api import expect

    sync_playwright = sync_pw

    d, port = daemon
    wait_rpc(d.sock, lambda s: s["ready"])
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as pw:
        try:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        except Exception as exc:  # a broken or incompatible chromium: said plainly, not a red test
            pytest.skip(f"Chromium at {CHROMIUM} would not start under Playwright: {str(exc)[:300]}")
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"http://127.0.0.1:{port}/")
            expect(page.locator("#conn")).to_contain_text("maintainer", timeout=10_000)  # our uid: rpc.owner_role
            expect(page.locator("#state")).to_have_text("IDLE", timeout=10_000)

            # the STOP button is whole on the screen, whatever the tablet's size and orientation
            for w, h in ((1280, 800), (1024, 600), (800, 1280), (600, 900)):
                page.set_viewport_size({"width": w, "height": h})
                box = page.locator("#estop").bounding_box()
                assert box is not None and box["width"] >= 200 and box["height"] >= 120, (w, h, box)
                assert box["x"] >= 0 and box["y"] >= 0 and box["x"] + box["width"] <= w, (w, h, box)
                assert box["y"] + box["height"] <= h, (w, h, box)
            page.set_viewport_size({"width": 1280, "height": 800})

            page.click("#missions button[data-file='demo.toml']")
            page.click("#start")
            expect(page.locator("#state")).to_have_text("RUNNING", timeout=5_000)
            expect(page.locator("#mission")).to_have_text("demo")
            expect(page.locator("#maneuver")).to_have_text("straight")
            expect(page.locator("#cycle")).to_have_text("0")
            st = rpc(d.sock, "status")
            assert st["state"] == "RUNNING" and st["mission"] == "demo"
            x0, y0 = st["x_m"], st["y_m"]
            points0 = int(page.get_attribute("#plan", "data-points") or 0)

            # a whole cycle: the page's cycle counter and its track follow the robot
            expect(page.locator("#cycle")).to_have_text("1", timeout=30_000)
            expect(page.locator("#phase")).not_to_have_text("none")
            span = float(page.get_attribute("#plan", "data-span") or 0)
            points1 = int(page.get_attribute("#plan", "data-points") or 0)
            st = rpc(d.sock, "status")
            moved = ((st["x_m"] - x0) ** 2 + (st["y_m"] - y0) ** 2) ** 0.5
            assert st["cycle"] >= 1 and moved > 0.5, st
            # a new point per cm moved, as often as telemetry comes: fewer on a loaded machine
            assert points1 >= points0 + 5, (points0, points1)
            assert span > 0.5 and abs(span - moved) < 0.5, (span, moved)
            page.screenshot(path=str(ARTIFACTS / "operator-page-running.png"))

            # the e-stop: ESTOP on the page within 500 ms, and the robot stopped, as the daemon says
            t0 = time.monotonic()
            page.click("#estop")
            expect(page.locator("#state")).to_have_text("ESTOP", timeout=500)
            seen_ms = 1e3 * (time.monotonic() - t0)
            stopped = wait_rpc(d.sock, lambda s: s["slide_speed_mps"] == 0.0, timeout=2.0)
            time.sleep(0.5)
            later = rpc(d.sock, "status")
            assert stopped["state"] == "ESTOP" and stopped["reasons"] == ["e-stop (operator page)"]
            assert later["state"] == "ESTOP" and later["slide_speed_mps"] == 0.0
            assert abs(later["slide_m"] - stopped["slide_m"]) < 1e-3, (stopped["slide_m"], later["slide_m"])
            expect(page.locator("#reset")).to_be_enabled()
            expect(page.locator("#start")).to_be_disabled()
            page.screenshot(path=str(ARTIFACTS / "operator-page-estop.png"))

            # the stopped mission's figures stay, marked stopped, with the cause (status has no mission now)
            assert later["mission"] is None
            expect(page.locator("#mission")).to_have_text("demo")
            expect(page.locator("#last-tag")).to_have_text("STOPPED")
            expect(page.locator("#last-why")).to_contain_text("e-stop (operator page)")
            stop = later.get("last_stop") or {}
            if "cycle" in stop:  # the daemon's own record of the stop, when it gives one
                expect(page.locator("#cycle")).to_have_text(str(stop["cycle"]))
                expect(page.locator("#step")).to_have_text(f"{stop['step'] + 1} / 3")
            else:
                expect(page.locator("#step")).to_contain_text("/ 3")

            # Battery, Faults (the e-stop's reason) and STOP whole on every tablet, the Missions list scrolled
            lists = {f"{w}x{h}": check_panes_in_view(page, w, h, "e-stop (operator page)") for w, h in TABLETS}
            # on the small tablet the list overflows its pane: the scroll above was real, and stayed inside it
            assert lists["1024x600"]["listFull"] > lists["1024x600"]["list"], lists
            assert lists["1024x600"]["listTop"] > 0, lists
            page.set_viewport_size({"width": 1280, "height": 800})
            page.click("#missions button[data-file='demo.toml']")

            # reset: behind a confirmation; the STOP button is not covered by it; cancelling changes nothing
            page.click("#reset")
            expect(page.locator("#reset-dialog")).to_be_visible()
            page.click("#estop", timeout=2_000)  # fails if the dialog (or its veil) covers the button
            expect(page.locator("#message")).to_contain_text("E-STOP: ESTOP", timeout=2_000)
            page.click("#reset-cancel")
            time.sleep(0.3)
            assert rpc(d.sock, "status")["state"] == "ESTOP"
            page.click("#reset")
            page.click("#reset-confirm")
            expect(page.locator("#state")).to_have_text("IDLE", timeout=5_000)
            assert rpc(d.sock, "status")["state"] == "IDLE"
            # the reset does not wipe the last mission: it is still there, still marked stopped
            expect(page.locator("#mission")).to_have_text("demo")
            expect(page.locator("#last-tag")).to_have_text("STOPPED")
            shot = ARTIFACTS / "operator-page.png"
            page.screenshot(path=str(shot))
            assert errors == [], errors
        finally:
            browser.close()
    assert shot.stat().st_size > 10_000
    print(f"\noperator page: ESTOP seen {seen_ms:.0f} ms after the press; screenshots in {ARTIFACTS}")


# ---- the page against a daemon it cannot tell from the real one: what it shows, step by step -------------
ORIGIN = "http://robot.test"  # never resolved: the files and /rpc are both answered inside the browser


def fake_status(**over: Any) -> dict[str, Any]:
    """A ``status`` result with the fields the page reads (the daemon's, trimmed)."""
    st: dict[str, Any] = {
        "state": "IDLE", "phase": "none", "step": 0, "cycle": 0, "reasons": [], "ready": True, "mission": None,
        "steps": 0, "maneuver": None, "leg": None, "row": None, "rows": [], "x_m": 1.0, "y_m": 2.0,
        "heading_deg": 0.0, "power_w": 20.0, "energy_wh": 0.5, "failsafe": "none", "recorder": "up",
        "recorder_reason": "", "power": {"soc": 0.9, "volts": 25.1, "autonomy_h": 7.5, "autonomy_cycles": 3000.0},
        "pause_cause": None, "last_stop": None}
    st.update(over)
    return st


class FakeDaemon:
    """The daemon's end of ``/rpc``: the ``session`` notification when told to, then answers; ``status``
    only once ``self.status`` is set and while not ``muted`` (a control loop that does not answer)."""

    def __init__(self) -> None:
        self.status: dict[str, Any] | None = None
        self.muted = False
        self.greet = False
        self.links: list[Any] = []
        self.asked = 0

    def route(self, ws: Any) -> None:
        self.links.append(ws)
        ws.on_message(lambda raw: self.answer(ws, raw))
        if self.greet:
            self.hello()

    def hello(self) -> None:
        self.links[-1].send(json.dumps({"jsonrpc": "2.0", "method": "session",
                                        "params": {"role": "operator", "why": "test", "client": 7}}))

    def answer(self, ws: Any, raw: str | bytes) -> None:
        msg = json.loads(raw)
        result: Any = {}
        if msg["method"] == "status":
            self.asked += 1
            if self.status is None or self.muted:
                return
            result = self.status
        elif msg["method"] == "mission.list":
            result = {"dir": "", "errors": [], "missions": [{"file": f"{n}.toml", "name": n, "summary": "row 5 m",
                                                             "steps": [], "rows": []} for n in ("row", "headland")]}
        ws.send(json.dumps({"jsonrpc": "2.0", "id": msg["id"], "result": result}))


def test_operator_page_says_it_waits_and_why_it_stopped(sync_pw: Any) -> None:
    """Before the first status, when the status stops and when the link drops, the page says it is waiting
    for the robot (a bare "—" said nothing); a stopped mission's figures stay, marked, with the cause of the
    stop or the pause when status gives one, and without it (an older daemon) nothing breaks."""
    from playwright.sync_api import expect

    files = load_static()
    fake = FakeDaemon()
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_pw() as pw:
        try:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        except Exception as exc:
            pytest.skip(f"Chromium at {CHROMIUM} would not start under Playwright: {str(exc)[:300]}")
        try:
            page = browser.new_page(viewport={"width": 1024, "height": 600})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))

            def serve(route: Any) -> None:
                path = route.request.url[len(ORIGIN):].split("?")[0]
                body, ctype = files.get(path, (b"not found\n", "text/plain"))
                route.fulfill(status=200 if path in files else 404, body=body, content_type=ctype,
                              headers={"Content-Security-Policy": CSP})

            page.route(f"{ORIGIN}/**", serve)
            page.route_web_socket(f"{ORIGIN.replace('http', 'ws')}/rpc", fake.route)
            page.clock.install()  # the page's poll, timeouts and reconnect run when the test says
            page.goto(f"{ORIGIN}/")
            state, last = page.locator("#state"), page.locator("#last")

            # connected, no session yet; then a session, but the status does not come: waiting, said so
            expect(state).to_have_text("waiting for the robot…")
            expect(page.locator("#faults")).to_contain_text("not known")
            fake.hello()
            expect(page.locator("#missions button")).to_have_count(2)
            page.clock.run_for(2_000)
            assert fake.asked >= 4, fake.asked
            expect(state).to_have_text("waiting for the robot…")
            expect(state).to_have_class("state state-waiting")
            expect(page.locator("#start")).to_be_disabled()
            page.screenshot(path=str(ARTIFACTS / "operator-page-waiting.png"))

            fake.status = fake_status()
            page.clock.run_for(600)
            expect(state).to_have_text("IDLE")
            expect(page.locator("#faults")).to_have_text("none")
            expect(last).to_be_hidden()
            page.click("#missions button[data-file='row.toml']")
            expect(page.locator("#start")).to_be_enabled()

            # a mission runs, then an e-stop: status has no mission any more, the page keeps its figures
            fake.status = fake_status(state="RUNNING", phase="expanding", mission="row", step=1, steps=2, cycle=3,
                                      maneuver="row", row=0)
            page.clock.run_for(600)
            expect(page.locator("#mission")).to_have_text("row")
            expect(page.locator("#cycle")).to_have_text("3")
            fake.status = fake_status(state="ESTOP", reasons=["e-stop (robot button)"], last_stop={
                "state": "ESTOP", "cause": "estop", "reason": "e-stop (robot button)", "source": "estop_input",
                "at": 12.5, "step": 1, "cycle": 4})
            page.clock.run_for(600)
            expect(state).to_have_text("ESTOP")
            expect(page.locator("#mission")).to_have_text("row")
            expect(page.locator("#step")).to_have_text("2 / 2")
            expect(page.locator("#cycle")).to_have_text("4")  # the stop's own cycle, newer than the last poll's
            expect(page.locator("#last-tag")).to_have_text("STOPPED")
            expect(page.locator("#last-why")).to_have_text("e-stop (robot button)")
            expect(page.locator("#facts")).to_have_class(re.compile(r"\bwas\b"))  # the figures boxed off as past
            expect(page.locator("#faults")).to_contain_text("ESTOP: e-stop (robot button)")

            # an older daemon: no last_stop, no pause_cause at all; the figures stay, the cause is not invented
            old = fake_status()
            del old["last_stop"], old["pause_cause"]
            fake.status = old
            page.clock.run_for(600)
            expect(state).to_have_text("IDLE")
            expect(page.locator("#mission")).to_have_text("row")
            expect(page.locator("#last-tag")).to_have_text("STOPPED")
            expect(page.locator("#last-why")).to_have_text("cause not reported")

            # a new start clears the mark; a pause by a lease that ran out says so; a mission done says done
            fake.status = fake_status(state="RUNNING", phase="contracting", mission="headland", step=0, steps=3,
                                      cycle=0, maneuver="headland", leg="turn")
            page.clock.run_for(600)
            expect(last).to_be_hidden()
            expect(page.locator("#mission")).to_have_text("headland")
            expect(page.locator("#maneuver")).to_have_text("headland: turn")
            fake.status = fake_status(state="PAUSED", phase="contracting", mission="headland", step=0, steps=3,
                                      cycle=2, maneuver="headland", pause_cause={
                                          "state": "PAUSED", "cause": "lease_expired", "source": "lease",
                                          "reason": "client 3's lease ran out", "at": 30.0, "step": 0, "cycle": 2})
            page.clock.run_for(600)
            expect(page.locator("#last-tag")).to_have_text("PAUSED")
            expect(page.locator("#last-why")).to_have_text("lease expired — client 3's lease ran out")
            expect(page.locator("#mission")).to_have_text("headland")
            fake.status = fake_status(last_stop={"state": "IDLE", "cause": "done", "reason": "", "source": "",
                                                 "at": 60.0, "step": 2, "cycle": 9})
            page.clock.run_for(600)
            expect(page.locator("#last-tag")).to_have_text("DONE")
            expect(page.locator("#last-why")).to_have_text("mission done")
            expect(page.locator("#step")).to_have_text("3 / 3")
            # an e-stop from IDLE (no step): stopped and why, but not pinned on the finished mission
            fake.status = fake_status(state="ESTOP", reasons=["test stop"], last_stop={
                "state": "ESTOP", "cause": "estop", "reason": "test stop", "source": "rpc:4", "at": 70.0,
                "step": -1, "cycle": 0})
            page.clock.run_for(600)
            expect(page.locator("#last-why")).to_have_text("e-stop — test stop")
            expect(page.locator("#mission")).to_have_text("—")
            expect(page.locator("#step")).to_have_text("—")
            expect(page.locator("#facts")).not_to_have_class(re.compile(r"\bwas\b"))
            fake.status = fake_status()

            # the status stops coming on an open link: after 3 s the page says it is waiting again
            fake.muted = True
            page.clock.run_for(4_000)
            expect(state).to_have_text("waiting for the robot…")
            expect(page.locator("body")).to_have_class(re.compile(r"\bstale\b"))
            fake.muted = False
            page.clock.run_for(600)
            expect(state).to_have_text("IDLE")

            # the link drops: waiting, the last figures kept but greyed, no command offered; then back
            fake.greet = True
            fake.links[-1].close()
            expect(state).to_have_text("waiting for the robot…")
            expect(page.locator("body")).to_have_class(re.compile(r"\bstale\b"))
            expect(page.locator("#mission")).to_have_text("headland")
            expect(page.locator("#cycle")).to_have_text("9")  # where the mission ended, kept through it all
            expect(page.locator("#faults")).to_have_text("not known: no status")  # not "none"
            expect(page.locator("#start")).to_be_disabled()
            page.screenshot(path=str(ARTIFACTS / "operator-page-link-lost.png"))
            page.clock.run_for(1_500)  # the page reconnects after 1 s
            assert len(fake.links) == 2
            page.clock.run_for(600)
            expect(state).to_have_text("IDLE")
            expect(page.locator("body")).not_to_have_class(re.compile(r"\bstale\b"))
            expect(page.locator("#start")).to_be_enabled()  # the choice survived the reconnect
            expect(page.locator("#missions button[data-file='row.toml']")).to_have_attribute("aria-pressed", "true")
            page.screenshot(path=str(ARTIFACTS / "operator-page-done.png"))
            assert errors == [], errors
        finally:
            browser.close()
