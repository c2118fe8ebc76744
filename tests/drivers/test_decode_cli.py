"""``idrive decode``: every event kind is a name (never a number), and ``decode la25`` reads LA25 frames only from
the configured actuators, saying which frames it could not attribute."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.la25 import j1939
from drivers.la25.decode import Attribution, Frame, decode_capture, describe
from drivers.trimble import CurrentTime, Dop, Sigma, encode_genout, encode_record
from drivers.trimble.decode import decode_gsof_capture
from idrive.cli import main
from idrive.config import ROOT
from idrive.errors import Exit

FEEDBACK = "A201020800FFFFFF"  # 41.8 mm, 0.5 A, running out


def _capture() -> str:
    return "\n".join([
        f"(1.000) can0 18FF0020#{FEEDBACK}",  # spike_left's feedback
        f"(1.010) can0 18FF0030#{FEEDBACK}",  # Proprietary B from an address no actuator has
        f"(1.020) can0 18FF1021#{FEEDBACK}",  # spike_right, but on a PGN that is not its feedback
        "(1.030) can0 18EF40F9#0807FBC8FBFB0000",  # a command to 0x40: no actuator there
        "(1.040) can0 18EF22F9#0807FBC8FBFB0000",  # a command to the tool
        "(1.050) can0 185#A201020800FFFFFF",  # CANopen TPDO1 of node 5: not ours
        "(1.060) can0 1A0#A201020800FFFFFF",  # TPDO1 of node 0x20: spike_left over CANopen
        "(1.070) can0 0CF00400#FFFFFFFFFFFFFFFF",  # an engine's EEC1 on a shared bus
    ]) + "\n"


def _decode(text: str, att: Attribution | None = None) -> list[dict[str, Any]]:
    return list(decode_capture(text.encode(), att))


def test_la25_decodes_only_the_configured_actuators_frames() -> None:
    out = _decode(_capture())
    assert [o["type"] for o in out] == ["feedback", "unattributed", "unattributed", "unattributed", "command",
                                        "unattributed", "feedback", "unattributed"]
    assert out[0]["device"] == "spike_left" and out[0]["position_mm"] == pytest.approx(41.8)
    assert "feedback pgn 0xFF00 from 0x30: not a configured actuator" in out[1]["reason"]
    assert "pgn 0xFF10 from spike_right (0x21) is not its feedback pgn" in out[2]["reason"]
    assert "command pgn 0xEF00 to 0x40: not a configured actuator" in out[3]["reason"]
    assert out[4]["device"] == "tool" and out[4]["command"] == "move_to"
    assert "COB-ID 0x185 (node 5): not a configured actuator" in out[5]["reason"]
    assert out[6]["device"] == "spike_left" and out[6]["node_id"] == 0x20
    assert "pgn 0xF004 from 0x00: not an LA25 frame" in out[7]["reason"]
    assert all("position_mm" not in o for o in out if o["type"] == "unattributed")  # never guessed


def test_la25_attribution_from_options_and_from_a_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cap = tmp_path / "cap.log"
    cap.write_text(_capture())

    def run(*extra: str) -> list[dict[str, Any]]:
        assert main(["decode", "la25", str(cap), *extra]) == Exit.OK
        return [json.loads(x) for x in capsys.readouterr().out.splitlines()]

    assert [o["type"] for o in run()] == [o["type"] for o in _decode(_capture())]
    arm = run("--address", "0x30=arm")
    assert arm[1]["type"] == "feedback" and arm[1]["device"] == "arm"
    assert arm[0]["type"] == "unattributed"  # 0x20 is no longer one of ours
    extra_pgn = run("--pgn", "0xFF00", "--pgn", "0xFF10")
    assert extra_pgn[2]["type"] == "feedback" and extra_pgn[2]["device"] == "spike_right"
    # the robot's own config: the same actuators as the defaults
    assert [o["type"] for o in run("--config", str(ROOT / "configs" / "tablet.toml"))] == [
        o["type"] for o in _decode(_capture())]
    moved = tmp_path / "moved.toml"
    moved.write_text('[devices]\nsimulate_missing = true\n\n'
                     '[devices.spike_left]\nbackend = "la25"\nsettings.address = 0x30\n')
    by_config = run("--config", str(moved))
    assert by_config[1]["device"] == "spike_left" and by_config[0]["type"] == "unattributed"
    stats = run("--stats")
    assert stats[0]["counts"] == {"feedback": 2, "unattributed": 5, "command": 1}


@pytest.mark.parametrize("argv, expect", [
    (["--address", "0x1FF"], "--address: '0x1FF' is out of range 0..0xFD"),
    (["--address", "left"], "--address: 'left' is not a number"),
    (["--pgn", "0x40000"], "--pgn: '0x40000' is out of range 0..0x3FFFF"),
])
def test_la25_bad_options_are_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                                     expect: str) -> None:
    cap = tmp_path / "cap.log"
    cap.write_text(_capture())
    assert main(["decode", "la25", str(cap), *argv]) == Exit.USAGE
    assert expect in capsys.readouterr().err


def test_attribution_options_are_for_la25_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cap = tmp_path / "cap.bin"
    cap.write_bytes(b"")
    assert main(["decode", "gsof", str(cap), "--address", "0x20"]) == Exit.USAGE
    assert "are for la25, not gsof" in capsys.readouterr().err
    no_la25 = tmp_path / "sim.toml"
    no_la25.write_text("[sim]\nseed = 1\n")  # all simulated: no la25 device
    assert main(["decode", "la25", str(cap), "--config", str(no_la25)]) == Exit.USAGE
    assert "no device with backend = \"la25\"" in capsys.readouterr().err


ids = st.integers(0, 0x1FFFFFFF)
atts = st.builds(Attribution, st.dictionaries(st.integers(0, 0xFD), st.sampled_from(["a", "b", "c"]), max_size=4),
                 st.none(), st.frozensets(st.integers(0, 0x3FFFF), min_size=1, max_size=3),
                 st.sampled_from([j1939.PGN_PROPRIETARY_A, 0xEF00, 0x1000]))


@settings(max_examples=300)
@given(ids, st.binary(max_size=8), st.booleans(), st.booleans(), st.booleans(), atts)
def test_describe_any_frame_never_raises_and_never_guesses(arb: int, data: bytes, ext: bool, err: bool, rtr: bool,
                                                            att: Attribution) -> None:
    out = describe(Frame(0.0, "can0", arb if ext else arb & 0x7FF, data, ext, err, rtr), att)
    assert ("error" in out) != ("type" in out)
    if out.get("type") in ("feedback", "command"):
        assert out["device"] in att.devices.values()


@given(st.lists(st.text(alphabet="0123456789ABCDEF#.() can", max_size=40), max_size=10))
def test_a_valid_frame_after_garbage_lines_is_still_found(garbage: list[str]) -> None:
    text = "\n".join(g.replace("\n", " ") for g in garbage) + f"\n(2.000) can0 18FF0021#{FEEDBACK}\n"
    out = list(decode_capture(text.encode()))
    assert out[-1]["type"] == "feedback" and out[-1]["device"] == "spike_right"


# ------------------------------------------------------------------------------------------- gsof


def test_decode_gsof_names_every_kind_and_puts_numbers_beside_them(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    recs = [encode_record(Dop(1.5, 0.9, 1.2, 0.8)), (99, b"\xaa" * 5),
            (16, struct.pack(">IHhB", 1000, 2290, 18, 3)),
            encode_record(Sigma(0.1, 0.2, 0.3, 0.0, 0.4, 0.5, 0.6, 10.0, 1.0, 40000))]
    data = b"".join(encode_genout(recs, 5))
    items = list(decode_gsof_capture(data))
    assert [(i["type"], i.get("record_type")) for i in items] == [
        ("dop", 9), ("unknown_record", 99), ("current_time", 16), ("sigma", 12), ("transmission_end", None)]
    assert items[1] == {"type": "unknown_record", "record_type": 99, "length": 5}
    assert items[2] == {"type": "current_time", "record_type": 16, "gps_ms": 1000, "gps_week": 2290,
                        "utc_offset_s": 18, "flags": 3, "time_valid": True, "utc_offset_valid": True}
    assert items[3]["num_epochs"] == 40000
    assert all(isinstance(i["type"], str) for i in items)
    cap = tmp_path / "cap.bin"
    cap.write_bytes(data)
    assert main(["decode", "gsof", str(cap), "--stats"]) == Exit.OK
    counts = json.loads(capsys.readouterr().out)["counts"]
    assert counts == {"dop": 1, "unknown_record": 1, "current_time": 1, "sigma": 1, "transmission_end": 1}
    assert CurrentTime(1000, 2290, 18, 3).time_valid


def test_decode_nmea_pjk_with_a_bad_date_keeps_its_position(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from drivers.trimble import encode_sentence

    cap = tmp_path / "cap.nmea"
    cap.write_bytes(encode_sentence("PTNL,PJK,010717.00,133196,+732646.511,N,+1731051.091,E,3,05,2.7,EHT-28.345,M"))
    assert main(["decode", "nmea", str(cap)]) == Exit.OK
    (item,) = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert item["type"] == "PTNL,PJK" and item["date"] is None and item["unreadable"] == ["date"]
    assert item["northing_m"] == 732646.511
