"""Tests for the sans-IO Trimble NMEA and GSOF codecs (vectors from protocols.md §3.5–3.6)."""

from __future__ import annotations

import datetime as dt
import math
import struct
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.trimble import (
    Attitude,
    CurrentTime,
    Dop,
    Ecef,
    Gga,
    GsofDecoder,
    Gst,
    LatLonHeight,
    LocalZone,
    NmeaDecoder,
    Pjk,
    PositionTime,
    Rejected,
    Sentence,
    Sigma,
    TransmissionEnd,
    TrimbleError,
    TrimcommPacket,
    UnknownRecord,
    Velocity,
    encode_frame,
    encode_genout,
    encode_record,
    encode_sentence,
    nmea_checksum,
)

GGA = b"$GPGGA,172814.0,3723.46587704,N,12202.26957864,W,2,6,1.2,18.893,M,-25.669,M,2.0,0031*4F\r\n"
GST = b"$GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031*6A\r\n"
PJK1 = b"$PTNL,PJK,010717.00,081796,+732646.511,N,+1731051.091,E,1,05,2.7,EHT-28.345,M*7C\r\n"
PJK2 = b"$PTNL,PJK,202831.50,011112,+805083.350,N,+388997.346,E,10,09,1.5,GHT+25.478,M*77\r\n"
STREAM = GGA + GST + PJK1 + PJK2
GSOF_VECTOR = bytes.fromhex(
    "02 28 40 29 2A 00 00 01 0A 07 5B CA 00 08 98 0C 7F 05 03 02 18 3F ED 0A D2 C7 C6 3F 7D BF 9A"
    " CE E9 F3 7B EB D6 40 59 10 00 00 00 00 00 78 03"
)


def feed_chunks(decoder: NmeaDecoder | GsofDecoder, data: bytes, cuts: list[int]) -> list[object]:
    events: list[object] = []
    prev = 0
    for c in [*sorted(cuts), len(data)]:
        events += decoder.feed(data[prev:c])
        prev = c
    return events


# ----------------------------------------------------------------------------- NMEA vectors


def test_gga_vector() -> None:
    (ev,) = NmeaDecoder().feed(GGA)
    assert isinstance(ev, Gga)
    assert ev.talker == "GP"
    assert ev.utc_time == pytest.approx(17 * 3600 + 28 * 60 + 14.0)
    assert ev.lat_deg == pytest.approx(37 + 23.46587704 / 60, abs=1e-12)
    assert ev.lon_deg == pytest.approx(-(122 + 2.26957864 / 60), abs=1e-12)
    assert (ev.quality, ev.num_sats) == (2, 6)
    assert ev.hdop == pytest.approx(1.2)
    assert ev.altitude_m == pytest.approx(18.893)
    assert ev.geoid_sep_m == pytest.approx(-25.669)
    assert ev.dgps_age_s == pytest.approx(2.0)
    assert ev.station_id == 31
    with pytest.raises(AttributeError):
        ev.quality = 4  # type: ignore[misc]


def test_gst_vector() -> None:
    (ev,) = NmeaDecoder().feed(GST)
    assert isinstance(ev, Gst)
    assert ev.utc_time == pytest.approx(62894.0)
    assert (ev.rms, ev.semi_major_m, ev.semi_minor_m) == pytest.approx((0.006, 0.023, 0.020))
    assert ev.orientation_deg == pytest.approx(273.6)
    assert (ev.lat_sigma_m, ev.lon_sigma_m, ev.height_sigma_m) == pytest.approx((0.023, 0.020, 0.031))


