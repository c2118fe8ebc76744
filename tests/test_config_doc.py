"""The config reference: JSON Schema from the models, and docs/config.md kept equal to what they generate."""

from __future__ import annotations

import json
import tomllib

import jsonschema
import pytest

from idrive.cli import main
from idrive.config.doc import DOC_PATH, json_schema, markdown
from tests.conftest import ROOT


def test_docs_config_md_is_current() -> None:
    current = (ROOT / DOC_PATH).read_text(encoding="utf-8")
    assert current == markdown(), f"regenerate: idrive config schema --markdown > {DOC_PATH}"


def test_schema_command_prints_the_schema(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "schema"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json_schema()
    jsonschema.Draft202012Validator.check_schema(printed)
    assert main(["config", "schema", "--markdown"]) == 0
    assert capsys.readouterr().out == markdown()


def test_shipped_configs_are_valid_against_the_schema() -> None:
    v = jsonschema.Draft202012Validator(json_schema())
    for path in sorted((ROOT / "configs").glob("*.toml")):
        errors = [e.message for e in v.iter_errors(tomllib.loads(path.read_text(encoding="utf-8")))]
        assert errors == [], (path.name, errors)


@pytest.mark.parametrize(("old", "new", "where"), [
    ("settings.baud = 115200", "settings.baud = 115201", ["devices", "slide", "settings", "baud"]),
    ("settings.rate_hz = 50.0", "settings.rate_hz = 1e9", ["devices", "imu", "settings", "rate_hz"]),
    ("settings.address = 0x20", "settings.address = 0x1FF", ["devices", "spike_left", "settings", "address"]),
    ('socket = "/run/idrive/idrive.sock"', 'socket = "/run/idrive/idrive.sock"\ntick_hz = 1e-9',
     ["daemon", "tick_hz"]),
])
def test_the_schema_holds_the_same_ranges_as_the_models(old: str, new: str, where: list[str]) -> None:
    text = (ROOT / "configs" / "tablet.toml").read_text(encoding="utf-8")
    assert old in text
    errors = list(jsonschema.Draft202012Validator(json_schema()).iter_errors(tomllib.loads(text.replace(old, new, 1))))
    assert [list(e.absolute_path) for e in errors] == [where]


def test_the_reference_names_every_key_with_its_range() -> None:
    md = markdown()
    assert "| `tick_hz` | float | `10.0` | ≥ 5, ≤ 200 |" in md
    assert "| `socket_mode` | int | `0o660` | ≥ 0o0, ≤ 0o777 |" in md
    assert "| `baud` | one of `9600`, `19200`, `38400`, `57600`, `115200` | `115200` |" in md
    assert "| `simulate_missing` | bool | `false` |" in md
    for section in ("robot", "robot.prism", "robot.actuators", "devices", "limits", "power", "nav", "sim",
                    "sim.soil", "daemon", "rpc"):
        assert f"`[{section}]`" in md
