"""``idrive ctl mission.start file=MISSION.toml`` starts a mission file, as the operator page can: ctl
reads and validates the file, and sends its own steps (and field); a bad file is exit 2 naming the
file and the field, before anything is sent."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from idrive.cli import main
from idrive.config import ROOT, load_config
from idrive.control.mission import load_mission
from idrive.daemon.ctl import Client, CtlError, mission_file, parse_params
from idrive.errors import Exit, read_toml
from tests.daemon_helpers import DaemonProcess, fast_config

MISSIONS = ROOT / "configs" / "missions"


@pytest.mark.parametrize("name", sorted(p.stem for p in MISSIONS.glob("*.toml")))
def test_a_mission_file_becomes_its_own_steps_and_field(name: str) -> None:
    path = MISSIONS / f"{name}.toml"
    data = read_toml(path)
    params = mission_file("mission.start", parse_params([f"file={path}"]))
    assert params["steps"] == data["steps"] and params.get("field") == data.get("field")
    assert params["name"] == data.get("name", name)
    assert set(params) <= {"name", "steps", "field"}
    load_mission(path, load_config(None).robot.stroke_m)  # and the daemon's stroke takes it too
    assert mission_file("mission.start", parse_params([f"file={path}", "name=mine"]))["name"] == "mine"


def _bad(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    return p


BAD = {
    "a heading of nothing": ('[[steps]]\nmaneuver = "turn"\ndirection = "left"\n', "steps.0.turn: give either cycles"),
    "a misspelt key": ('[[steps]]\nmaneuver = "straight"\ncycle = 2\n', "steps.0.straight.cycle: Extra inputs"),
    "rows without a field": ('[[steps]]\nmaneuver = "row"\nlength_m = 5.0\n', "steps.0 (row) needs a [field] table"),
    "not TOML": ("[[steps]\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_mission_file_is_exit_2_naming_the_field(case: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    text, message = BAD[case]
    path = _bad(tmp_path, text)
    # no daemon at this socket: the file is refused before any connection is tried
    code = main(["ctl", "--socket", str(tmp_path / "none.sock"), "mission.start", f"file={path}"])
    err = capsys.readouterr().err
    assert code == Exit.USAGE and f"{path}: " in err and message in err, err
    assert "cannot connect" not in err


def test_file_is_for_mission_start_only_and_not_beside_steps(tmp_path: Path) -> None:
    path = MISSIONS / "paper-straight.toml"
    with pytest.raises(CtlError, match=r"is for mission\.start, not maneuver\.straight") as exc:
        mission_file("maneuver.straight", {"file": str(path)})
    assert exc.value.exit_code == Exit.USAGE
    with pytest.raises(CtlError, match="not both"):
        mission_file("mission.start", {"file": str(path), "steps": []})
    with pytest.raises(CtlError, match="file not found"):
        mission_file("mission.start", {"file": str(tmp_path / "gone.toml")})


def test_ctl_starts_a_mission_file_on_the_daemon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sock = tmp_path / "d.sock"
    daemon = DaemonProcess(fast_config(tmp_path), sock)
    try:
        daemon.wait_socket()

        async def ready() -> None:
            for _ in range(400):
                c = await Client.connect(sock)
                st: dict[str, Any] = await c.call("status")
                await c.close()
                if st["ready"]:
                    return
                await asyncio.sleep(0.05)
            raise AssertionError("the daemon never became ready")

        asyncio.run(ready())
        capsys.readouterr()
        code = main(["ctl", "mission.start", "--socket", str(sock), f"file={MISSIONS / 'paper-straight.toml'}"])
        out, err = capsys.readouterr()
        assert code == Exit.OK, err
        assert json.loads(out)["mission"] == "paper-straight" and "lease ends now" in err
        assert main(["ctl", "--socket", str(sock), "status", "--compact"]) == Exit.OK
        st = json.loads(capsys.readouterr().out)
        assert st["mission"] == "paper-straight" and st["maneuver"] == "straight" and st["steps"] == 1
        assert main(["ctl", "--socket", str(sock), "mission.abort"]) == Exit.OK
    finally:
        assert daemon.stop() == 0, daemon.output()
