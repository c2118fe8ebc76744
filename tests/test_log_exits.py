"""What the ``log`` and ``decode`` verbs tell a user is true: exit 6 wherever the input was read only in
part, a recovered copy passes ``log check`` (its recovery shown, not counted as damage), an export
with no messages is a note and exit 0, a capture where nothing decodes is exit 4, and no text
output shows a Python ``None``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from idrive.bench.simulate import simulate
from idrive.cli import main
from idrive.config import ROOT, load_config
from idrive.control.mission import parse_mission
from idrive.errors import Exit

pytestmark = pytest.mark.xdist_group("test_log_exits")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A whole recording of a short run (no fault in it), a copy cut in half, and ``recover``'s copy of that."""
    d = tmp_path_factory.mktemp("logs")
    whole = d / "run.mcap"
    cfg = load_config(None)
    mission = parse_mission({"name": "short", "steps": [{"maneuver": "straight", "cycles": 2}]}, cfg.robot.stroke_m)
    result = simulate(cfg, mission, log_path=str(whole))
    assert result["final_state"] == "IDLE" and not result["faults"]
    cut = d / "cut.mcap"
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    recovered = d / "recovered.mcap"
    assert main(["log", "recover", str(cut), str(recovered)]) == Exit.PARTIAL
    return {"whole": whole, "cut": cut, "recovered": recovered}


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_info_on_a_damaged_file_is_exit_6(files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["log", "info", str(files["whole"])], capsys)
    assert code == Exit.OK and err == ""
    code, out, err = run(["log", "info", str(files["cut"])], capsys)
    assert code == Exit.PARTIAL
    assert "partial: True" in out and f"{files['cut']}: read in part" in err
    code, out, _ = run(["log", "info", "--json", str(files["cut"])], capsys)
    assert code == Exit.PARTIAL and json.loads(out)["partial"] is True


def test_export_and_plot_of_a_damaged_file_are_exit_6(files: dict[str, Path], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["log", "export", str(files["cut"]), "--topic", "/power", "--csv"], capsys)
    assert code == Exit.PARTIAL and len(out.splitlines()) > 10 and "read in part" in err
    code, out, err = run(["log", "export", str(files["whole"]), "--topic", "/power", "--csv"], capsys)
    assert code == Exit.OK and err == ""
    pytest.importorskip("matplotlib")
    code, out, err = run(["log", "plot", str(files["cut"]), "--out", str(tmp_path / "figs")], capsys)
    assert code == Exit.PARTIAL and len(list((tmp_path / "figs").glob("*.png"))) >= 3 and "read in part" in err


def test_a_recovered_copy_passes_check_and_says_what_its_source_lost(files: dict[str, Path],
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["log", "check", str(files["cut"])], capsys)
    assert code == Exit.PARTIAL and "is damaged" in err
    code, out, err = run(["log", "check", "--json", str(files["recovered"])], capsys)
    res = json.loads(out)
    assert code == Exit.OK and res["ok"] and not res["partial"] and res["indexed"] and res["crc_ok"]
    rf = res["recovered_from"]
    assert rf["source"] == str(files["cut"]) and rf["damaged_spans"] == 1 and rf["source_complete"] is False
    assert rf["gaps"][0]["after_s"] > 0 and rf["gaps"][0]["before_s"] is None  # the source ended in its hole
    code, out, err = run(["log", "check", str(files["recovered"])], capsys)
    assert code == Exit.OK and "recovered_from:" in out and "ok: True" in out
    assert f"is a whole copy recovered from {files['cut']}" in err
    code, out, err = run(["log", "info", str(files["recovered"])], capsys)
    assert code == Exit.OK and "recovered_from:" in out


def test_an_export_with_no_messages_is_a_note_and_exit_0(files: dict[str, Path], tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    # the README's line, on a run with no fault: nothing to export is a finding, not a failure
    for fmt in ("--json", "--csv"):
        code, out, err = run(["log", "export", str(files["whole"]), "--topic", "/fault", fmt], capsys)
        assert code == Exit.OK and out == "", fmt
        assert f"note: no messages on /fault in {files['whole']}" in err and "/power" in err
    target = tmp_path / "faults.jsonl"
    code, out, err = run(["log", "export", str(files["whole"]), "--topic", "/fault", "--json", "--out", str(target)],
                         capsys)
    assert code == Exit.OK and target.read_text() == "" and f"0 messages (JSON lines) to {target}" in err
    code, out, err = run(["log", "export", str(files["whole"]), "--topic", "/powr", "--csv"], capsys)
    assert code == Exit.OK and "did you mean /power?" in err


def test_no_text_output_shows_none(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = []
    for name, f in files.items():
        lines += [["log", "info", str(f)], ["log", "check", str(f)], ["log", "replay", str(f)],
                  ["log", "export", str(f), "--topic", "/status", "--csv"],
                  ["log", "recover", str(f), str(tmp_path / f"{name}-copy.mcap")]]
    for argv in lines:
        code, out, err = run(argv, capsys)
        assert code in (Exit.OK, Exit.PARTIAL), (argv, code, err)
        assert "None" not in out and "None" not in err, (argv, [x for x in (out + err).splitlines() if "None" in x])


EXAMPLES = ROOT / "examples"


@pytest.mark.parametrize(("device", "capture"), [("vn100", "roboteq.txt"), ("la25", "vn100.bin"),
                                                 ("gsof", "la25.log")])
def test_a_capture_where_nothing_decodes_is_exit_4(device: str, capture: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    for extra in ([], ["--stats"]):
        code, out, err = run(["decode", device, str(EXAMPLES / capture), *extra], capsys)
        assert code == Exit.CHECK, (device, capture, extra)
        assert f"decode {device}: nothing decoded from {EXAMPLES / capture}" in err
        if not extra:
            assert all("error" in json.loads(line) for line in out.splitlines())  # only rejected frames, if any


def test_an_empty_capture_is_exit_4(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    code, out, err = run(["decode", "nmea", str(empty)], capsys)
    assert code == Exit.CHECK and out == "" and "(0 bytes; no frame of this format found): the capture is empty" in err
    code, out, err = run(["decode", "nmea", str(EXAMPLES / "trimble-nmea.txt"), "--stats"], capsys)
    assert code == Exit.OK and json.loads(out)["counts"]["GGA"] == 26
