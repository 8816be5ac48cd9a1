"""The UBX reading path of the daemon (UbxFramer -> pyubx2 parse -> UbxFixAssembler) on every
real log in ../shared/data/ubx, corrupt ones included, plus synthetic streams and the NAV-PVT /
NAV-HPPOSLLH encoder round trip."""

from __future__ import annotations

import io
import math
import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyubx2 import ERR_IGNORE, GET, UBX_PROTOCOL, UBXMessage, UBXReader

from odonetd.gnss.fix import FixType, GnssFix
from odonetd.gnss.ubx_fix import SECONDS_PER_WEEK, UbxFixAssembler, encode_nav_hpposllh, encode_nav_pvt, gps_time_of
from odonetd.gnss.ubx_stream import UbxFramer, UbxStream, parse_frame, ubx_frame

# ------------------------------------------------------------------------------------------
# Every real log


SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _log_files() -> list[Path]:
    d = SHARED_DATA / "ubx"
    return sorted(p for p in d.iterdir() if p.is_file()) if d.is_dir() else []


_CACHE: dict[Path, dict] = {}


def _read(path: Path) -> dict:
    """Framer + parser over the whole file, and pyubx2's own count (both cached per file)."""
    if path not in _CACHE:
        data = path.read_bytes()
        framer = UbxFramer()
        frames = framer.feed(data)
        frames += framer.close()
        msgs, parse_errors = [], 0
        for raw in frames:
            try:
                msgs.append(parse_frame(raw))
            except ValueError:
                parse_errors += 1
        reader = UBXReader(io.BufferedReader(io.BytesIO(data)), protfilter=UBX_PROTOCOL, quitonerror=ERR_IGNORE)
        reference = [raw for raw, parsed in reader if parsed is not None]
        _CACHE[path] = dict(data=data, frames=frames, counters=framer.counters.as_dict(), msgs=msgs,
                            parse_errors=parse_errors, reference=reference)
    return _CACHE[path]


def _fixes(msgs) -> tuple[list[GnssFix], UbxFixAssembler]:
    asm = UbxFixAssembler()
    fixes = [f for f in (asm.push(m) for m in msgs) if f is not None]
    last = asm.flush()
    if last is not None:
        fixes.append(last)
    return fixes, asm


def test_all_logs_present(ubx_dir):
    names = {p.name for p in _log_files()}
    assert {"ublox-zed-f9p-hp.log", "ublox-zed-f9p-rtk.log", "pyubx2-BADCK2.log"} <= names
    assert len(names) >= 16


@pytest.mark.parametrize("path", _log_files(), ids=lambda p: p.name)
def test_good_message_count_matches_pyubx2(path, ubx_dir):
    r = _read(path)
    assert len(r["msgs"]) == len(r["reference"]), r["counters"]
    assert [m.serialize() for m in r["msgs"]] == r["reference"]
    assert r["parse_errors"] == 0


@pytest.mark.parametrize("path", _log_files(), ids=lambda p: p.name)
def test_random_chunks_give_the_same_result(path, ubx_dir):
    r = _read(path)
    rng = random.Random(path.name)
    framer = UbxFramer()
    frames = []
    data = r["data"]
    pos = 0
    while pos < len(data):
        n = rng.randint(1, 4096)
        frames += framer.feed(data[pos : pos + n])
        pos += n
        assert framer.buffered <= framer.max_payload + 8
    frames += framer.close()
    assert frames == r["frames"]
    assert framer.counters.as_dict() == r["counters"]


def test_corrupt_logs_are_counted(ubx_dir):
    c = {p.name: _read(p)["counters"] for p in _log_files()}
    assert c["pyubx2-BADCK2.log"]["bad_checksum"] >= 1
    assert c["pyubx2-MIXED3BADCK.log"]["bad_checksum"] >= 1
    assert c["pyubx2-BADEOF1.log"]["truncated"] == 1
    assert c["pyubx2-MIXED-RTCM3BADCRC.log"]["rtcm3"] >= 1 and c["pyubx2-MIXED-RTCM3BADCRC.log"]["nmea"] >= 1
    assert c["ublox-zed-f9p-rtk.log"]["comment_lines"] >= 10  # gpsd's '#' header
    assert c["gnssimu-walk0827-rtk.ubx"]["nmea"] > 1000


def _by_name(name: str) -> dict:
    return _read(SHARED_DATA / "ubx" / name)


