"""UBX-ESF-MEAS speed (data type 11): checked by parsing with pyubx2, and against pyubx2's own
generator, over the whole range (negative speeds included)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyubx2 import SET, UBXMessage, UBXReader

from firmware_protocol.ubx_esf import DATA_TYPE_SPEED, encode_esf_meas_speed
from odonetd.gnss.ubx_stream import UbxFramer


def _speed_of(msg) -> float:
    raw = msg.dataField_01
    if raw & 0x800000:  # pyubx2 reports the 24-bit field unsigned
        raw -= 1 << 24
    return raw / 1000


@settings(max_examples=300, deadline=None)
@given(raw=st.integers(-(2**23), 2**23 - 1), time_tag=st.integers(0, 2**32 - 1), provider=st.integers(0, 0xFFFF))
def test_pyubx2_parses_what_we_send(raw, time_tag, provider):
    frame = encode_esf_meas_speed(time_tag, raw / 1000, provider_id=provider)
    msg = UBXReader.parse(frame)  # validates the checksum
    assert msg.identity == "ESF-MEAS"
    assert msg.timeTag == time_tag and msg.id == provider and msg.numMeas == 1
    assert msg.dataType_01 == DATA_TYPE_SPEED
    assert _speed_of(msg) == raw / 1000
    # and it is byte for byte what pyubx2 itself generates for the same measurement
    ref = UBXMessage("ESF", "ESF-MEAS", SET, timeTag=time_tag, numMeas=1, id=provider,
                     dataField_01=raw & 0xFFFFFF, dataType_01=DATA_TYPE_SPEED)
    assert ref.serialize() == frame


@pytest.mark.parametrize("speed, raw", [(-0.001, -1), (-12.345, -12345), (-8388.608, -(2**23)), (8388.607, 2**23 - 1)])
def test_negative_and_extreme_speeds(speed, raw):
    frame = encode_esf_meas_speed(1000, speed)
    word = int.from_bytes(frame[14:18], "little")
    assert word >> 24 == DATA_TYPE_SPEED
    assert word & 0xFFFFFF == raw & 0xFFFFFF
    assert _speed_of(UBXReader.parse(frame)) == raw / 1000


def test_speed_is_rounded_to_the_nearest_mm_per_s():
    assert _speed_of(UBXReader.parse(encode_esf_meas_speed(0, 0.0016))) == 0.002
    assert _speed_of(UBXReader.parse(encode_esf_meas_speed(0, -0.0016))) == -0.002
    assert _speed_of(UBXReader.parse(encode_esf_meas_speed(0, 12.3454))) == 12.345


def test_time_tag_wraps_modulo_2_32():
    assert UBXReader.parse(encode_esf_meas_speed(2**32 + 5, 1.0)).timeTag == 5


@pytest.mark.parametrize(
    "args",
    [(0, float("nan")), (0, float("inf")), (0, 8388.608), (0, -8388.609), (-1, 1.0), (1.5, 1.0), (0, 1.0, 70000)],
)
def test_refused(args):
    with pytest.raises(ValueError):
        encode_esf_meas_speed(*args)


def test_a_10_hz_stream_frames_cleanly():
    stream = b"".join(encode_esf_meas_speed(100 * i, 0.5 * i - 10) for i in range(100))
    framer = UbxFramer()
    frames = framer.feed(stream)
    assert len(frames) == 100 and framer.counters.garbage_bytes == 0
    assert [_speed_of(UBXReader.parse(f)) for f in frames] == [0.5 * i - 10 for i in range(100)]