def test_pjk_vectors() -> None:
    a, b = NmeaDecoder().feed(PJK1 + PJK2)
    assert isinstance(a, Pjk) and isinstance(b, Pjk)
    assert a.utc_time == pytest.approx(1 * 3600 + 7 * 60 + 17.0)
    assert a.date == dt.date(1996, 8, 17)
    assert a.northing_m == pytest.approx(732646.511)
    assert a.easting_m == pytest.approx(1731051.091)
    assert (a.quality, a.num_sats) == (1, 5)
    assert a.dop == pytest.approx(2.7)
    assert (a.height_kind, a.height_m) == ("EHT", pytest.approx(-28.345))
    assert b.utc_time == pytest.approx(20 * 3600 + 28 * 60 + 31.5)
    assert b.date == dt.date(2012, 1, 11)
    assert (b.northing_m, b.easting_m) == pytest.approx((805083.350, 388997.346))
    assert (b.quality, b.num_sats, b.height_kind) == (10, 9, "GHT")
    assert b.height_m == pytest.approx(25.478)


@pytest.mark.parametrize("date", ["133196", "AB1796", "0817", "08179612", "000096", "023096"])
def test_pjk_with_an_unreadable_date_keeps_its_position(date: str) -> None:
    (ev,) = NmeaDecoder().feed(encode_sentence(f"PTNL,PJK,010717.00,{date},+732646.511,N,+1731051.091,E,3,05,2.7,"
                                               f"EHT-28.345,M"))
    assert isinstance(ev, Pjk), ev
    assert ev.date is None and ev.unreadable == ("date",)
    assert (ev.northing_m, ev.easting_m, ev.height_m) == pytest.approx((732646.511, 1731051.091, -28.345))
    assert (ev.quality, ev.num_sats, ev.utc_time) == (3, 5, pytest.approx(3600 + 7 * 60 + 17.0))
    good = NmeaDecoder().feed(PJK1)[0]
    assert isinstance(good, Pjk) and good.unreadable == ()


def test_pjk_with_an_unreadable_position_is_still_rejected() -> None:
    (ev,) = NmeaDecoder().feed(encode_sentence("PTNL,PJK,010717.00,081796,+73x646.511,N,+1731051.091,E,3,05,2.7,"
                                               "EHT-28.345,M"))
    assert isinstance(ev, Rejected) and "malformed PTNL" in ev.reason


def test_pjk_empty_coordinates_when_no_coordinate_system() -> None:
    (ev,) = NmeaDecoder().feed(encode_sentence("PTNL,PJK,010717.00,081796,,N,,E,0,00,,EHT,M"))
    assert isinstance(ev, Pjk)
    assert (ev.northing_m, ev.easting_m, ev.height_m, ev.quality) == (None, None, None, 0)


def test_empty_gga_fields_are_none() -> None:
    (ev,) = NmeaDecoder().feed(encode_sentence("GNGGA,,,,,,0,00,,,M,,M,,"))
    assert isinstance(ev, Gga)
    assert ev.talker == "GN"
    assert (ev.utc_time, ev.lat_deg, ev.lon_deg, ev.quality, ev.hdop, ev.station_id) == (
        None, None, None, 0, None, None,
    )


def test_other_sentences_and_printed_bad_checksum() -> None:
    pjt_as_printed = b"$PTNL,PJT,NAD83(Conus),California Zone 4 0404,*51\r\n"  # does not verify (§3.6)
    events = NmeaDecoder().feed(
        pjt_as_printed
        + encode_sentence("PTNL,PJT,NAD83(Conus),California Zone 4 0404,")
        + encode_sentence("GPRMC,172814.0,A,3723.4658,N,12202.2695,W,0.1,45.0,081796,,")
        + encode_sentence("PGRME,15.0,M,45.0,M,25.0,M")
    )
    assert events[0] == Rejected("checksum mismatch", pjt_as_printed.rstrip())
    assert encode_sentence("PTNL,PJT,NAD83(Conus),California Zone 4 0404,").endswith(b"*5D\r\n")
    assert events[1] == Sentence("PTNL", "PJT", ("NAD83(Conus)", "California Zone 4 0404", ""))
    assert isinstance(events[2], Sentence) and (events[2].talker, events[2].name) == ("GP", "RMC")
    assert events[2].fields[1] == "A"
    assert events[3] == Sentence("P", "GRME", ("15.0", "M", "45.0", "M", "25.0", "M"))