def _check_static_fixes(fixes: list[GnssFix], msgs, lat_deg: float, lon_deg: float):
    week_of = {m.iTOW: m.week for m in msgs if m.identity == "NAV-TIMEGPS"}
    assert fixes
    for f in fixes:
        week, itow = gps_time_of(f.t_s)
        assert week == week_of[itow], "GPS week differs from NAV-TIMEGPS"
        assert abs(math.degrees(f.lat_rad) - lat_deg) < 1e-3 and abs(math.degrees(f.lon_rad) - lon_deg) < 1e-3
        assert np.all(f.sd_ned_m > 0) and np.all(f.sd_ned_m < 50) and f.sd_ned_m[0] == f.sd_ned_m[1]
        assert np.linalg.norm(f.v_n) < 1.0 and 0 < f.sd_v_mps < 5
        assert f.num_sv >= 5
    t = np.array([f.t_s for f in fixes])
    assert np.all(np.diff(t) > 0)


def test_zed_f9p_hp_log_gives_high_precision_fixes(ubx_dir):
    r = _by_name("ublox-zed-f9p-hp.log")
    fixes, asm = _fixes(r["msgs"])
    assert len(fixes) == asm.counters.pvt == 29
    # the first epoch goes out before any NAV-HPPOSLLH is known; every later one is combined
    assert asm.counters.hp_combined == 28 and asm.counters.hp_mismatch == 0
    assert all(f.fix_type == FixType.SINGLE for f in fixes)
    _check_static_fixes(fixes, r["msgs"], -45.8775, 170.5001)
    hp = {m.iTOW: m for m in r["msgs"] if m.identity == "NAV-HPPOSLLH"}
    last = fixes[-1]
    _, itow = gps_time_of(last.t_s)
    assert math.degrees(last.lat_rad) == pytest.approx(hp[itow].lat, abs=1e-12)
    assert last.h_m == pytest.approx(hp[itow].height / 1000, abs=1e-9)
    assert np.diff([f.t_s for f in fixes]) == pytest.approx(1.0)


def test_zed_f9p_rtk_log_gives_rtk_float_fixes(ubx_dir):
    r = _by_name("ublox-zed-f9p-rtk.log")
    fixes, asm = _fixes(r["msgs"])
    assert len(fixes) == 10 and all(f.fix_type == FixType.RTK_FLOAT for f in fixes)
    _check_static_fixes(fixes, r["msgs"], 47.1291, 15.2120)
    assert all(f.sd_ned_m[0] < 1.0 for f in fixes)
    assert all(860 < f.h_m < 880 for f in fixes)


def test_walk_log_has_rtk_fixed_and_float(ubx_dir):
    fixes, asm = _fixes(_by_name("gnssimu-walk0827-rtk.ubx")["msgs"])
    kinds = {f.fix_type for f in fixes}
    assert {FixType.RTK_FIXED, FixType.RTK_FLOAT} <= kinds
    assert len(fixes) == 536
    dt = np.diff([f.t_s for f in fixes])
    assert np.median(dt) == pytest.approx(0.25)
    assert max(np.linalg.norm(f.v_n[:2]) for f in fixes) < 4.0  # a walk


def test_car_trip_reaches_motorway_speed(ubx_dir):
    fixes, asm = _fixes(_by_name("pygpsclient-ubxcartrip.log")["msgs"])
    top = max(np.linalg.norm(f.v_n[:2]) for f in fixes)
    assert 25.0 < top < 40.0
    assert asm.counters.fixes == len(fixes) > 800


# ------------------------------------------------------------------------------------------
# Synthetic streams for the framer


def _nmea(body: str) -> bytes:
    x = 0
    for ch in body.encode():
        x ^= ch
    return f"${body}*{x:02X}\r\n".encode()


def _rtcm3(payload: bytes) -> bytes:
    from odonetd.gnss.ubx_stream import _crc24q

    head = bytes([0xD3, len(payload) >> 8, len(payload) & 0xFF]) + payload
    return head + _crc24q(head).to_bytes(3, "big")


EOE = ubx_frame(0x01, 0x61, (1234).to_bytes(4, "little"))


def test_mixed_protocols_are_separated():
    stream = (b"# a log header\n# second line\n" + EOE + _nmea("GNGGA,1,2,3") + _rtcm3(b"\x3e\xd0" + bytes(20))
              + EOE + b"\x00\x01garbage" + EOE)
    f = UbxFramer()
    assert f.feed(stream) == [EOE] * 3
    c = f.counters
    assert (c.comment_lines, c.nmea, c.rtcm3, c.garbage_bytes, c.bad_checksum) == (2, 1, 1, 9, 0)


