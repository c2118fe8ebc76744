"""The daemon records by default: ``$STATE_DIRECTORY/recordings`` under systemd, else
``$XDG_STATE_HOME/idrive/recordings`` (~/.local/state); ``daemon.log_dir = ""`` turns it off."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path
from typing import Any

import pytest

from idrive.config import ROOT, load_config
from idrive.daemon.ctl import Client, CtlError
from idrive.daemon.service import Daemon, default_log_dir
from idrive.review.logs import check
from tests.daemon_helpers import DaemonProcess, run_in_process, sim_cfg


def test_the_default_directory_follows_systemd_then_xdg_then_home(tmp_path: Path) -> None:
    assert default_log_dir({"STATE_DIRECTORY": "/var/lib/idrive:/var/lib/idrive/recordings",
                            "XDG_STATE_HOME": "/x", "HOME": "/h"}) == Path("/var/lib/idrive/recordings")
    assert default_log_dir({"XDG_STATE_HOME": "/x/state", "HOME": "/h"}) == Path("/x/state/idrive/recordings")
    # the XDG spec: a relative XDG_STATE_HOME is invalid and ignored
    assert default_log_dir({"XDG_STATE_HOME": "rel", "HOME": "/h"}) == Path("/h/.local/state/idrive/recordings")
    assert default_log_dir({}) is None


def test_the_systemd_unit_makes_the_default_directory() -> None:
    unit = (ROOT / "systemd" / "idrive.service").read_text(encoding="utf-8")
    dirs = re.search(r"^StateDirectory=(.*)$", unit, re.M)
    assert dirs is not None and "idrive/recordings" in dirs.group(1).split()
    env = {"STATE_DIRECTORY": ":".join(f"/var/lib/{d}" for d in dirs.group(1).split())}  # as systemd sets it
    assert default_log_dir(env) == Path("/var/lib/idrive/recordings")
    assert load_config(ROOT / "configs" / "tablet.toml").daemon.log_dir is None  # the tablet uses the default


def _status_and_rotate(sock: Path) -> Any:
    async def scenario(d: Daemon) -> dict[str, Any]:
        c = await Client.connect(sock)
        st = await c.call("status")
        try:
            rotated: Any = await c.call("log.rotate")
        except CtlError as exc:
            rotated = exc.message
        await c.close()
        return {"recorder": st["recorder"], "rotated": rotated}

    return scenario


def test_an_unset_log_dir_records_under_xdg_state_home(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    state = tmp_path / "state"
    out = run_in_process(sim_cfg(), sock, _status_and_rotate(sock), env={"XDG_STATE_HOME": str(state)})
    files = sorted((state / "idrive" / "recordings").glob("*.mcap"))
    assert len(files) == 2  # log.rotate closed the first and opened a second
    assert out["rotated"]["closed"] == str(files[0]) and all(check(f)["ok"] for f in files)


def test_an_empty_log_dir_records_nothing(tmp_path: Path) -> None:
    sock = tmp_path / "d.sock"
    state = tmp_path / "state"
    out = run_in_process(sim_cfg(**{"daemon.log_dir": ""}), sock, _status_and_rotate(sock),
                         env={"XDG_STATE_HOME": str(state), "HOME": str(tmp_path)})
    assert out["recorder"] == "none" and "recording is off" in out["rotated"]
    assert not state.exists() and not (tmp_path / ".local").exists()


def test_idrive_run_on_the_default_config_records(tmp_path: Path) -> None:
    state = tmp_path / "state"
    daemon = DaemonProcess(ROOT / "configs" / "sim.toml", tmp_path / "d.sock", env={"XDG_STATE_HOME": str(state)})
    try:
        daemon.wait_socket()

        async def status() -> dict[str, Any]:
            for _ in range(400):  # ready, and the first file written (the writer thread's first flush)
                c = await Client.connect(tmp_path / "d.sock")
                st: dict[str, Any] = await c.call("status")
                await c.close()
                if st["ready"] and st["recorder"] != "none":
                    return st
                await asyncio.sleep(0.05)
            raise AssertionError(f"no recording within 20 s: {st}")

        st = asyncio.run(status())
    finally:
        code = daemon.stop()
    assert code == 0, daemon.output()
    assert st["recorder"] == "recording"
    files = list((state / "idrive" / "recordings").glob("*.mcap"))
    assert len(files) == 1 and check(files[0])["ok"] and check(files[0])["messages"] > 10
    events = [ln.get("event") for ln in daemon.log_lines()]
    assert "recording" in events


@pytest.mark.parametrize("value", ["", None])
def test_the_config_takes_an_empty_log_dir_as_off_and_none_as_the_default(value: str | None) -> None:
    cfg = sim_cfg(**({"daemon.log_dir": value} if value is not None else {}))
    assert cfg.daemon.log_dir == value