def test_checksum_error_rejected_and_stream_goes_on() -> None:
    bad = GGA.replace(b"*4F", b"*4E")
    events = NmeaDecoder().feed(bad + GST + b"$GPGGA,1,2*ZZ\r\n" + PJK1)
    assert [type(e) for e in events] == [Rejected, Gst, Rejected, Pjk]
    assert events[0] == Rejected("checksum mismatch", bad.rstrip())


def test_resync_on_dollar_and_noise() -> None:
    d = NmeaDecoder()
    events = d.feed(b"\x00\xffnoise$GPGGA,17281" + GGA + b"junk" + GST)
    assert [type(e) for e in events] == [Rejected, Gga, Gst]
    assert events[0].reason.startswith("truncated")  # type: ignore[union-attr]
    assert d.discarded_bytes == len(b"\x00\xffnoise") + len(b"junk")


def test_malformed_known_sentences_rejected() -> None:
    d = NmeaDecoder()
    for body in (
        "GPGGA,172814.0,3723.4658,X,12202.2695,W,2,6,1.2,18.8,M,-25.6,M,,",  # bad hemisphere
        "GPGGA,172814.0,9123.4658,N,12202.2695,W,2,6,1.2,18.8,M,-25.6,M,,",  # lat > 90
        "GPGGA,172814.0,3723.4658,N,12202.2695,W,2,6,nan,18.8,M,-25.6,M,,",  # non-finite
        "GPGGA,256014.0,3723.4658,N,12202.2695,W,2,6,1.2,18.8,M,-25.6,M,,",  # hour 25
        "GPGGA,172814.0",  # too few fields
        "PTNL,PJK,010717.00,081796,+1.0,N,+2.0,E,1,0x,2.7,EHT-28.345,M",  # bad SV count (a date would be kept)
    ):
        (ev,) = d.feed(encode_sentence(body))
        assert isinstance(ev, Rejected), body
        assert ev.reason.startswith("malformed")


def test_line_length_bounded() -> None:
    d = NmeaDecoder(max_line=100)
    long = b"$GPXXX," + b"9" * 500
    events = d.feed(long[:250]) + d.feed(long[250:]) + d.feed(b"\r\n" + GGA)
    assert [type(e) for e in events] == [Rejected, Gga]
    assert events[0] == Rejected("sentence longer than max_line", long[:100])
    assert len(d._buf) == 0


def test_encode_sentence() -> None:
    gga_body = "GPGGA,172814.0,3723.46587704,N,12202.26957864,W,2,6,1.2,18.893,M,-25.669,M,2.0,0031"
    assert encode_sentence(gga_body) == GGA
    assert encode_sentence("$GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031") == GST
    for bad in ("", "GP*GGA", "GP$GGA", "GPGGA\r\n", "GPGGA,é"):
        with pytest.raises(TrimbleError):
            encode_sentence(bad)
    assert nmea_checksum(b"") == 0


@given(st.data())
def test_nmea_chunking_invariant(data: st.DataObject) -> None:
    stream = b"xx" + STREAM + b"$GPGGA,broken*00\r\n$GP" + PJK2 + b"\n\r" + GGA.replace(b"\r\n", b"\r")
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=20))
    whole = NmeaDecoder().feed(stream)
    assert [type(e) for e in whole] == [Gga, Gst, Pjk, Pjk, Rejected, Rejected, Pjk, Gga]
    assert feed_chunks(NmeaDecoder(), stream, cuts) == whole


@settings(max_examples=300)
@given(st.binary(max_size=600), st.data())
def test_nmea_fuzz_never_raises_and_resyncs(garbage: bytes, data: st.DataObject) -> None:
    d = NmeaDecoder(max_line=120)
    cuts = data.draw(st.lists(st.integers(0, len(garbage)), max_size=8))
    for ev in feed_chunks(d, garbage, cuts):
        assert isinstance(ev, Gga | Gst | Pjk | Sentence | Rejected)
    assert len(d._buf) <= 120
    # After any garbage, a valid sentence is decoded: its '$' resynchronises.
    events = d.feed(GGA)
    assert events[-1] == NmeaDecoder().feed(GGA)[0]