def test_bad_nmea_and_rtcm_are_garbage_but_do_not_hide_ubx():
    bad_nmea = _nmea("GNRMC,x")[:-5] + b"*00\r\n"
    bad_rtcm = bytearray(_rtcm3(bytes(10)))
    bad_rtcm[-1] ^= 1
    f = UbxFramer()
    assert f.feed(bad_nmea + bytes(bad_rtcm) + EOE) == [EOE]
    assert f.counters.nmea == f.counters.rtcm3 == 0
    assert f.counters.garbage_bytes == len(bad_nmea) + len(bad_rtcm)
    # a UBX frame right after a '$' that never becomes a sentence is still found
    f = UbxFramer()
    assert f.feed(b"$GP" + EOE) == [EOE]


def test_hash_only_starts_a_comment_at_a_line_start():
    f = UbxFramer()
    assert f.feed(b"\x01#" + EOE) == [EOE]
    assert f.counters.comment_lines == 0 and f.counters.garbage_bytes == 2
    f = UbxFramer()
    assert f.feed(b"# comment cut by binary" + EOE) == [EOE]
    assert f.counters.comment_lines == 1


def test_truncated_frame_does_not_swallow_the_next_one():
    pvt = ubx_frame(0x01, 0x07, bytes(92))
    f = UbxFramer()
    assert f.feed(pvt[:40] + EOE + pvt) == [EOE, pvt]
    assert f.counters.bad_checksum == 1 and f.counters.garbage_bytes == 40


def test_oversized_length_and_bounded_buffer():
    f = UbxFramer(max_payload=1000)
    assert f.feed(b"\xb5\x62\x01\x07\xe9\x03" + EOE) == [EOE]  # claims 1001 bytes
    assert f.counters.bad_length == 1
    f.feed(random.Random(1).randbytes(500_000))
    assert f.buffered <= f.max_payload + 8
    f.feed(b"\xb5\x62\x01\x07\xe8\x03" + bytes(500))  # a 1000-byte frame in progress
    assert f.buffered == 506
    assert f.close() == []
    assert f.counters.truncated == 1 and f.buffered == 0


def test_stream_counts_unparseable_frames_without_raising():
    # checksum-valid but not parseable by pyubx2: RXM-RAWX announcing 3 measurements, holding none
    bad = ubx_frame(0x02, 0x15, bytes(11) + b"\x03" + bytes(4))
    with pytest.raises(ValueError):
        parse_frame(bad)
    s = UbxStream()
    assert [m.identity for m in s.feed(bad + EOE)] == ["NAV-EOE"]
    assert s.counters.frames_ok == 2 and s.counters.parse_errors == 1


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=2000), cut=st.integers(1, 300))
def test_arbitrary_bytes_never_raise(data, cut):
    s = UbxStream()
    for i in range(0, len(data), cut):
        s.feed(data[i : i + cut])
    s.close()
    assert s.framer.buffered == 0


# ------------------------------------------------------------------------------------------
# The assembler and the encoder


def _fix(**kw) -> GnssFix:
    base = dict(t_s=1_400_000_000.0, lat_rad=math.radians(47.1), lon_rad=math.radians(8.5), h_m=500.0,
                sd_ned_m=np.array([0.02, 0.02, 0.04]), v_n=np.array([10.0, -1.0, 0.1]), sd_v_mps=0.05,
                fix_type=FixType.RTK_FIXED, num_sv=20)
    base.update(kw)
    return GnssFix(**base)


def _run(stream: bytes) -> tuple[list[GnssFix], UbxFixAssembler]:
    return _fixes(UbxStream().feed(stream))


fix_types = st.sampled_from([t for t in FixType if t != FixType.NONE])
fixes = st.builds(
    _fix,
    t_s=st.floats(1e9, 2e9),
    lat_rad=st.floats(-89.9, 89.9).filter(lambda d: abs(d) > 1e-5).map(math.radians),  # FixScreen: not 0/0
    lon_rad=st.floats(-179.9, 179.9).map(math.radians),
    h_m=st.floats(-500.0, 9000.0),
    sd_ned_m=st.tuples(st.floats(0.005, 50), st.floats(0.005, 50), st.floats(0.005, 50)).map(np.array),  # FixScreen: >= 5 mm
    v_n=st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(-10, 10)).map(np.array),
    sd_v_mps=st.floats(0.001, 5.0),
    fix_type=fix_types,
    num_sv=st.integers(0, 60),
)


