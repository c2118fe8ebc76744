"""VN-100 sans-IO codec: test vectors from protocols.md §2.6, framing, resync, fuzzing."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.vn100 import (
    ASCII_OUTPUT_BYTES,
    ASCII_OUTPUT_NAMES,
    AsciiSentence,
    BinaryOutputConfig,
    BinaryPacket,
    Decoder,
    Event,
    RegisterReply,
    Rejected,
    Vn100Error,
    VnError,
    Ymr,
    ascii_output_sentence,
    async_output_pause,
    async_output_resume,
    binary_output,
    binary_output_command,
    checksum8,
    crc16,
    encode_binary_packet,
    fits_baud,
    line_bits_per_s,
    output_size,
    packet_size,
    read_register,
    write_register,
)
from drivers.vn100.bench import bench_decode
from drivers.vn100.fields import FIELDS, FIELDS_BY_KEY, MAX_PACKET_SIZE
from drivers.vn100.sentences import ascii_output_code

OFFICIAL = bytes.fromhex("FA 01 09 00 70 05 00 03 0A 00 00 00 48 0E 2C 42 08 4C 37 C1 10 38 8B C2 D4 CB")
SYNTH = bytes.fromhex(
    "FA 01 28 01 00 00 20 41 00 00 A0 C0 00 00 B4 42 0A D7 23 3C 0A D7 A3 BC 00 00 00 3F"
    " 00 00 00 00 00 00 00 00 C3 F5 1C C1 40 82"
)
YMR = (b"$VNYMR,+100.949,-007.330,+000.715,-00.0049,-00.2449,+00.5397,-01.258,-00.100,-09.701,"
       b"-00.000018,+00.001122,-00.000551*69\r\n")


def decode(data: bytes) -> list[Event]:
    return Decoder().feed(data)


def not_rejected(events: list[Event]) -> list[Event]:
    return [e for e in events if not isinstance(e, Rejected)]


# ------------------------------------------------------------------------------ size table / CRC


def test_size_table_matches_struct_layouts() -> None:
    for group in FIELDS.values():
        for d in group.values():
            if d.fmt is not None:
                assert struct.calcsize("<" + d.fmt) == d.size, d
    assert FIELDS_BY_KEY["common.YawPitchRoll"].size == 12
    assert FIELDS_BY_KEY["attitude.DCM"].size == 36
    assert MAX_PACKET_SIZE == 612


def test_crc_xmodem_check_value_and_official_packet() -> None:
    assert crc16(b"123456789") == 0x31C3
    assert crc16(OFFICIAL[1:-2]) == 0xD4CB
    assert crc16(OFFICIAL[1:]) == 0


# --------------------------------------------------------------------------------- binary decode


def test_official_example_packet() -> None:
    (pkt,) = decode(OFFICIAL)
    assert isinstance(pkt, BinaryPacket)
    assert pkt.groups == 0x01 and pkt.masks == {0x01: 0x0009}
    assert pkt.time_startup_ns == 43_000_006_000
    assert pkt.ypr is not None
    yaw, pitch, roll = pkt.ypr
    assert yaw == pytest.approx(43.0139, abs=1e-3)
    assert pitch == pytest.approx(-11.4561, abs=1e-3)
    assert roll == pytest.approx(-69.6095, abs=1e-3)
    assert pkt.angular_rate is None and pkt.accel is None and pkt.quaternion is None
    assert pkt.raw == OFFICIAL
    assert encode_binary_packet(pkt.fields) == OFFICIAL


def test_synthesized_vector_ypr_rate_accel() -> None:
    (pkt,) = decode(SYNTH)
    assert isinstance(pkt, BinaryPacket)
    assert pkt.ypr == (10.0, -5.0, 90.0)
    assert pkt.angular_rate == pytest.approx((0.01, -0.02, 0.5), abs=1e-7)
    assert pkt.accel == pytest.approx((0.0, 0.0, -9.81), abs=1e-6)
    assert pkt.time_startup_ns is None
    assert encode_binary_packet({
        "common.YawPitchRoll": (10, -5, 90),
        "common.AngularRate": (0.01, -0.02, 0.5),
        "common.Accel": (0, 0, -9.81),
    }) == SYNTH


def test_ardupilot_imu_attitude_layout_is_104_bytes_and_decodes() -> None:
    assert packet_size({0x04: 0x073E, 0x10: 0x0004}) == 104
    values: dict[str, object] = {
        "imu.UncompMag": (0.1, 0.2, 0.3), "imu.UncompAccel": (1.0, 2.0, -9.5),
        "imu.UncompGyro": (0.01, 0.02, 0.03), "imu.Temp": 25.5, "imu.Pres": 101.25,
        "imu.Mag": (0.5, 0.25, -0.125), "imu.Accel": (0.0, 0.5, -9.75),
        "imu.AngularRate": (0.25, -0.5, 1.0), "attitude.Quaternion": (0.0, 0.0, 0.5, 0.75),
    }
    raw = encode_binary_packet(values)
    assert raw[:6] == bytes.fromhex("FA 14 3E 07 04 00") and len(raw) == 104
    (pkt,) = decode(raw)
    assert isinstance(pkt, BinaryPacket)
    assert pkt.accel == (0.0, 0.5, -9.75)  # falls back to the IMU group copy
    assert pkt.angular_rate == (0.25, -0.5, 1.0)
    assert pkt.quaternion == (0.0, 0.0, 0.5, 0.75)  # scalar last
    assert pkt.fields["imu.Temp"] == 25.5


def test_sized_but_undecoded_field_is_skipped() -> None:
    raw = encode_binary_packet({"time.TimeStartup": 7, "time.TimeUTC": bytes(range(8)),
                                "time.SyncInCnt": 3})
    (pkt,) = decode(raw)
    assert isinstance(pkt, BinaryPacket)
    assert pkt.fields == {"time.TimeStartup": 7, "time.SyncInCnt": 3}
    assert pkt.time_startup_ns == 7


def _with_crc(body: bytes) -> bytes:
    return b"\xfa" + body + crc16(body).to_bytes(2, "big")


def test_unknown_field_size_is_rejected_then_next_packet_found() -> None:
    gps = _with_crc(bytes.fromhex("08 01 00") + bytes(8))  # GPS group: sizes unknown on VN-100
    bit15 = _with_crc(bytes.fromhex("01 00 80") + bytes(8))
    events = decode(gps + bit15 + OFFICIAL)
    assert [type(e) for e in events][:2] == [Rejected, Rejected]
    assert isinstance(events[0], Rejected) and "unknown field size" in events[0].reason
    assert [e.raw for e in events if isinstance(e, BinaryPacket)] == [OFFICIAL]


def test_bad_crc_rejected_and_packet_inside_it_found() -> None:
    bad = bytearray(SYNTH)
    bad[-1] ^= 0x01
    # A real packet starting inside a bad candidate must be found: nest OFFICIAL in its payload.
    nested = bytearray(SYNTH)
    nested[6:6 + len(OFFICIAL)] = OFFICIAL
    events = decode(bytes(bad) + bytes(nested)[:40] + OFFICIAL)
    assert [type(e) for e in events] == [Rejected, Rejected, BinaryPacket, BinaryPacket]
    assert isinstance(events[0], Rejected) and events[0].reason == "bad CRC"
    assert events[0].raw == bytes(bad)
    assert isinstance(events[1], Rejected) and events[1].reason == "bad CRC"
    # events[2] is the copy nested inside the second (corrupt) candidate, events[3] the last one
    assert [e.raw for e in events[2:] if isinstance(e, BinaryPacket)] == [OFFICIAL, OFFICIAL]


def test_invalid_group_bytes_and_empty_masks_rejected() -> None:
    events = decode(b"\xfa\x00" + b"\xfa\x80" + _with_crc(b"\x01\x00\x00") + OFFICIAL)
    assert [e.reason for e in events if isinstance(e, Rejected)][:3] == [
        "invalid group byte", "invalid group byte", "empty field mask for group 0x01"]
    assert isinstance(events[-1], BinaryPacket) and events[-1].raw == OFFICIAL


# ------------------------------------------------------------------------------------------ ASCII

VERIFIED = [
    b"$VNRRG,01,VN-200T-CR*31\r\n",
    b"$VNWRG,07,2*6F\r\n",
    b"$VNRRG,35,1,1,1,1*75\r\n",
    b"$VNWRG,35,1,0,1,1*71\r\n",
    b"$VNERR,12*72\r\n",
    YMR,
    b"$VNWRG,76,3,80,4E,0002,0010,20B8,0018*63\r\n",
]


@pytest.mark.parametrize("line", VERIFIED)
def test_documented_sentences_verify(line: bytes) -> None:
    body = line[1:line.index(b"*")]
    assert checksum8(body) == int(line[-4:-2], 16)
    (ev,) = decode(line)
    assert not isinstance(ev, Rejected)


def test_register_replies_and_error() -> None:
    assert decode(VERIFIED[0]) == [RegisterReply(1, ("VN-200T-CR",), write=False)]
    assert decode(VERIFIED[3]) == [RegisterReply(35, ("1", "0", "1", "1"), write=True)]
    assert decode(b"$VNERR,12*72\r\n") == [VnError(12, "insufficient baud rate")]
    assert decode(b"$VNERR,03*XX\r\n") == [VnError(3, "invalid checksum")]


def test_ymr_fields() -> None:
    (ev,) = decode(YMR)
    assert isinstance(ev, Ymr)
    assert (ev.yaw, ev.pitch, ev.roll) == (100.949, -7.33, 0.715)
    assert ev.mag == (-0.0049, -0.2449, 0.5397)
    assert ev.accel == (-1.258, -0.1, -9.701)
    assert ev.gyro == (-0.000018, 0.001122, -0.000551)


def test_checksum_variants() -> None:
    assert decode(b"$VNWRG,07,40*XX\r\n") == [RegisterReply(7, ("40",), write=True)]
    body = b"VNASY,1"
    assert decode(b"$VNASY,1*%04X\r\n" % crc16(body)) == [AsciiSentence("VNASY", ("1",))]
    assert decode(b"$VNASY,1*4e\r\n") == [AsciiSentence("VNASY", ("1",))]  # lowercase hex ok
    (bad,) = decode(b"$VNASY,1*4F\r\n")
    assert isinstance(bad, Rejected) and bad.reason == "bad ASCII checksum"
    (none,) = decode(b"$VNASY,1\r\n")
    assert isinstance(none, Rejected)
    (bad16,) = decode(b"$VNASY,1*%04X\r\n" % (crc16(body) ^ 1))
    assert isinstance(bad16, Rejected)


def test_truncated_and_overlong_sentences() -> None:
    events = decode(b"$VNYMR,+100.9" + b"$VNASY,0*4F\r\n" + b"$" + b"A" * 400 + OFFICIAL)
    assert isinstance(events[0], Rejected) and events[0].reason == "truncated ASCII sentence"
    assert events[1] == AsciiSentence("VNASY", ("0",))
    assert isinstance(events[2], Rejected) and events[2].reason == "ASCII sentence too long"
    assert isinstance(events[-1], BinaryPacket)


def test_ascii_and_binary_interleaved() -> None:
    stream = OFFICIAL + VERIFIED[4] + b"junk" + SYNTH + YMR + OFFICIAL
    events = decode(stream)
    assert [type(e) for e in events] == [BinaryPacket, VnError, BinaryPacket, Ymr, BinaryPacket]


# ---------------------------------------------------------------------------------------- encoders


def test_command_encoders_match_documented_strings() -> None:
    assert read_register(75) == b"$VNRRG,75*71\r\n"
    assert read_register(1) == b"$VNRRG,01*%02X\r\n" % checksum8(b"VNRRG,01")
    assert async_output_pause() == b"$VNASY,0*4F\r\n"
    assert async_output_resume() == b"$VNASY,1*4E\r\n"
    assert write_register(6, 14) == b"$VNWRG,06,14*59\r\n"
    assert write_register(7, 40) == b"$VNWRG,07,40*59\r\n"
    assert binary_output_command(200, {"common": ["TimeStartup", "YawPitchRoll"]}) == \
        b"$VNWRG,75,1,200,1,9*7F\r\n"
    assert binary_output_command(8, {0x01: 0x0128}, async_mode=2, pad_fields=True) == \
        b"$VNWRG,75,2,8,1,0128*44\r\n"
    # ArduPilot's VN-300 config (groups 0x4E incl. GPS): formats right, but the GPS sizes are
    # not in the VN-100 table, so the validating helper refuses it.
    ap = BinaryOutputConfig(76, 3, 80, {0x02: 0x0002, 0x04: 0x0010, 0x08: 0x20B8, 0x40: 0x0018})
    assert ap.to_command(pad_fields=True) == b"$VNWRG,76,3,80,4E,0002,0010,20B8,0018*63\r\n"
    with pytest.raises(Vn100Error):
        binary_output(80, ap.masks, register=76)


def test_encoder_argument_errors_raise_vn100error() -> None:
    for bad in (lambda: read_register(256), lambda: read_register(-1), lambda: write_register(5),
                lambda: write_register(5, "a,b"), lambda: write_register(5, float("nan")),
                lambda: binary_output(0, {1: 1}), lambda: binary_output(1, {1: 1}, register=74),
                lambda: binary_output(1, {0x08: 1}), lambda: binary_output(1, {"common": ["Nope"]}),
                lambda: encode_binary_packet({}), lambda: encode_binary_packet({"x.y": 1}),
                lambda: encode_binary_packet({"common.YawPitchRoll": (1, 2)}),
                lambda: encode_binary_packet({"common.TimeStartup": -1}),
                lambda: output_size({0x20: 1}), lambda: fits_baud(1, 1, 0)):
        with pytest.raises(Vn100Error):
            bad()
    assert issubclass(Vn100Error, ValueError)


def test_binary_output_config_round_trip_through_reply() -> None:
    cfg = binary_output(8, {"common": ["TimeStartup", "YawPitchRoll", "AngularRate", "Accel"]})
    assert cfg.rate_hz == 100.0 and cfg.masks == {0x01: 0x0129} and cfg.packet_size == 50
    (reply,) = decode(cfg.to_command())
    assert isinstance(reply, RegisterReply) and reply.write and reply.register == 75
    assert BinaryOutputConfig.from_reply(reply) == cfg
    with pytest.raises(Vn100Error):
        BinaryOutputConfig.from_reply(RegisterReply(75, ("1", "x"), write=False))


def test_output_size_and_fits_baud() -> None:
    assert output_size({"common": ["TimeStartup", "YawPitchRoll"]}) == 20
    assert packet_size({"common": 0x0009}) == len(OFFICIAL) == 26
    assert output_size({0x04: 0x073E, 0x10: 0x0004}) == 96  # 104 - sync - group - 2 masks - CRC
    # 50-byte packet at 800 Hz = 40000 B/s = 400000 bit/s: too much for 115200, fine at 921600.
    assert not fits_baud(800, 50, 115200)
    assert fits_baud(800, 50, 460800)
    assert fits_baud(230.4, 50, 115200)  # exactly the line rate
    assert not fits_baud(230.5, 50, 115200)
    # The factory ASCII output (VNYMR, 122 bytes, 40 Hz = 48800 bit/s) shares the line: 200 Hz of
    # 50-byte packets (100000 bit/s) fits 115200 alone and not beside it.
    assert line_bits_per_s(200, 50, ascii_rate_hz=40, ascii_bytes=122) == 148800
    assert fits_baud(200, 50, 115200) and not fits_baud(200, 50, 115200, ascii_rate_hz=40, ascii_bytes=122)
    assert fits_baud(50, 50, 115200, ascii_rate_hz=40, ascii_bytes=122)  # 74200 bit/s
    with pytest.raises(Vn100Error):
        line_bits_per_s(1, 1, ascii_rate_hz=-1)


# ------------------------------------------------------------------------------- ASCII async output


def test_ascii_output_sentence_matches_the_documented_vnymr() -> None:
    line = ascii_output_sentence(14, ypr=(100.949, -7.33, 0.715), mag=(-0.0049, -0.2449, 0.5397),
                                 accel=(-1.258, -0.1, -9.701), gyro=(-0.000018, 0.001122, -0.000551))
    assert line == YMR  # byte for byte, checksum included (protocols.md §2.3)
    assert ASCII_OUTPUT_BYTES[14] == len(YMR) == 122
    assert ASCII_OUTPUT_BYTES == {0: 0, 1: 38, 10: 38, 11: 35, 12: 44, 13: 95, 14: 122}
    assert ASCII_OUTPUT_NAMES[14] == "VNYMR" and ascii_output_code("VNYMR") == 14 and ascii_output_code("off") == 0
    (ypr,) = decode(ascii_output_sentence(1, ypr=(-170.5, 2.25, -3.125)))
    assert ypr == AsciiSentence("VNYPR", ("-170.500", "+002.250", "-003.125"))
    for bad in (lambda: ascii_output_sentence(2), lambda: ascii_output_sentence(0),
                lambda: ascii_output_code("VNNOPE")):
        with pytest.raises(Vn100Error):
            bad()


@given(st.tuples(*[st.floats(-179.999, 179.999)] * 3), st.tuples(*[st.floats(-9.9999, 9.9999)] * 3),
       st.tuples(*[st.floats(-99.999, 99.999)] * 3), st.tuples(*[st.floats(-99.999999, 99.999999)] * 3))
def test_ascii_output_sentence_round_trips_at_its_nominal_size(
        ypr: tuple[float, float, float], mag: tuple[float, float, float],
        accel: tuple[float, float, float], gyro: tuple[float, float, float]) -> None:
    line = ascii_output_sentence(14, ypr=ypr, mag=mag, accel=accel, gyro=gyro)
    assert len(line) == ASCII_OUTPUT_BYTES[14]  # fixed width for every in-range value
    (ev,) = decode(line)
    assert isinstance(ev, Ymr)
    half = 1.001 / 2  # half a unit in the last printed digit (ties round to even), plus float slack
    assert (ev.yaw, ev.pitch, ev.roll) == pytest.approx(ypr, abs=half * 1e-3)
    assert ev.mag == pytest.approx(mag, abs=half * 1e-4) and ev.accel == pytest.approx(accel, abs=half * 1e-3)
    assert ev.gyro == pytest.approx(gyro, abs=half * 1e-6)


# ------------------------------------------------------------------------------- property tests

vec3 = st.tuples(*[st.floats(width=32, allow_nan=False)] * 3)
vec4 = st.tuples(*[st.floats(width=32, allow_nan=False)] * 4)
packet_values = st.fixed_dictionaries({}, optional={
    "common.TimeStartup": st.integers(0, 2**64 - 1),
    "common.YawPitchRoll": vec3,
    "common.Quaternion": vec4,
    "common.AngularRate": vec3,
    "common.Accel": vec3,
    "common.InsStatus": st.integers(0, 0xFFFF),
    "common.SyncInCnt": st.integers(0, 2**32 - 1),
    "time.GpsWeek": st.integers(0, 0xFFFF),
    "imu.Temp": st.floats(width=32, allow_nan=False),
    "imu.Mag": vec3,
    "attitude.YawPitchRoll": vec3,
    "attitude.DCM": st.tuples(*[st.floats(width=32, allow_nan=False)] * 9),
}).filter(bool)


@given(packet_values)
def test_round_trip_random_fields(values: dict[str, object]) -> None:
    raw = encode_binary_packet(values)
    (pkt,) = decode(raw)
    assert isinstance(pkt, BinaryPacket)
    assert pkt.fields == values
    assert encode_binary_packet(pkt.fields) == raw


def _stream_parts() -> st.SearchStrategy[bytes]:
    return st.one_of(st.sampled_from([OFFICIAL, SYNTH, YMR, *VERIFIED, b"\xfa", b"$", b"\r\n"]),
                     packet_values.map(encode_binary_packet), st.binary(max_size=20))


@given(st.lists(_stream_parts(), max_size=12), st.lists(st.integers(1, 64), min_size=1))
def test_chunking_gives_the_same_events(parts: list[bytes], sizes: list[int]) -> None:
    stream = b"".join(parts)
    whole = Decoder()
    expected = whole.feed(stream)
    dec = Decoder()
    got: list[Event] = []
    pos, i = 0, 0
    while pos < len(stream):
        n = sizes[i % len(sizes)]
        got += dec.feed(stream[pos:pos + n])
        pos += n
        i += 1
    assert got == expected
    assert dec.buffered == whole.buffered and dec.discarded == whole.discarded


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_fuzz_arbitrary_bytes_never_raise(data: bytes) -> None:
    dec = Decoder()
    for i in range(0, len(data), 97):
        dec.feed(data[i:i + 97])
        assert dec.buffered <= Decoder.max_buffer


@given(st.lists(st.sampled_from([b"\xfa", b"$", b"\x01", b"\x09\x00", b"*", b"\r\n", b"\xff"]) |
                st.binary(max_size=8), max_size=40).map(b"".join))
def test_fuzz_sync_heavy_bytes_never_raise(data: bytes) -> None:
    for ev in decode(data):
        if isinstance(ev, BinaryPacket):
            assert crc16(ev.raw[1:]) == 0


@given(st.binary(max_size=800), packet_values)
def test_valid_packet_after_any_garbage_prefix_is_decoded(prefix: bytes, values: dict[str, object]) -> None:
    raw = encode_binary_packet(values)
    # The garbage may leave an unfinished frame open; at most one max-length frame of padding
    # with no sync bytes closes any candidate before the packet (as on a real line).
    events = decode(prefix + b"\x00" * MAX_PACKET_SIZE + raw)
    assert isinstance(events[-1], BinaryPacket) and events[-1].raw == raw
    # Without padding the packet is still found: a candidate swallowing it fails its CRC and
    # the search restarts one byte later (trailing padding closes any still-open candidate).
    events = decode(prefix + raw + b"\x00" * MAX_PACKET_SIZE)
    assert raw in [e.raw for e in events if isinstance(e, BinaryPacket)]


def test_garbage_prefix_without_sync_bytes_is_discarded() -> None:
    dec = Decoder()
    assert not_rejected(dec.feed(bytes(range(0x25, 0xF9)) + OFFICIAL)) == decode(OFFICIAL)
    assert dec.discarded == 0xF9 - 0x25 and dec.buffered == 0


def test_bench_decode_reports_consistent_figures() -> None:
    # the speed itself is a benchmark figure (idrive bench), not a timed test: a loaded machine missed
    # the old floor of 50x the line rate
    result = bench_decode(0.2)
    assert result["mb_per_s"] > 0
    assert result["line_rate_multiple_921600"] == pytest.approx(result["mb_per_s"] * 1e6 / 92160)
    assert math.isfinite(result["packets_per_s"]) and result["packets_per_s"] > 0