mutations = st.lists(
    st.tuples(st.sampled_from(["flip", "drop", "insert"]), st.integers(0, 10_000), st.integers(0, 255)),
    max_size=6,
)


def mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    buf = bytearray(data)
    for op, pos, val in ops:
        k = pos % (len(buf) + 1)
        if op == "insert":
            buf.insert(k, val)
        elif buf and k < len(buf):
            if op == "drop":
                del buf[k]
            else:
                buf[k] ^= val or 1
    return bytes(buf)


@settings(max_examples=300)
@given(mutations, st.data())
def test_nmea_fuzz_mutated_stream(ops: list[tuple[str, int, int]], data: st.DataObject) -> None:
    stream = mutate(STREAM * 2, ops)
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=8))
    events = feed_chunks(NmeaDecoder(), stream, cuts)
    assert feed_chunks(NmeaDecoder(), stream, []) == events
    # Never more events than '$' characters; intact sentences still decode.
    assert len(events) <= stream.count(b"$")
    if not ops:
        assert [type(e) for e in events] == [Gga, Gst, Pjk, Pjk] * 2


@given(
    st.floats(-89.999, 89.999),
    st.floats(-179.999, 179.999),
    st.integers(0, 8),
    st.integers(0, 99),
    st.floats(-500, 9000),
)
def test_gga_roundtrip(lat: float, lon: float, quality: int, sats: int, alt: float) -> None:
    def dm(v: float, width: int) -> str:
        deg = int(abs(v))
        return f"{deg:0{width}d}{(abs(v) - deg) * 60:011.8f}"

    body = (
        f"GNGGA,235959.50,{dm(lat, 2)},{'S' if lat < 0 else 'N'},{dm(lon, 3)},{'W' if lon < 0 else 'E'},"
        f"{quality},{sats:02d},0.9,{alt:.3f},M,47.1,M,,"
    )
    (ev,) = NmeaDecoder().feed(encode_sentence(body))
    assert isinstance(ev, Gga)
    assert ev.lat_deg == pytest.approx(lat, abs=1e-9)
    assert ev.lon_deg == pytest.approx(lon, abs=1e-9)
    assert (ev.quality, ev.num_sats, ev.utc_time) == (quality, sats, pytest.approx(86399.5))
    assert ev.altitude_m == pytest.approx(alt, abs=6e-4)


# ----------------------------------------------------------------------------- GSOF vectors


def test_gsof_synthesized_vector() -> None:
    events = GsofDecoder().feed(GSOF_VECTOR)
    assert events == [
        PositionTime(gps_ms=123456000, gps_week=2200, num_svs=12, flags1=0x7F, flags2=0x05, init_counter=3),
        LatLonHeight(math.radians(52.0), math.radians(-1.5), 100.25),
        TransmissionEnd(transmission=0x2A, status=0x28, pages=1),
    ]
    llh = events[1]
    assert isinstance(llh, LatLonHeight)
    assert (llh.lat_deg, llh.lon_deg, llh.height_m) == (pytest.approx(52.0), pytest.approx(-1.5), 100.25)


def test_gsof_encoder_reproduces_vector() -> None:
    recs = [
        encode_record(PositionTime(123456000, 2200, 12, 0x7F, 0x05, 3)),
        encode_record(LatLonHeight(math.radians(52.0), math.radians(-1.5), 100.25)),
    ]
    assert encode_genout(recs, 0x2A, status=0x28) == [GSOF_VECTOR]
    assert encode_frame(GSOF_VECTOR[4:-2], status=0x28) == GSOF_VECTOR
    assert GSOF_VECTOR[-2] == 0x78