def _close(a: GnssFix, b: GnssFix, *, deg: float, h: float, sd: float):
    assert abs(a.t_s - b.t_s) <= 0.0005 + 1e-6
    assert abs(math.degrees(a.lat_rad) - math.degrees(b.lat_rad)) <= deg
    assert abs(math.degrees(a.lon_rad) - math.degrees(b.lon_rad)) <= deg
    assert abs(a.h_m - b.h_m) <= h
    assert np.all(np.abs(a.v_n - b.v_n) <= 0.0005 + 1e-9)
    assert abs(a.sd_v_mps - b.sd_v_mps) <= 0.0005 + 1e-9
    horizontal = max(b.sd_ned_m[0], b.sd_ned_m[1])
    assert abs(a.sd_ned_m[0] - horizontal) <= sd and abs(a.sd_ned_m[1] - horizontal) <= sd
    assert abs(a.sd_ned_m[2] - b.sd_ned_m[2]) <= sd
    assert a.fix_type == b.fix_type and a.num_sv == b.num_sv


@settings(max_examples=150, deadline=None)
@given(fix=fixes)
def test_pvt_and_hpposllh_round_trip(fix):
    (got,), asm = _run(encode_nav_hpposllh(fix) + encode_nav_pvt(fix) + EOE)
    assert asm.counters.hp_combined == 1
    _close(got, fix, deg=0.5e-9 + 1e-12, h=0.00005 + 1e-9, sd=0.00005 + 1e-9)


@settings(max_examples=100, deadline=None)
@given(fix=fixes)
def test_pvt_alone_round_trip(fix):
    (got,), asm = _run(encode_nav_pvt(fix))
    _close(got, fix, deg=0.5e-7 + 1e-12, h=0.0005 + 1e-9, sd=0.0005 + 1e-9)


def test_encoder_rounds_instead_of_truncating():
    # 47.12345678 deg is 471234567.8 units of 1e-7: pyubx2 alone would write ...567
    fix = _fix(lat_rad=math.radians(47.12345678), lon_rad=math.radians(-8.76543218))
    msg = UBXReader.parse(encode_nav_pvt(fix))
    assert round(msg.lat * 1e7) == 471234568 and round(msg.lon * 1e7) == -87654322


def test_encoder_refuses_misspelt_overrides_and_missing_sd():
    with pytest.raises(TypeError, match="gnssFixOK"):
        encode_nav_pvt(_fix(), gnssFixOK=0)  # pyubx2 calls it gnssFixOk
    with pytest.raises(ValueError):
        encode_nav_pvt(_fix(sd_ned_m=np.full(3, np.nan)))


@pytest.mark.parametrize("offset_s", [-30.0, -3.0, 0.0, 5.0, 17.0, 19.0, 300.0])
def test_week_boundary(offset_s):
    # around a week start GPS and UTC (18 s behind) fall in different weeks
    t = 2300 * SECONDS_PER_WEEK + offset_s
    (got,), _ = _run(encode_nav_pvt(_fix(t_s=t)))
    assert got.t_s == t


@pytest.mark.parametrize(
    "override, reason",
    [
        (dict(gnssFixOk=0), "not_fix_ok"),
        (dict(fixType=0), "no_position"),
        (dict(fixType=5), "no_position"),
        (dict(invalidLlh=1), "invalid_llh"),
        (dict(validDate=0), "no_time"),
        (dict(hAcc=0), "absurd"),
        (dict(height=25_000_000), "absurd"),
        (dict(velN=700_000), "absurd"),
    ],
)
def test_invalid_fixes_are_refused_and_counted(override, reason):
    fixes_, asm = _run(encode_nav_pvt(_fix(), **override))
    assert fixes_ == [] and getattr(asm.counters, reason) == 1


def test_week_from_timegps_when_the_date_is_not_valid():
    fix = _fix(t_s=2222 * SECONDS_PER_WEEK + 1000.5)
    week, itow = gps_time_of(fix.t_s)
    timegps = UBXMessage("NAV", "NAV-TIMEGPS", GET, iTOW=itow - 1000, week=week, leapS=18,
                         towValid=1, weekValid=1, leapSValid=1).serialize()
    (got,), asm = _run(timegps + encode_nav_pvt(fix, validDate=0, validTime=0))
    assert got.t_s == fix.t_s


