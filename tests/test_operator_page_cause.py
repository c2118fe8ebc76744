"""The operator page says why the robot is paused: a lease that ran out leaves no reason on the machine
and no failsafe level, so the Faults pane showed "none" beside PAUSED; it shows the status's
``pause_cause`` now. In Debian's chromium, headless, through Playwright (skipped without them)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from idrive.daemon.ctl import Client
from tests.daemon_helpers import DaemonProcess
from tests.test_live import free_port
from tests.test_operator_page import ARGS, CHROMIUM, playwright_or_skip


@pytest.fixture
def page_daemon(tmp_path: Path) -> Iterator[tuple[DaemonProcess, int]]:
    playwright_or_skip()
    port = free_port()
    cfg = tmp_path / "page.toml"
    cfg.write_text(f'[daemon]\nlog_dir = ""\n\n[operator]\nenabled = true\nport = {port}\n', encoding="utf-8")
    d = DaemonProcess(cfg, tmp_path / "idrive.sock")
    try:
        d.wait_socket()
        yield d, port
    finally:
        assert d.stop() == 0, d.output()


def _paused_by_a_lapsed_lease(sock: Path) -> dict[str, Any]:
    async def go() -> dict[str, Any]:
        for _ in range(400):
            c = await Client.connect(sock)
            st = await c.call("status")
            if st["ready"]:
                break
            await c.close()
            await asyncio.sleep(0.05)
        await c.call("maneuver.straight", {"cycles": 2})
        await c.close()  # gone: the lease runs out and the daemon pauses the motion
        t0 = time.monotonic()
        while True:
            c = await Client.connect(sock)
            st = await c.call("status")
            await c.close()
            if st["state"] == "PAUSED":
                return dict(st)
            assert time.monotonic() - t0 < 30, st
            await asyncio.sleep(0.1)

    return asyncio.run(go())


def test_the_page_shows_why_the_robot_is_paused(page_daemon: tuple[DaemonProcess, int]) -> None:
    from playwright.sync_api import expect, sync_playwright

    d, port = page_daemon
    st = _paused_by_a_lapsed_lease(d.sock)
    assert st["reasons"] == [] and st["pause_cause"]["cause"] == "lease_expired"
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{port}/")
            expect(page.locator("#state")).to_have_text("PAUSED", timeout=20_000)
            expect(page.locator("#faults li", has_text="paused: lease_expired — lease expired")).to_be_visible()
        finally:
            browser.close()