def _llh_pages(tx: int) -> list[bytes]:
    recs = [encode_record(PositionTime(1000, 2300, 9, 0x3F, 0x05, 1)),
            encode_record(LatLonHeight(0.9, -0.02, 55.5)),
            encode_record(Ecef(3.9e6, -1.0e5, 5.0e6))]
    pages = encode_genout(recs, tx, max_page_bytes=30)  # 27 record bytes/page: records straddle pages
    assert len(pages) == 3
    return pages


def test_record_split_across_pages_reassembled() -> None:
    pages = _llh_pages(7)
    # The type-2 record (bytes 12..37 of the record stream) starts on page 0 and ends on page 1.
    events = GsofDecoder().feed(b"".join(pages))
    assert events == [
        PositionTime(1000, 2300, 9, 0x3F, 0x05, 1),
        LatLonHeight(0.9, -0.02, 55.5),
        Ecef(3.9e6, -1.0e5, 5.0e6),
        TransmissionEnd(7, 0, 3),
    ]


def test_page_from_other_transmission_not_mixed_in() -> None:
    a, b = _llh_pages(7), _llh_pages(8)
    d = GsofDecoder()
    events = d.feed(a[0] + b[1] + a[1] + a[2])
    # b[1] is a stray (its page 0 was lost): rejected alone, and the epoch in progress still completes.
    assert events[0] == Rejected("page 1 of transmission 8 without its page 0 (transmission 7 goes on)", b[1])
    assert events[1:] == GsofDecoder().feed(b"".join(a))
    # A new page 0 discards an incomplete transmission, then the new one decodes.
    events = d.feed(a[0] + a[1] + b[0] + b[1] + b[2])
    assert isinstance(events[0], Rejected) and "incomplete transmission 7" in events[0].reason
    assert events[1:] == GsofDecoder().feed(b"".join(b))


def test_stray_and_repeated_pages_do_not_discard_the_epoch_in_progress() -> None:
    a, b, c = _llh_pages(7), _llh_pages(8), _llh_pages(9)
    whole = GsofDecoder().feed(b"".join(a))
    # a stray page of another transmission between every page, and a page of ours repeated
    events = GsofDecoder().feed(a[0] + b[2] + a[1] + c[1] + a[1] + b[1] + a[2])
    rejected = [e.reason for e in events if isinstance(e, Rejected)]
    assert rejected == ["page 2 of transmission 8 without its page 0 (transmission 7 goes on)",
                        "page 1 of transmission 9 without its page 0 (transmission 7 goes on)",
                        "page 1/2 of transmission 7 repeated",
                        "page 1 of transmission 8 without its page 0 (transmission 7 goes on)"]
    assert [e for e in events if not isinstance(e, Rejected)] == whole
    # a page of ours skipped: the epoch cannot complete, and is said so
    events = GsofDecoder().feed(a[0] + a[2])
    assert [type(e) for e in events] == [Rejected, Rejected] and "out of sequence" in events[0].reason


def test_sigma_epoch_count_is_unsigned() -> None:
    body = struct.pack(">9fH", 0.01, 0.02, 0.03, 0.0, 0.04, 0.05, 0.06, 12.5, 1.0, 40000)
    (sig, _end) = GsofDecoder().feed(encode_genout([(12, body)], 1)[0])
    assert isinstance(sig, Sigma) and sig.num_epochs == 40000  # a signed read gave -25536
    assert encode_record(sig) == (12, body)
    (top, _) = GsofDecoder().feed(encode_genout([encode_record(replace(sig, num_epochs=65535))], 2)[0])
    assert isinstance(top, Sigma) and top.num_epochs == 65535
    with pytest.raises(TrimbleError):
        encode_record(replace(sig, num_epochs=-1))


