"""The CAN output frames: the DBC is generated from the layout table and current, cantools
decodes every frame type to the same values as our decoder (and encodes the same bytes), round
trips over every field's whole range, "not available" encodings, E2E CRC and counter, J1939."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import can_frames as C
from firmware_protocol.can_frames import (
    AlignmentStatus,
    AliveCounter,
    Ccvs1Frame,
    E2EError,
    FusionMode,
    PseudoOdoFrame,
    SpeedFrame,
    StatusFrame,
)
from firmware_protocol.crc import CRC8_SAE_J1850_CHECK, crc8_sae_j1850
from odonetd.gnss.fix import FixType

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "firmware_protocol" / "odonetd.dbc"


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC))


def test_committed_dbc_is_generated_from_the_layout_table():
    r = subprocess.run([sys.executable, str(REPO / "tools" / "gen_dbc.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout


def test_dbc_declares_every_frame_with_its_ids(db):
    ids = C.frame_ids()
    assert db.get_message_by_name("ODONETD_SPEED").frame_id == ids["ODONETD_SPEED"] == 0x2A0
    assert db.get_message_by_name("ODONETD_STATUS").frame_id == 0x2A1
    assert db.get_message_by_name("ODONETD_PSEUDO_ODO").frame_id == 0x2A2
    ccvs1 = db.get_message_by_name("CCVS1")
    assert ccvs1.is_extended_frame and ccvs1.frame_id == C.ccvs1_can_id() == 0x18FEF180
    for name, lay in C.LAYOUTS.items():
        msg = db.get_message_by_name(name)
        assert msg.length == 8 and msg.cycle_time == lay.cycle_ms
        assert {s.name for s in msg.signals} == {s.name for s in lay.signals}


# ------------------------------------------------------------------------------------------
# Strategies over each field's whole range (values exactly representable at the scale)


def _signal(frame: str, attr: str) -> C.Signal:
    return next(s for s in C.LAYOUTS[frame].signals if s.attr == attr)


def _values(frame: str, attr: str, *, optional: bool = True):
    s = _signal(frame, attr)
    lo, hi = s.raw_range
    if s.kind == "float":
        v = st.integers(lo, hi).map(s.physical)
    elif s.kind == "bool":
        v = st.booleans()
    elif s.kind == "enum":
        v = st.sampled_from(list(s.enum_cls))
    else:
        v = st.integers(lo, hi)
    return st.one_of(st.none(), v) if optional and s.na is not None else v


counter = st.integers(0, 15)
speed_frames = st.builds(
    SpeedFrame,
    speed_mps=_values("ODONETD_SPEED", "speed_mps"),
    speed_sd_mps=_values("ODONETD_SPEED", "speed_sd_mps"),
    valid=st.booleans(), zero_velocity=st.booleans(), gnss_aided=st.booleans(), degraded=st.booleans(),
    direction_unknown=st.booleans(),
    latency_ms=_values("ODONETD_SPEED", "latency_ms"),
    counter=counter,
)
status_frames = st.builds(
    StatusFrame,
    fusion_mode=st.sampled_from(list(FusionMode)),
    gnss_fix_type=st.one_of(st.none(), st.sampled_from(list(FixType))),
    alignment=st.sampled_from(list(AlignmentStatus)),
    imu_stale=st.booleans(), gnss_stale=st.booleans(),
    input_errors=st.integers(0, 65535), output_errors=st.integers(0, 65535),
    gnss_age_s=_values("ODONETD_STATUS", "gnss_age_s"),
    counter=counter,
)
odo_frames = st.builds(
    PseudoOdoFrame,
    net_speed_raw_mps=_values("ODONETD_PSEUDO_ODO", "net_speed_raw_mps"),
    net_speed_filtered_mps=_values("ODONETD_PSEUDO_ODO", "net_speed_filtered_mps"),
    odo_scale=_values("ODONETD_PSEUDO_ODO", "odo_scale"),
    odo_offset_mps=_values("ODONETD_PSEUDO_ODO", "odo_offset_mps"),
    counter=counter,
)
ccvs1_frames = st.one_of(
    st.builds(Ccvs1Frame, wheel_speed_kmh=_values("CCVS1", "wheel_speed_kmh")),
    st.just(Ccvs1Frame(None, error=True)),
)
any_frame = st.one_of(speed_frames, status_frames, odo_frames, ccvs1_frames)


def _name(frame) -> str:
    return C._layout_for(frame).name


def _can_id(name: str) -> int:
    return C.ccvs1_can_id() if name == "CCVS1" else C.frame_ids()[name]


@settings(max_examples=400, deadline=None)
@given(frame=any_frame)
def test_round_trip_every_frame_type(frame):
    data = C.encode(frame)
    assert len(data) == 8
    assert C.decode(_name(frame), data) == frame


def _expected_cantools(s: C.Signal, value):
    """What cantools (decode_choices=True) shows for our attribute value."""
    if value is None:
        return "NOT_AVAILABLE"
    if s.kind == "enum":
        return value.name
    if s.kind == "bool":
        return int(value)
    return value


@settings(max_examples=400, deadline=None)
@given(frame=any_frame)
def test_cantools_decodes_the_same_values(db, frame):
    name = _name(frame)
    data = C.encode(frame)
    decoded = db.decode_message(_can_id(name), data, decode_choices=True)
    lay = C.LAYOUTS[name]
    for s in lay.signals:
        got = decoded[s.name]
        if s.kind == "crc":
            assert got == data[0]
            continue
        if name == "CCVS1" and frame.error:
            assert str(got) == "ERROR"
            continue
        want = _expected_cantools(s, getattr(frame, s.attr))
        if isinstance(want, float):
            assert isinstance(got, (int, float)) and math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-12), s.name
        else:
            assert str(got) == str(want) if isinstance(want, str) else got == want, s.name


@settings(max_examples=200, deadline=None)
@given(frame=any_frame)
def test_cantools_encodes_the_same_bytes(db, frame):
    """Re-encode cantools' raw decoding with cantools: same signal bits as ours."""
    name = _name(frame)
    data = C.encode(frame)
    can_id = _can_id(name)
    raw = db.decode_message(can_id, data, decode_choices=False, scaling=False)
    again = db.encode_message(can_id, raw, scaling=False, strict=False)
    covered = 0
    for s in C.LAYOUTS[name].signals:
        covered |= ((1 << s.length) - 1) << s.start
    mask = covered.to_bytes(8, "little")
    assert bytes(a & m for a, m in zip(again, mask)) == bytes(a & m for a, m in zip(data, mask))


