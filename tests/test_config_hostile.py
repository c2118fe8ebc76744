"""Hostile configs: each one refused by ``idrive config check`` with its field named, exit 2, no traceback.

The table holds every value the config once accepted (NaN start pose and geometry, infinite timeouts
and current limits, a 1e-9 Hz tick, unbounded client buffers, a world-writable socket, "60" for a
number, a baud the SDC2130 does not have, deep nesting, log_dir = /etc/passwd, a missing device on
the real robot, an empty file), and more of the same kind. Run in-process (``idrive.cli.main``);
two of them also through a real process, where a RecursionError would have been exit 70.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from idrive.cli import main
from idrive.config import DEVICES
from tests.conftest import ROOT

TABLET = (ROOT / "configs" / "tablet.toml").read_text(encoding="utf-8")


def tablet(old: str, new: str) -> str:
    """tablet.toml with the first ``old`` replaced (every device named: the settings are what is tested)."""
    assert old in TABLET, old
    return TABLET.replace(old, new, 1)


def without_section(text: str, name: str) -> str:
    """``text`` with the ``[devices.name]`` section (its header and keys, up to the next header) removed."""
    out, skipping = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            skipping = line.split("]")[0] == f"[devices.{name}"
        if not skipping:
            out.append(line)
    return "".join(out)


DEEP_ARRAY = "a = " + "[" * 5000 + "]" * 5000 + "\n"
DEEP_INLINE = "[devices.slide]\nsettings = " + "{ a = " * 3000 + "1" + " }" * 3000 + "\n"
DEEP_TABLE = "[" + ".".join(["sim"] + ["x"] * 40) + "]\ny = 1\n"

# (id, file text, what the error must name)
HOSTILE: list[tuple[str, str, str]] = [
    # --- once accepted
    ("start_x_nan", "[sim]\nstart_x_m = nan\n", "sim.start_x_m: Input should be a finite number"),
    ("geometry_nan", "[robot]\nx1_m = nan\n", "robot.x1_m: Input should be a finite number"),
    ("prism_nan", "[robot.prism]\nz_m = nan\n", "robot.prism.z_m: Input should be a finite number"),
    ("stroke_timeout_inf", "[limits]\nstroke_timeout_s = inf\n", "limits.stroke_timeout_s: Input should be a finite"),
    ("actuator_timeout_inf", "[limits]\nactuator_timeout_s = inf\n", "limits.actuator_timeout_s: Input should be a"),
    ("motor_limit_inf", "[limits]\nmotor_current_limit_a = inf\n", "limits.motor_current_limit_a: Input should be"),
    ("actuator_limit_inf", "[limits]\nactuator_current_limit_a = inf\n", "limits.actuator_current_limit_a:"),
    ("tick_1e-9", "[daemon]\ntick_hz = 1e-9\n", "daemon.tick_hz: Input should be greater than or equal to 5"),
    ("write_buffer_1e18", "[rpc]\nmax_write_buffer = 1e18\n", "rpc.max_write_buffer: Input should be a valid integer"),
    ("write_buffer_huge_int", "[rpc]\nmax_write_buffer = 1000000000000000000\n",
     "rpc.max_write_buffer: Input should be less than or equal to 67108864"),
    ("slow_subscriber_inf", "[rpc]\nslow_subscriber_s = inf\n", "rpc.slow_subscriber_s: Input should be a finite"),
    ("socket_mode_777", "[rpc]\nsocket_mode = 0o777\n", "rpc.socket_mode: 0o777 is world-writable"),
    ("string_for_float", '[limits]\nstroke_timeout_s = "60"\n',
     "limits.stroke_timeout_s: Input should be a valid number"),
    ("roboteq_baud_115201", tablet("settings.baud = 115200", "settings.baud = 115201"),
     "devices.slide.settings.baud: Input should be 9600, 19200, 38400, 57600 or 115200"),
    ("deep_array", DEEP_ARRAY, "nested too deeply"),
    ("deep_inline_table", DEEP_INLINE, "nested too deeply"),
    ("deep_dotted_table", DEEP_TABLE, "sim" + ".x" * 16 + ": nested too deeply (more than 16 levels)"),
    ("log_dir_etc_passwd", '[daemon]\nlog_dir = "/etc/passwd"\n', "daemon.log_dir: /etc/passwd exists and is"),
    ("tablet_without_imu", without_section(TABLET, "imu"), "devices.imu: missing: this config drives real hardware"),
    ("empty_file", "", "the file is empty"),
    # --- more of the same kind
    ("start_y_minus_inf", "[sim]\nstart_y_m = -inf\n", "sim.start_y_m: Input should be a finite number"),
    ("start_heading_nan", "[sim]\nstart_heading_deg = nan\n", "sim.start_heading_deg: Input should be a finite"),
    ("start_x_off_the_grid", "[sim]\nstart_x_m = 1e12\n", "sim.start_x_m: Input should be less than or equal to"),
    ("start_slide_past_stroke", "[sim]\nstart_slide_m = 2.0\n", "sim.start_slide_m: 2.0 m is beyond the 1.12 m stroke"),
    ("sim_tick_tiny", "[sim]\ntick_s = 1e-300\n", "sim.tick_s: Input should be greater than or equal to 0.001"),
    ("imu_rate_1e6", "[sim]\nimu_rate_hz = 1e6\n", "sim.imu_rate_hz: Input should be less than or equal to 400"),
    ("soc_150_percent", "[sim]\nbattery_soc = 1.5\n", "sim.battery_soc: Input should be less than or equal to 1"),
    ("seed_negative", "[sim]\nseed = -1\n", "sim.seed: Input should be greater than or equal to 0"),
    ("seed_string", '[sim]\nseed = "1"\n', "sim.seed: Input should be a valid integer"),
    ("soil_preset_unknown", '[sim.soil]\npreset = "mud"\n', "sim.soil.preset: Input should be 'concrete', 'loam'"),
    ("actuator_position_nan", "[robot.actuators]\npassive_mm = nan\n", "robot.actuators.passive_mm: Input should be a"),
    ("stroke_1e308", "[robot]\nstroke_m = 1e308\n", "robot.stroke_m: Input should be less than or equal to 5"),
    ("tick_zero", "[daemon]\ntick_hz = 0\n", "daemon.tick_hz: Input should be greater than or equal to 5"),
    ("tick_1e9", "[daemon]\ntick_hz = 1e9\n", "daemon.tick_hz: Input should be less than or equal to 200"),
    ("socket_mode_666", "[rpc]\nsocket_mode = 0o666\n", "rpc.socket_mode: 0o666 is world-writable"),
    ("socket_mode_decimal_660", "[rpc]\nsocket_mode = 660\n", "rpc.socket_mode: Input should be less than or equal"),
    ("socket_mode_owner_cannot", "[rpc]\nsocket_mode = 0o060\n", "rpc.socket_mode: 0o060: the owner"),
    ("lease_nan", "[rpc]\nlease_s = nan\n", "rpc.lease_s: Input should be a finite number"),
    ("max_clients_float", "[rpc]\nmax_clients = 1.5\n", "rpc.max_clients: Input should be a valid integer"),
    ("uid_not_a_number", '[rpc.uid_roles]\nabc = "operator"\n', "rpc.uid_roles.abc.[key]: Input should be a valid"),
    ("uid_role_root", '[rpc.uid_roles]\n1000 = "root"\n', "rpc.uid_roles.1000: Input should be 'none', 'viewer'"),
    ("bool_as_int", "[nav]\nrow_control = 1\n", "nav.row_control: Input should be a valid boolean"),
    ("volts_240", "[power]\nnominal_volts = 240\n", "power.nominal_volts: Input should be less than or equal"),
    ("margin_negative", "[limits]\nstroke_end_margin_m = -0.01\n", "limits.stroke_end_margin_m: Input should be"),
    ("heading_cycles_huge", "[limits]\nmax_heading_cycles = 1000000000\n", "limits.max_heading_cycles: Input should"),
    ("log_dir_under_a_file", '[daemon]\nlog_dir = "/etc/passwd/logs"\n', "daemon.log_dir: cannot be created"),
    ("log_dir_blank", '[daemon]\nlog_dir = "  "\n', "daemon.log_dir: give a directory path"),  # "": off
    ("socket_path_too_long", f'[daemon]\nsocket = "/tmp/{"s" * 200}.sock"\n', "daemon.socket: longer than"),
    ("unknown_section", "[limts]\nstroke_timeout_s = 60.0\n", "limts: Extra inputs are not permitted"),
    ("empty_backend", '[devices.slide]\nbackend = ""\n', "devices.slide.backend: String should have at least 1"),
    ("vn100_rate_nan", tablet("settings.rate_hz = 50.0", "settings.rate_hz = nan"),
     "devices.imu.settings.rate_hz: must be a finite number (got nan)"),
    ("trimble_rate_inf", tablet("settings.rate_hz = 5.0", "settings.rate_hz = inf"),
     "devices.position.settings.rate_hz: must be a finite number (got inf)"),
    ("la25_bitrate_odd", tablet('settings.channel = "can0"', 'settings.channel = "can0"\nsettings.bitrate = 123456'),
     "devices.spike_left.settings.bitrate: Input should be 10000, 20000, 50000, 125000, 250000 or 500000"),
    ("roboteq_rwd_off", tablet("settings.rwd_ms = 500", "settings.rwd_ms = 0"),
     "devices.slide.settings.rwd_ms: Input should be greater than or equal to 10"),
    ("roboteq_baud_string", tablet("settings.baud = 115200", 'settings.baud = "115200"'),
     "devices.slide.settings.baud: Input should be 9600"),
    ("roboteq_port_relative", tablet('settings.port = "/dev/idrive-roboteq"', 'settings.port = "ttyACM0"'),
     "devices.slide.settings.port: must be an absolute device path"),
    ("la25_current_limit_inf",
     tablet("settings.address = 0x22", "settings.address = 0x22\nsettings.current_limit_a = inf"),
     "devices.tool.settings.current_limit_a: must be a finite number (got inf)"),
]


def test_the_table_is_big_enough() -> None:
    assert len(HOSTILE) >= 30 and len({c[0] for c in HOSTILE}) == len(HOSTILE)


@pytest.mark.parametrize(("text", "expected"), [c[1:] for c in HOSTILE], ids=[c[0] for c in HOSTILE])
def test_hostile_value_refused_with_its_field(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               text: str, expected: str) -> None:
    path = tmp_path / "hostile.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["config", "check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert "Traceback" not in err and "internal error" not in err
    lines = err.strip().splitlines()
    assert lines and all(line.startswith(f"{path}: ") for line in lines), err
    assert any(expected in line for line in lines), err
    assert all(len(line) < 2000 for line in lines)  # a hostile value is quoted short, never dumped whole


@pytest.mark.parametrize("case", ["deep_array", "start_x_nan"])
def test_hostile_value_refused_by_a_real_process(tmp_path: Path, case: str) -> None:
    text, expected = next(c[1:] for c in HOSTILE if c[0] == case)
    path = tmp_path / "hostile.toml"
    path.write_text(text, encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "idrive.cli", "config", "check", str(path)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and r.stdout == ""
    assert expected in r.stderr and "Traceback" not in r.stderr


def test_a_directory_or_a_huge_file_is_not_a_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(tmp_path)]) == 2
    assert "is a directory, not a TOML file" in capsys.readouterr().err
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * (5 * 1024 * 1024) + b"\n")
    assert main(["config", "check", str(big)]) == 2
    assert "larger than 4 MiB" in capsys.readouterr().err


# ---- every device named on the real robot ------------------------------------------------------------
@pytest.mark.parametrize("name", list(DEVICES))
def test_tablet_without_a_device_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    text = without_section(TABLET, name)
    assert f"[devices.{name}]" not in text and text.count("[devices.") == len(DEVICES) - 1
    path = tmp_path / "tablet.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{path}: devices.{name}: missing: this config drives real "
                                                   "hardware ("), err
    assert "devices.simulate_missing = true" in lines[0] and "Traceback" not in err
    # asking for the simulator on purpose is the one way in
    path.write_text(text.replace("[devices.slide]", "[devices]\nsimulate_missing = true\n\n[devices.slide]", 1)
                    if name != "slide" else "[devices]\nsimulate_missing = true\n" + text, encoding="utf-8")
    assert main(["config", "check", str(path)]) == 0
    out, err = capsys.readouterr()
    assert out.strip() == "ok" and err.strip() == f"note: simulated on purpose (devices.simulate_missing): {name}"


def test_a_device_without_its_backend_is_refused_on_the_real_robot(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "tablet.toml"
    path.write_text(TABLET.replace('backend = "vn100"\n', "", 1).replace(
        'settings.port = "/dev/idrive-imu"\nsettings.baud = 115200\nsettings.rate_hz = 50.0\n', ""), encoding="utf-8")
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "devices.imu.backend: not given, so it would be the simulator" in err


def test_all_simulated_configs_need_not_name_devices(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[sim]\nseed = 2\n", encoding="utf-8")
    assert main(["config", "check", str(path)]) == 0
    path.write_text('[devices.imu]\nbackend = "vn100"\nsimulator = "vn100"\n', encoding="utf-8")
    assert main(["config", "check", str(path)]) == 0  # a protocol simulator is not hardware
    assert capsys.readouterr().out.split() == ["ok", "ok"]


@pytest.mark.parametrize(("text", "expected"), [
    ('[field]\norigin = [nan, 0.0]\n[[steps]]\nmaneuver = "row"\nlength_m = 5.0\n',
     "field.origin.0: Input should be a finite number"),
    ('[[steps]]\nmaneuver = "turn"\ndirection = "left"\nheading_deg = nan\n', "heading_deg: Input should be a finite"),
    ('[[steps]]\nmaneuver = "straight"\ncycles = 1\nstroke_m = inf\n', "stroke_m: Input should be a finite number"),
], ids=["origin_nan", "heading_nan", "stroke_inf"])
def test_hostile_mission_values_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            text: str, expected: str) -> None:
    """A NaN field origin would have become the simulator's start pose (``math domain error``)."""
    path = tmp_path / "m.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["simulate", str(path), "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and expected in err and "Traceback" not in err