def test_type_16_current_time_decoded() -> None:
    # GPS ms 345600000 (Thursday 00:00), week 2290, GPS-UTC 18 s, flags: time valid, offset valid
    body = struct.pack(">IHhB", 345_600_000, 2290, 18, 0x03)
    assert len(body) == 9  # Trimble: record length 09h
    (t, _end) = GsofDecoder().feed(encode_genout([(16, body)], 3)[0])
    assert t == CurrentTime(gps_ms=345_600_000, gps_week=2290, utc_offset_s=18, flags=3)
    assert t.time_valid and t.utc_offset_valid
    assert not CurrentTime(0, 0, 0, 0x02).time_valid and not CurrentTime(0, 0, 0, 0x01).utc_offset_valid
    assert encode_record(t) == (16, body)
    short = GsofDecoder().feed(encode_genout([(16, body[:8])], 4)[0])
    assert isinstance(short[0], Rejected) and "type 16 length 8 < 9" in short[0].reason


def test_page_out_of_sequence_rejected() -> None:
    a = _llh_pages(9)
    events = GsofDecoder().feed(a[0] + a[2] + a[1])
    assert all(isinstance(e, Rejected) for e in events)
    assert not any(isinstance(e, LatLonHeight) for e in events)


def test_checksum_and_etx_errors_rejected_and_stream_goes_on() -> None:
    bad_sum = bytearray(GSOF_VECTOR)
    bad_sum[-2] ^= 0x01
    bad_etx = bytearray(GSOF_VECTOR)
    bad_etx[-1] = 0x04
    bad_data = bytearray(GSOF_VECTOR)
    bad_data[20] ^= 0x10  # corrupt a double inside the LLH record
    d = GsofDecoder()
    # After a bad frame the decoder retries from the byte after its STX, so an 0x02 inside the
    # bad frame's data can open a candidate that waits for up to 261 bytes: pad the stream.
    events = d.feed(bytes(bad_sum) + bytes(bad_etx) + bytes(bad_data) + GSOF_VECTOR + bytes(261))
    rejected = [e for e in events if isinstance(e, Rejected)]
    assert rejected[0] == Rejected("Trimcomm checksum mismatch", bytes(bad_sum))
    assert Rejected("Trimcomm frame without ETX", bytes(bad_etx)) in rejected
    assert Rejected("Trimcomm checksum mismatch", bytes(bad_data)) in rejected
    assert [e for e in events if not isinstance(e, Rejected)] == GsofDecoder().feed(GSOF_VECTOR)


def test_unknown_record_skipped_by_length() -> None:
    recs = [(99, b"\xaa" * 17), encode_record(Dop(1.5, 0.9, 1.2, 0.8)), (200, b"")]
    events = GsofDecoder().feed(b"".join(encode_genout(recs, 3)))
    assert events == [
        UnknownRecord(99, 17),
        Dop(1.5, 0.8999999761581421, 1.2000000476837158, 0.800000011920929),
        UnknownRecord(200, 0),
        TransmissionEnd(3, 0, 1),
    ]


def test_record_overrun_and_short_record_rejected() -> None:
    # Type 9 claims 40 bytes but only 16 follow: overrun ends the walk.
    events = GsofDecoder().feed(encode_frame(bytes((1, 0, 0, 9, 40)) + b"\x00" * 16))
    assert isinstance(events[0], Rejected) and "overruns" in events[0].reason
    assert events[1] == TransmissionEnd(1, 0, 1)
    # A type-2 record shorter than 24 bytes is rejected but the next record is still read.
    data = bytes((2, 0, 0, 2, 4)) + b"\x00" * 4 + bytes((3, 24)) + b"\x00" * 24
    events = GsofDecoder().feed(encode_frame(data))
    assert isinstance(events[0], Rejected) and "length 4 < 24" in events[0].reason
    assert events[1] == Ecef(0.0, 0.0, 0.0)