# ------------------------------------------------------------------------------------------
# Not available, saturation, refusals


def test_speed_not_available_while_initialising(db):
    data = C.encode_speed(SpeedFrame.not_available(counter=3))
    assert data[2:4] == b"\x00\x80" and data[4:6] == b"\xff\xff" and data[7] == 0xFF
    back = C.decode_speed(data)
    assert back.speed_mps is None and back.speed_sd_mps is None and not back.valid and back.latency_ms is None
    shown = db.decode_message(0x2A0, data)
    assert shown["SPEED_Speed"] == "NOT_AVAILABLE" and shown["SPEED_Valid"] == 0


def test_status_and_odo_not_available(db):
    data = C.encode_status(StatusFrame())
    assert C.decode_status(data).gnss_fix_type is None
    assert db.decode_message(0x2A1, data)["STATUS_GnssFixType"] == "NOT_AVAILABLE"
    odo = C.decode_pseudo_odo(C.encode_pseudo_odo(PseudoOdoFrame()))
    assert odo == PseudoOdoFrame()


def test_counters_and_sd_saturate():
    f = C.decode_status(C.encode_status(StatusFrame(input_errors=10**6, output_errors=70000, gnss_age_s=1000)))
    assert (f.input_errors, f.output_errors, f.gnss_age_s) == (65535, 65535, 254)
    s = C.decode_speed(C.encode_speed(SpeedFrame(speed_mps=1.0, speed_sd_mps=1e6, latency_ms=999)))
    assert s.speed_sd_mps == 65.534 and s.latency_ms == 254


@pytest.mark.parametrize(
    "frame, what",
    [
        (SpeedFrame(speed_mps=400.0), "speed_mps"),
        (SpeedFrame(speed_mps=float("nan")), "speed_mps"),
        (SpeedFrame(counter=16), "counter"),
        (SpeedFrame(valid=1), "valid"),  # type: ignore[arg-type]
        (PseudoOdoFrame(odo_scale=1.3), "odo_scale"),
        (Ccvs1Frame(wheel_speed_kmh=251.0), "wheel_speed_kmh"),
        (Ccvs1Frame(wheel_speed_kmh=-1.0), "wheel_speed_kmh"),
    ],
)
def test_out_of_range_values_are_refused(frame, what):
    with pytest.raises(ValueError, match=what):
        C.encode(frame)


def test_speed_resolution_is_rounded_not_truncated():
    assert C.decode_speed(C.encode_speed(SpeedFrame(speed_mps=12.3449))).speed_mps == 12.34
    assert C.decode_speed(C.encode_speed(SpeedFrame(speed_mps=12.3451))).speed_mps == 12.35
    assert C.decode_speed(C.encode_speed(SpeedFrame(speed_mps=-0.006))).speed_mps == -0.01


# ------------------------------------------------------------------------------------------
# E2E: CRC and alive counter


def test_crc8_sae_j1850_autosar_vectors():
    # AUTOSAR SWS CRC Library, Crc_CalculateCRC8 check values
    assert crc8_sae_j1850(b"123456789") == CRC8_SAE_J1850_CHECK == 0x4B
    for data, crc in [("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
                      ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74)]:
        assert crc8_sae_j1850(bytes.fromhex(data)) == crc