def test_dead_reckoning_and_dgnss_fix_types():
    (dr,), _ = _run(encode_nav_pvt(_fix(fix_type=FixType.DEAD_RECKONING)))
    (dg,), _ = _run(encode_nav_pvt(_fix(fix_type=FixType.DGNSS)))
    assert dr.fix_type == FixType.DEAD_RECKONING and dg.fix_type == FixType.DGNSS


def test_pvt_waits_for_its_hpposllh_and_flushes_at_end_of_epoch():
    a, b, c = (_fix(t_s=1_400_000_000.0 + i, lat_rad=math.radians(47.1 + 1e-6 * i)) for i in range(3))
    asm = UbxFixAssembler()
    s = UbxStream()
    out = []
    for chunk in (encode_nav_pvt(a), encode_nav_hpposllh(a), EOE,  # first epoch: PVT goes at once
                  encode_nav_pvt(b), encode_nav_hpposllh(b),  # now held until its HPPOSLLH
                  encode_nav_pvt(c), EOE):  # its HPPOSLLH never comes: out at NAV-EOE
        got = [asm.push(m) for m in s.feed(chunk)]
        out.append([g for g in got if g is not None])
    assert [len(o) for o in out] == [1, 0, 0, 0, 1, 0, 1]
    assert asm.counters.hp_combined == 1 and asm.counters.fixes == 3


def test_hpposllh_that_disagrees_is_not_used():
    fix = _fix()
    far = _fix(lat_rad=fix.lat_rad + math.radians(1e-5))
    (got,), asm = _run(encode_nav_hpposllh(far) + encode_nav_pvt(fix))
    assert asm.counters.hp_mismatch == 1 and asm.counters.hp_combined == 0
    assert abs(math.degrees(got.lat_rad) - math.degrees(fix.lat_rad)) < 1e-7


def test_short_nav_pvt_is_refused():
    # pyubx2 parses a too-short NAV-PVT as zeros; the assembler must not believe it
    s, asm = UbxStream(), UbxFixAssembler()
    for m in s.feed(ubx_frame(0x01, 0x07, bytes(40))):
        assert asm.push(m) is None
    assert asm.counters.bad_length == 1 and asm.counters.pvt == 0


_pieces = st.one_of(
    st.binary(max_size=40),
    st.just(EOE),
    st.builds(lambda p: ubx_frame(0x01, 0x07, p), st.binary(min_size=92, max_size=92)),
    st.builds(lambda n: _nmea(f"GNGGA,{n},1.5,N"), st.integers(0, 10**6)),
    st.builds(_rtcm3, st.binary(max_size=60)),
    st.just(b"\n# comment line\r\n"),
    st.builds(lambda k: EOE[:k], st.integers(1, len(EOE) - 1)),  # a truncated frame
)


@settings(max_examples=150, deadline=None)
@given(pieces=st.lists(_pieces, max_size=30), cuts=st.lists(st.integers(1, 64), min_size=1, max_size=20))
def test_chunking_never_changes_the_result(pieces, cuts):
    stream = b"".join(pieces)
    whole = UbxFramer()
    want = whole.feed(stream)
    want += whole.close()
    f, got, pos, k = UbxFramer(), [], 0, 0
    while pos < len(stream):
        n = cuts[k % len(cuts)]
        got += f.feed(stream[pos : pos + n])
        pos, k = pos + n, k + 1
    got += f.close()
    assert got == want and f.counters == whole.counters
    # every complete frame put in is found, whatever precedes it
    assert sum(1 for p in pieces if p[:2] == b"\xb5\x62" and len(p) >= 12 and p in got) == sum(
        1 for p in pieces if p[:2] == b"\xb5\x62" and len(p) >= 12)
    assert len(got) >= sum(1 for p in pieces if p[:2] == b"\xb5\x62" and len(p) >= 12)


def test_close_finds_frames_hidden_behind_a_garbage_header_at_the_end():
    f = UbxFramer()
    assert f.feed(b"\xb5\x62\x00" + EOE) == []  # the garbage header claims 354 bytes
    assert f.close() == [EOE]
    assert f.counters.truncated == 1 and f.counters.garbage_bytes == 3