def test_local_zone_order_configurable() -> None:
    body = struct.pack(">8s8s3d", b"WGS84", b"ZONE1", 1000.0, 2000.0, 3.5)
    pkt = encode_genout([(5, body)], 1)[0]
    (north_first, _) = GsofDecoder().feed(pkt)
    (east_first, _) = GsofDecoder(local_zone_north_first=False).feed(pkt)
    assert north_first == LocalZone("WGS84", "ZONE1", north_m=1000.0, east_m=2000.0, height_m=3.5)
    assert east_first == LocalZone("WGS84", "ZONE1", north_m=2000.0, east_m=1000.0, height_m=3.5)
    assert encode_record(east_first, local_zone_north_first=False) == (5, body)


def test_non_genout_packet_passed_through() -> None:
    assert GsofDecoder().feed(encode_frame(b"\x01\x02", packet_type=0x57, status=5)) == [
        TrimcommPacket(5, 0x57, b"\x01\x02")
    ]


def test_encoder_argument_errors() -> None:
    with pytest.raises(TrimbleError):
        encode_genout([], 256)
    with pytest.raises(TrimbleError):
        encode_genout([], 1, max_page_bytes=251)
    with pytest.raises(TrimbleError):
        encode_genout([(1, b"\x00" * 256)], 1)
    with pytest.raises(TrimbleError):
        encode_genout([(1, b"\x00" * 255)] * 300, 1, max_page_bytes=4)
    with pytest.raises(TrimbleError):
        encode_record(PositionTime(-1, 0, 0, 0, 0, 0))
    with pytest.raises(TrimbleError):
        encode_record(LocalZone("TOO-LONG-ID", "", 0.0, 0.0, 0.0))
    with pytest.raises(TrimbleError):
        encode_record(Dop(1e300, 0.0, 0.0, 0.0))
    with pytest.raises(TrimbleError):
        encode_frame(b"\x00" * 256)
    assert encode_genout([], 4) == [encode_frame(bytes((4, 0, 0)))]


@given(st.data())
def test_gsof_chunking_invariant(data: st.DataObject) -> None:
    stream = b"\x02\x00junk" + GSOF_VECTOR + b"".join(_llh_pages(5)) + b"\x00\x02" + GSOF_VECTOR + bytes(261)
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=20))
    whole = GsofDecoder().feed(stream)
    assert sum(isinstance(e, TransmissionEnd) for e in whole) == 3
    assert feed_chunks(GsofDecoder(), stream, cuts) == whole


@settings(max_examples=300)
@given(st.binary(max_size=800), st.data())
def test_gsof_fuzz_never_raises_and_resyncs(garbage: bytes, data: st.DataObject) -> None:
    d = GsofDecoder()
    cuts = data.draw(st.lists(st.integers(0, len(garbage)), max_size=8))
    feed_chunks(d, garbage, cuts)
    assert len(d._buf) <= 260
    # Any candidate frame the garbage left open is resolved within 261 bytes, then the
    # valid frame decodes (pad with zeros so the garbage cannot swallow it forever).
    events = d.feed(b"\x00" * 261 + GSOF_VECTOR)
    assert events[-3:] == GsofDecoder().feed(GSOF_VECTOR)


@settings(max_examples=200)
@given(st.binary(max_size=300))
def test_gsof_fuzz_framed_payloads(payload: bytes) -> None:
    """Valid frames with arbitrary GENOUT payloads exercise the page/record logic."""
    d = GsofDecoder()
    frames = [encode_frame(payload[k : k + 250]) for k in range(0, len(payload), 250)] or [encode_frame(b"")]
    for f in frames:
        d.feed(f)
    assert d.feed(GSOF_VECTOR)[-3:] == GsofDecoder().feed(GSOF_VECTOR)


@settings(max_examples=300)
@given(mutations, st.data())
def test_gsof_fuzz_mutated_stream(ops: list[tuple[str, int, int]], data: st.DataObject) -> None:
    clean = GSOF_VECTOR + b"".join(_llh_pages(5)) + b"".join(encode_genout([(99, bytes(30))], 6))
    stream = mutate(clean, ops) + bytes(261)
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=8))
    events = feed_chunks(GsofDecoder(), stream, cuts)
    assert feed_chunks(GsofDecoder(), stream, []) == events
    if not ops:
        assert sum(isinstance(e, TransmissionEnd) for e in events) == 3


