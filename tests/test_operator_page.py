"""The operator page in a real browser (issue 16): Debian's chromium, headless, driven by Playwright.

``idrive run`` as a subprocess on the sim config, on real time as on the tablet (the control loop
on its own thread); the simulated robot's physics are sped up (a full stroke in ~2.5 s, an actuator
move in ~0.3 s), so a cycle of ``configs/missions/demo.toml`` takes seconds, not 70 s. The browser
starts the mission, watches the state, the cycle and the track change, presses the e-stop, and the
robot's standstill is checked over the unix socket, not on the page.

Playwright's own browsers are never downloaded: ``executable_path`` is Debian's ``/usr/bin/chromium``
(``make test`` installs it when it can); without it, or without the ``playwright`` package, the test
is skipped and says why. The screenshots go to ``test-artifacts/`` (ignored by git).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from idrive.daemon.ctl import Client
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


@pytest.fixture
def sync_pw() -> Any:
    """Playwright's sync entry point, or a skip that says what is missing (before a daemon is started)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[test]')")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"no Chromium at {CHROMIUM} (Debian: apt-get install chromium; or set IDRIVE_CHROMIUM)")
    return sync_playwright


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
            shot = ARTIFACTS / "operator-page.png"
            page.screenshot(path=str(shot))
            assert errors == [], errors
        finally:
            browser.close()
    assert shot.stat().st_size > 10_000
    print(f"\noperator page: ESTOP seen {seen_ms:.0f} ms after the press; screenshots in {ARTIFACTS}")