def test_every_single_bit_error_is_detected():
    data = C.encode_speed(SpeedFrame(speed_mps=13.37, speed_sd_mps=0.2, valid=True, counter=9))
    for bit in range(64):
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(E2EError):
            C.decode_speed(bytes(bad))


def test_data_id_is_part_of_the_crc():
    data = C.encode_status(StatusFrame(fusion_mode=FusionMode.GNSS_AIDED))
    with pytest.raises(E2EError):
        C.decode_status(data, data_id=C.DATA_IDS["ODONETD_STATUS"] + 1)
    # a SPEED payload sent under STATUS's ID is refused too
    with pytest.raises(E2EError):
        C.decode_status(C.encode_speed(SpeedFrame()))
    other = C.encode_status(StatusFrame(), data_id=0x1234)
    assert C.decode_status(other, data_id=0x1234) == StatusFrame()
    assert C.e2e_crc(0x1234, other) == other[0]


def test_wrong_length_is_refused():
    with pytest.raises(E2EError):
        C.decode_speed(b"\x00" * 7)


def test_alive_counter_wraps():
    c = AliveCounter()
    assert [c.next() for _ in range(18)] == list(range(16)) + [0, 1]


# ------------------------------------------------------------------------------------------
# J1939 CCVS1


def test_ccvs1_layout():
    data = C.encode_ccvs1(Ccvs1Frame(88.5))
    assert data == bytes([0xFF, 0x80, 0x58, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])  # 88.5 * 256 = 0x5880
    assert C.encode_ccvs1(Ccvs1Frame(None)) == b"\xff" * 8
    assert C.encode_ccvs1(Ccvs1Frame(None, error=True))[1:3] == b"\x00\xfe"


def test_ccvs1_decodes_j1939_indicator_ranges():
    def frame(raw: int) -> bytes:
        return b"\xff" + raw.to_bytes(2, "little") + b"\xff" * 5

    assert C.decode_ccvs1(frame(0xFAFF)) == Ccvs1Frame(0xFAFF / 256)
    assert C.decode_ccvs1(frame(0xFB00)) == Ccvs1Frame(None)  # reserved range: not a value
    assert C.decode_ccvs1(frame(0xFE17)) == Ccvs1Frame(None, error=True)
    assert C.decode_ccvs1(frame(0xFF00)) == Ccvs1Frame(None)


def test_ccvs1_from_speed():
    assert C.Ccvs1Frame.from_speed_mps(-10.0) == Ccvs1Frame(36.0)  # SPN 84 is a magnitude
    assert C.Ccvs1Frame.from_speed_mps(None) == Ccvs1Frame(None)
    assert C.Ccvs1Frame.from_speed_mps(5.0, valid=False) == Ccvs1Frame(None)
    assert C.Ccvs1Frame.from_speed_mps(100.0) == Ccvs1Frame(None, error=True)  # 360 km/h


def test_j1939_ids():
    assert C.ccvs1_can_id(0x00) == 0x18FEF100
    assert C.ccvs1_can_id(0x17, priority=3) == 0x0CFEF117
    with pytest.raises(ValueError):
        C.ccvs1_can_id(0xFE)  # the null address
    with pytest.raises(ValueError):
        C.ccvs1_can_id(0x80, priority=8)


def test_base_id_is_configurable():
    assert C.frame_ids(0x100) == {"ODONETD_SPEED": 0x100, "ODONETD_STATUS": 0x101, "ODONETD_PSEUDO_ODO": 0x102}
    with pytest.raises(ValueError):
        C.frame_ids(0x7FE)


def test_frames_over_a_python_can_virtual_bus(db):
    """What a third-party tool would do: receive from the bus and decode with the DBC."""
    tx = can.Bus(interface="virtual", channel="odonetd-test-can-frames")
    rx = can.Bus(interface="virtual", channel="odonetd-test-can-frames")
    try:
        speed = SpeedFrame(speed_mps=8.25, speed_sd_mps=0.12, valid=True, gnss_aided=True, latency_ms=4, counter=2)
        tx.send(can.Message(arbitration_id=0x2A0, data=C.encode_speed(speed), is_extended_id=False))
        tx.send(can.Message(arbitration_id=C.ccvs1_can_id(), data=C.encode_ccvs1(Ccvs1Frame(29.7)), is_extended_id=True))
        m1, m2 = rx.recv(1.0), rx.recv(1.0)
        assert C.decode_speed(m1.data) == speed
        assert db.decode_message(m1.arbitration_id, m1.data)["SPEED_Speed"] == 8.25
        assert db.decode_message(m2.arbitration_id, m2.data)["CCVS1_WheelBasedVehicleSpeed"] == 7603 / 256  # round(29.7 * 256)
    finally:
        tx.shutdown()
        rx.shutdown()
