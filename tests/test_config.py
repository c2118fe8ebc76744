"""Config and mission files: ok, or every error with its field path; exit 2, no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from idrive.cli import main
from idrive.config import load_config, validate_config
from idrive.control.mission import parse_mission
from idrive.errors import InputError
from tests.conftest import ROOT


def write(tmp_path: Path, text: str, name: str = "c.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("name", ["sim.toml", "tablet.toml"])
def test_shipped_configs_are_ok(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(ROOT / "configs" / name)]) == 0
    assert capsys.readouterr().out.strip() == "ok"


def test_every_error_with_its_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, """
[robot]
stroke_m = -1
width_m = "wide"
[limits]
stroke_timeout_s = 0
unknown_key = 3
""")
    assert main(["config", "check", path]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert any("robot.stroke_m: Input should be greater than 0 (got -1)" in ln for ln in lines)
    assert any("robot.width_m:" in ln and "'wide'" in ln for ln in lines)
    assert any("limits.stroke_timeout_s:" in ln for ln in lines)
    assert any("limits.unknown_key: Extra inputs are not permitted" in ln for ln in lines)
    assert len(lines) == 4 and "Traceback" not in err


def test_inconsistent_geometry_named(tmp_path: Path) -> None:
    with pytest.raises(InputError) as exc:
        load_config(write(tmp_path, "[robot]\nx1_m = 1.6\n"))
    assert exc.value.errors == ["robot: x1_m - x2_m must equal stroke_m (1.6 - 0.43 != 1.12)"]


def test_unknown_backend_and_bad_settings_named() -> None:
    with pytest.raises(InputError) as exc:
        validate_config({"devices": {"slide": {"backend": "nope"}, "tool": {"settings": {"bogus": 1}}}})
    errs = exc.value.errors
    assert errs[0].startswith("devices.slide.backend: no slide backend named 'nope'; known:")
    assert "sim" in errs[0]
    assert errs[1] == "devices.tool.settings.bogus: Extra inputs are not permitted (got 1)"


def test_unknown_simulator_named() -> None:
    with pytest.raises(InputError) as exc:
        validate_config({"devices": {"imu": {"simulator": "nope"}}})
    assert exc.value.errors[0].startswith("devices.imu.simulator: no protocol simulator named 'nope'")


def test_bad_toml_and_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", write(tmp_path, "[robot\n")]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["config", "check", str(tmp_path / "missing.toml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_bad_mission_every_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, """
name = "bad"
[[steps]]
maneuver = "straight"
cycles = 0
[[steps]]
maneuver = "turn"
direction = "up"
cycles = 2
heading_deg = 90
[[steps]]
maneuver = "hop"
[[steps]]
maneuver = "straight"
cycles = 1
stroke_m = 2.0
""", "m.toml")
    assert main(["simulate", path, "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err
    assert "steps.0.straight.cycles: Input should be greater than or equal to 1 (got 0)" in err
    assert "steps.1.turn.direction: Input should be 'left' or 'right' (got 'up')" in err
    assert "steps.2: Input tag 'hop' found using 'maneuver' does not match any of the expected tags" in err
    assert "Traceback" not in err


def test_mission_stroke_longer_than_the_robot() -> None:
    with pytest.raises(InputError) as exc:
        parse_mission({"steps": [{"maneuver": "straight", "cycles": 1, "stroke_m": 2.0}]}, 1.12)
    assert exc.value.errors == ["steps.0.stroke_m: 2.0 m is longer than the robot's stroke (1.12 m)"]


def test_turn_needs_cycles_or_heading() -> None:
    with pytest.raises(InputError) as exc:
        parse_mission({"steps": [{"maneuver": "turn", "direction": "left"}]}, 1.12)
    assert "give either cycles or heading_deg" in exc.value.errors[0]


def test_fsm_prints_markdown_and_mermaid(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fsm"]) == 0
    out = capsys.readouterr().out
    assert "| ESTOP | start | ✗ refuse: not allowed in ESTOP: reset first |" in out
    assert "stateDiagram-v2" in out and "ESTOP --> IDLE: reset" in out