f32 = st.floats(width=32, allow_nan=False)
f64 = st.floats(allow_nan=False)
u8 = st.integers(0, 255)
records = st.one_of(
    st.builds(PositionTime, st.integers(0, 2**32 - 1), st.integers(0, 65535), u8, u8, u8, u8),
    st.builds(LatLonHeight, f64, f64, f64),
    st.builds(Ecef, f64, f64, f64),
    st.builds(LocalZone, st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-", max_size=8),
              st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-", max_size=8), f64, f64, f64),
    st.builds(Velocity, u8, f32, f32, f32, st.none() | f32),
    st.builds(Dop, f32, f32, f32, f32),
    st.builds(Sigma, f32, f32, f32, f32, f32, f32, f32, f32, f32, st.integers(0, 65535)),
    st.builds(CurrentTime, st.integers(0, 2**32 - 1), st.integers(0, 65535), st.integers(-32768, 32767), u8),
    st.builds(Attitude, st.integers(0, 2**32 - 1), u8, u8, u8, f64, f64, f64, f64,
              st.integers(0, 65535).map(lambda p: p / 10.0),
              st.none() | st.tuples(f32, f32, f32, f32, f32, f32, f32)),
)


@settings(max_examples=200)
@given(st.lists(records, max_size=12), st.integers(0, 255), st.integers(24, 250), st.booleans())
def test_gsof_roundtrip(recs: list[object], tx: int, page_bytes: int, north_first: bool) -> None:
    encoded = [encode_record(r, local_zone_north_first=north_first) for r in recs]  # type: ignore[arg-type]
    pages = encode_genout(encoded, tx, max_page_bytes=page_bytes, status=0x08)
    assert all(len(p) <= page_bytes + 6 for p in pages)
    events = GsofDecoder(local_zone_north_first=north_first).feed(b"".join(pages))
    assert events == [*recs, TransmissionEnd(tx, 0x08, len(pages))]


@settings(max_examples=200)
@given(st.lists(records, min_size=1, max_size=8), st.integers(0, 255), st.data())
def test_gsof_epoch_survives_stray_pages_of_other_transmissions(recs: list[object], tx: int,
                                                                data: st.DataObject) -> None:
    pages = encode_genout([encode_record(r) for r in recs], tx, max_page_bytes=40)  # type: ignore[arg-type]
    stream = b""
    for page in pages:
        stream += page
        for _ in range(data.draw(st.integers(0, 2))):  # strays: another transmission, never its page 0
            other = data.draw(st.integers(0, 255).filter(lambda t: t != tx))
            page_no = data.draw(st.integers(1, 5))
            body = data.draw(st.binary(max_size=60))
            stream += encode_frame(bytes((other, page_no, data.draw(st.integers(page_no, 6)))) + body)
    events = GsofDecoder().feed(stream)
    assert [e for e in events if not isinstance(e, Rejected)] == [*recs, TransmissionEnd(tx, 0, len(pages))]
    assert all("without its page 0" in e.reason for e in events if isinstance(e, Rejected))


@given(st.text(alphabet="0123456789ABCDEFZ-./ ", min_size=0, max_size=9).filter(lambda t: "," not in t))
def test_pjk_position_kept_whatever_the_date_field(date: str) -> None:
    (ev,) = NmeaDecoder().feed(encode_sentence(f"PTNL,PJK,010717.00,{date},+100.5,N,+200.25,E,3,05,2.7,EHT1.5,M"))
    assert isinstance(ev, Pjk)
    assert (ev.northing_m, ev.easting_m, ev.height_m) == (100.5, 200.25, 1.5)
    assert (ev.date is None) == (ev.unreadable == ("date",) or date.strip() == "")
