"""The IMU serial link: SPEC examples, round trips over every field's range, the fuzz test,
sequence/time/restart handling, resynchronisation and the bounded buffer."""

from __future__ import annotations

import dataclasses
import math
import random
import re
import struct
import zlib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import imu_link as L
from firmware_protocol.crc import CRC32_CHECK, crc32
from firmware_protocol.imu_link import (
    MAX_FRAME_LEN,
    DeviceInfo,
    FrameDecoder,
    ImuSample,
    ImuStatus,
    MsgType,
    PpsStatus,
    PpsSync,
    decode_frame,
    encode,
)

SPEC = Path(L.__file__).with_name("SPEC.md")

EXAMPLES = L.SPEC_EXAMPLES


def same(a, b) -> bool:
    """Dataclass equality where nan equals nan (temperature not available)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y or type(x) is not type(y):
            return False
    return True


def spec_examples() -> dict[str, bytes]:
    text = SPEC.read_text()
    found = re.findall(r"<!-- example: (\w+) -->\s*```\n(.*?)```", text, re.S)
    return {name: bytes.fromhex(body) for name, body in found}


# ------------------------------------------------------------------------------------------
# The specification document


def test_spec_examples_are_the_encoder_output():
    ex = spec_examples()
    assert set(ex) == set(EXAMPLES), "SPEC.md must hold one worked example per message type"
    for name, msg in EXAMPLES.items():
        assert encode(msg) == ex[name], f"SPEC.md example {name} differs from the encoder"
        assert same(decode_frame(ex[name]), msg)


def test_spec_layout_tables_are_rendered_from_the_layout_table():
    text = SPEC.read_text()
    for key, msg_type in [("header", None)] + [(t.name, t) for t in MsgType]:
        marker = f"<!-- layout: {key} -->\n"
        assert marker in text, f"SPEC.md lacks the table {key}"
        table = L.layout_table_markdown(msg_type)
        start = text.index(marker) + len(marker)
        assert text[start : start + len(table)] == table, f"SPEC.md table {key} is out of date"


def test_frame_sizes_stated_in_spec():
    assert L.LAYOUTS[MsgType.IMU_SAMPLE].payload_len == 36
    assert len(encode(EXAMPLES["IMU_SAMPLE"])) == 50
    assert len(encode(EXAMPLES["PPS_SYNC"])) == 28
    assert len(encode(EXAMPLES["DEVICE_INFO"])) == 70
    assert max(lay.payload_len for lay in L.LAYOUTS.values()) <= L.MAX_PAYLOAD


def test_crc32_check_value():
    assert crc32(b"123456789") == CRC32_CHECK == 0xCBF43926


# ------------------------------------------------------------------------------------------
# Round trips over the whole range of every field (values exactly representable at the scale)


def _scaled(field: L.WireField):
    lo, hi = field.raw_range
    return st.integers(lo, hi).map(lambda k: k / field.per_unit)


def _field(layout: L.Layout, name: str) -> L.WireField:
    return next(f for f in layout.fields if f.name == name)


_IMU = L.LAYOUTS[MsgType.IMU_SAMPLE]
_DI = L.LAYOUTS[MsgType.DEVICE_INFO]
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
text16 = st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=16)

imu_samples = st.builds(
    ImuSample,
    t_fw_us=u64,
    omega_ib_b=st.tuples(*(_scaled(_field(_IMU, f"gyro_{a}")) for a in "xyz")),
    f_ib_b=st.tuples(*(_scaled(_field(_IMU, f"accel_{a}")) for a in "xyz")),
    temp_c=st.one_of(st.just(float("nan")), _scaled(_field(_IMU, "temp"))),
    status=st.integers(0, 0xFFFF).map(ImuStatus),
    seq=u32,
)
pps_syncs = st.builds(PpsSync, t_pps_us=u64, pps_count=u32, status=st.integers(0, 0xFFFF).map(PpsStatus), seq=u32)
device_infos = st.builds(
    DeviceInfo,
    boot_id=u32,
    sensor_model=text16,
    serial_number=text16,
    fw_version=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 0xFFFF)),
    output_rate_hz=_scaled(_field(_DI, "output_rate")),
    sensor_odr_hz=st.integers(0, 0xFFFF),
    gyro_range_rad_s=_scaled(_field(_DI, "gyro_range")),
    accel_range_mps2=_scaled(_field(_DI, "accel_range")),
    filter_delay_us=u32,
    seq=u32,
)


@settings(max_examples=300, deadline=None)
@given(msg=st.one_of(imu_samples, pps_syncs, device_infos))
def test_round_trip_every_message_type(msg):
    frame = encode(msg)
    assert same(decode_frame(frame), msg)
    out = FrameDecoder().feed(frame)
    assert len(out) == 1 and same(out[0], msg)


def test_extremes_survive():
    # the ends of every raw range are reachable
    lo = ImuSample(t_fw_us=0, omega_ib_b=(-2147.483648,) * 3, f_ib_b=(-21474.83648,) * 3, temp_c=-327.67, seq=0)
    hi = ImuSample(t_fw_us=2**64 - 1, omega_ib_b=(2147.483647,) * 3, f_ib_b=(21474.83647,) * 3, temp_c=327.67,
                   status=ImuStatus(0xFFFF), seq=2**32 - 1)
    for m in (lo, hi):
        assert same(decode_frame(encode(m)), m)


@pytest.mark.parametrize(
    "msg, field",
    [
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], omega_ib_b=(2147.5, 0.0, 0.0)), "omega_ib_b[0]"),
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], f_ib_b=(0.0, float("nan"), 0.0)), "f_ib_b[1]"),
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], temp_c=float("inf")), "temp_c"),
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], temp_c=-327.68), "temp_c"),  # that raw value means n/a
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], t_fw_us=-1), "t_fw_us"),
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], t_fw_us=1.5), "t_fw_us"),
        (dataclasses.replace(EXAMPLES["IMU_SAMPLE"], seq=2**32), "seq"),
        (dataclasses.replace(EXAMPLES["DEVICE_INFO"], sensor_model="x" * 17), "sensor_model"),
        (dataclasses.replace(EXAMPLES["DEVICE_INFO"], serial_number="Zürich"), "serial_number"),
        (dataclasses.replace(EXAMPLES["DEVICE_INFO"], fw_version=(256, 0, 0)), "fw_version[0]"),
        (dataclasses.replace(EXAMPLES["PPS_SYNC"], pps_count=2**32), "pps_count"),
    ],
)
def test_unrepresentable_values_are_refused_naming_the_field(msg, field):
    with pytest.raises(ValueError, match=re.escape(field)):
        encode(msg)


def test_encode_refuses_other_objects():
    with pytest.raises(TypeError):
        encode("not a message")  # type: ignore[arg-type]


def test_temperature_not_available_is_minus_32768():
    frame = encode(dataclasses.replace(EXAMPLES["IMU_SAMPLE"], temp_c=float("nan")))
    assert frame[L.HEADER_LEN + 32 : L.HEADER_LEN + 34] == struct.pack("<h", -32768)
    assert math.isnan(decode_frame(frame).temp_c)


def test_decode_frame_refuses_bad_frames():
    good = encode(EXAMPLES["IMU_SAMPLE"])
    for bad, why in [
        (good[:-1], "length"),
        (good[:-1] + bytes([good[-1] ^ 1]), "CRC"),
        (b"\x00" + good[1:], "sync"),
    ]:
        with pytest.raises(ValueError, match=why):
            decode_frame(bad)


# ------------------------------------------------------------------------------------------
# Helpers to build streams


def imu(seq: int, t_us: int, value: float = 0.0) -> ImuSample:
    value = round(value, 6)  # exactly representable at the gyro's scale
    return ImuSample(t_fw_us=t_us, omega_ib_b=(value, -value, 0.5), f_ib_b=(0.1, 0.2, 9.81), temp_c=25.0, seq=seq)


def raw_frame(msg_type: int, payload: bytes, seq: int = 0, version: int = 1) -> bytes:
    body = struct.pack("<BBBBHI", 0xA5, 0x4F, version, msg_type, len(payload), seq) + payload
    return body + struct.pack("<I", zlib.crc32(body))


def device_info(boot_id: int, seq: int = 0) -> DeviceInfo:
    return dataclasses.replace(EXAMPLES["DEVICE_INFO"], boot_id=boot_id, seq=seq)


# ------------------------------------------------------------------------------------------
# Fuzz: random data with frames spliced in, some corrupted; we know which by construction


def _corrupt(frame: bytes, rng: random.Random) -> bytes:
    """A changed copy of ``frame`` (never equal to it)."""
    b = bytearray(frame)
    kind = rng.randrange(8)
    if kind == 0:  # one bit flipped
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    elif kind == 1:  # a burst of random bytes
        i = rng.randrange(len(b))
        for j in range(i, min(len(b), i + rng.randint(1, 8))):
            b[j] = rng.randrange(256)
    elif kind == 2:  # truncated (the next bytes follow at once)
        del b[rng.randint(1, len(b) - 1) :]
    elif kind == 3:  # a byte lost
        del b[rng.randrange(len(b))]
    elif kind == 4:  # a byte inserted
        b.insert(rng.randrange(1, len(b)), rng.randrange(256))
    elif kind == 5:  # length field changed
        b[4] = rng.choice([0, b[4] + 1, b[4] - 1 & 0xFF, 0xF4, 0xFF])
        b[5] = rng.choice([0, 0, 0, 1])
    elif kind == 6:  # sync destroyed: the frame is plain garbage now
        b[rng.randrange(2)] ^= 0xFF
    else:  # type changed to another known or unknown one
        b[3] = rng.choice([t for t in (1, 2, 3, 0x42, 0x80) if t != b[3]])
    if bytes(b) == frame:  # e.g. a burst that wrote the same bytes: flip one bit
        b[rng.randrange(len(b))] ^= 0x10
    return bytes(b)


def _garbage(rng: random.Random) -> bytes:
    kind = rng.randrange(5)
    n = rng.randint(0, 300)
    g = bytearray(rng.randbytes(n))
    if kind == 0 and n > 12:  # plant fake sync words and plausible headers
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(n - 12)
            g[i : i + 6] = bytes([0xA5, 0x4F, 1, rng.choice([1, 2, 3, 0x77]), rng.randrange(256), 0])
    elif kind == 1:  # a lone first sync byte at the end (its partner is not next)
        g += b"\xa5"
    elif kind == 2:
        g = bytearray()
    return bytes(g)


def _build_fuzz_stream(seed: int, min_bytes: int):
    rng = random.Random(seed)
    parts: list[bytes] = []
    intact: list = []
    n_corrupted = 0
    n_corrupted_with_sync = 0
    seq, t_us, t_pps, total = 0, 1_000_000, 1_000_000, 0
    boot = 0xB007
    while total < min_bytes:
        if seq % 50 == 0:
            msg = device_info(boot, seq)
        elif seq % 50 == 25:
            t_pps += 1_000_000
            msg = PpsSync(t_pps_us=t_pps, pps_count=seq // 50 + 1, seq=seq)
        else:
            t_us += 20_000
            msg = imu(seq, t_us, rng.uniform(-30, 30))
        frame = encode(msg)
        g = _garbage(rng) if rng.random() < 0.6 else b""
        if rng.random() < 0.15:
            good, frame = frame, _corrupt(frame, rng)
            if good in g[-2:] + frame:  # e.g. first byte lost after garbage ending in 0xA5: intact again
                frame = bytearray(good)
                frame[L.HEADER_LEN + 1] ^= 0x04  # a payload bit: no neighbour can repair that
                frame = bytes(frame)
            n_corrupted += 1
            n_corrupted_with_sync += frame[:2] == b"\xa5\x4f"
        else:
            intact.append(msg)
        parts += [g, frame]
        total += len(g) + len(frame)
        seq += 1
    # end with intact frames so that no corrupted frame is the last one (it would not be a gap)
    for _ in range(8):
        t_us += 20_000
        msg = imu(seq, t_us)
        parts.append(encode(msg))
        intact.append(msg)
        seq += 1
    return b"".join(parts), intact, n_corrupted, n_corrupted_with_sync


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fuzz_every_intact_frame_recovered_every_corrupted_one_counted(seed):
    stream, intact, n_corrupted, n_with_sync = _build_fuzz_stream(seed, 1_000_000)
    assert len(stream) >= 1_000_000 and n_corrupted > 1000
    rng = random.Random(seed + 100)
    dec = FrameDecoder()
    out = []
    pos = 0
    while pos < len(stream):
        n = rng.choice([64, 64, 64, 1, 7, 300, 4096])  # mostly realistic 64-byte reads
        out += dec.feed(stream[pos : pos + n])
        pos += n
        assert dec.buffered < MAX_FRAME_LEN
    out += dec.close()
    c = dec.counters
    # every intact frame, in order, with identical values; nothing else
    assert len(out) == len(intact)
    assert all(same(a, b) for a, b in zip(out, intact))
    assert c.frames_ok == len(intact)
    # every corrupted frame is missing from the sequence...
    assert c.sequence_gap == n_corrupted
    # ...each one whose sync word survived was rejected by length or CRC (garbage may add more)...
    assert c.bad_checksum + c.bad_length >= n_with_sync
    # ...and every byte that is not part of a delivered frame was counted as garbage
    delivered = sum(len(encode(m)) for m in intact)
    assert c.garbage_bytes == len(stream) - delivered and dec.buffered == 0
    assert c.duplicate == c.out_of_order == c.time_backwards == c.restarts == 0


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=3000), cut=st.integers(1, 200))
def test_arbitrary_bytes_never_raise_and_are_accounted(data, cut):
    dec = FrameDecoder()
    out = []
    for i in range(0, len(data), cut):
        out += dec.feed(data[i : i + cut])
    assert dec.buffered < MAX_FRAME_LEN
    delivered = sum(len(encode(m)) for m in out)
    assert dec.counters.garbage_bytes <= len(data) - delivered


@settings(max_examples=50, deadline=None)
@given(sizes=st.lists(st.integers(1, 120), min_size=1, max_size=50), seed=st.integers(0, 1000))
def test_chunking_does_not_matter(sizes, seed):
    rng = random.Random(seed)
    msgs = [imu(i + 1, 20_000 * (i + 1), rng.uniform(-1, 1)) for i in range(40)]
    stream = b"".join(rng.randbytes(rng.randint(0, 20)) + encode(m) for m in msgs)
    dec, out, pos, k = FrameDecoder(), [], 0, 0
    while pos < len(stream):
        n = sizes[k % len(sizes)]
        out += dec.feed(stream[pos : pos + n])
        pos, k = pos + n, k + 1
    assert len(out) == len(msgs) and all(same(a, b) for a, b in zip(out, msgs))


# ------------------------------------------------------------------------------------------
# Sequence, duplicates, time, restarts


def feed_all(msgs_or_frames) -> tuple[FrameDecoder, list]:
    dec = FrameDecoder()
    stream = b"".join(m if isinstance(m, bytes) else encode(m) for m in msgs_or_frames)
    return dec, dec.feed(stream)


def test_sequence_gap_counts_missing_frames():
    dec, out = feed_all([imu(1, 20_000), imu(2, 40_000), imu(5, 100_000), imu(6, 120_000)])
    assert [m.seq for m in out] == [1, 2, 5, 6]
    assert dec.counters.sequence_gap == 2


def test_sequence_wraps_without_gap():
    dec, out = feed_all([imu(2**32 - 2, 20_000), imu(2**32 - 1, 40_000), imu(0, 60_000), imu(1, 80_000)])
    assert len(out) == 4 and dec.counters.sequence_gap == 0


def test_duplicate_is_dropped_and_counted():
    dec, out = feed_all([imu(1, 20_000), imu(2, 40_000), imu(2, 40_000), imu(3, 60_000)])
    assert [m.seq for m in out] == [1, 2, 3]
    assert dec.counters.duplicate == 1 and dec.counters.sequence_gap == 0


def test_old_frame_is_dropped_as_out_of_order():
    dec, out = feed_all([imu(10, 20_000), imu(11, 40_000), imu(5, 10_000), imu(12, 60_000)])
    assert [m.seq for m in out] == [10, 11, 12]
    assert dec.counters.out_of_order == 1 and dec.counters.sequence_gap == 0


def test_time_backwards_is_dropped_without_counting_a_gap():
    dec, out = feed_all([imu(1, 100_000), imu(2, 200_000), imu(3, 150_000), imu(4, 200_000), imu(5, 220_000)])
    assert [m.seq for m in out] == [1, 2, 5]  # 3 went back, 4 did not move forward
    assert dec.counters.time_backwards == 2 and dec.counters.sequence_gap == 0


def test_one_frame_stamped_far_ahead_costs_two_frames_not_all_until_its_time():
    good = [imu(k, 1_000_000 + 20_000 * k) for k in range(1, 6)]
    leap = [imu(6, 1_000_000 + 20_000 * 6 + 10_000_000)]  # 10 s ahead
    after = [imu(k, 1_000_000 + 20_000 * k) for k in range(7, 60)]
    dec, out = feed_all(good + leap + after)
    # 7 and 8 are behind the leap's stamp; 9 is the third in a row, increasing: a new timeline
    assert [m.seq for m in out] == [1, 2, 3, 4, 5, 6, *range(9, 60)]
    c = dec.counters
    assert (c.time_backwards, c.timeline_adopted, c.sequence_gap) == (2, 1, 0)


def test_frames_behind_are_a_new_timeline_only_when_they_increase_in_a_row():
    base = [imu(1, 100_000), imu(2, 10_000_000)]
    # behind 10 s but not increasing among themselves, then an accepted frame breaks the run
    behind = [imu(3, 200_000), imu(4, 150_000), imu(5, 220_000), imu(6, 10_020_000), imu(7, 240_000),
              imu(8, 260_000)]
    dec, out = feed_all(base + behind)
    assert [m.seq for m in out] == [1, 2, 6]
    assert (dec.counters.time_backwards, dec.counters.timeline_adopted) == (5, 0)
    dec.feed(encode(imu(9, 280_000)))  # 7, 8, 9 increase in a row
    assert dec.counters.timeline_adopted == 1 and dec.counters.time_backwards == 5


def test_time_is_checked_per_message_type():
    # a PPS edge latched before the last IMU sample is sent after it: not time going backwards
    pps = PpsSync(t_pps_us=150_000, pps_count=1, seq=3)
    dec, out = feed_all([imu(1, 100_000), imu(2, 200_000), pps, imu(4, 220_000)])
    assert [m.seq for m in out] == [1, 2, 3, 4] and dec.counters.time_backwards == 0


def test_restart_recognised_by_a_new_boot_id():
    before = [device_info(0xA, 0), imu(1, 5_000_000), imu(2, 5_020_000)]
    after = [device_info(0xB, 0), imu(1, 20_000), imu(2, 40_000)]
    dec, out = feed_all(before + after)
    assert len(out) == 6
    assert dec.counters.restarts == 1
    assert dec.counters.out_of_order == dec.counters.time_backwards == dec.counters.sequence_gap == 0


def test_restart_without_device_info_drops_until_it_comes():
    before = [device_info(0xA, 0), imu(1, 5_000_000), imu(2, 5_020_000)]
    lost_info = [imu(1, 20_000), imu(2, 40_000)]  # the new boot's DEVICE_INFO (seq 0) was lost
    later = [imu(3, 60_000), device_info(0xB, 4), imu(5, 80_000)]
    dec, out = feed_all(before + lost_info + later)
    assert [m.seq for m in out] == [0, 1, 2, 4, 5]
    c = dec.counters  # new seq 1 is behind 2, new seq 2 repeats 2, new seq 3 is at an earlier time
    assert (c.out_of_order, c.duplicate, c.time_backwards, c.restarts) == (1, 1, 1, 1)


def test_same_boot_id_is_not_a_restart():
    dec, out = feed_all([device_info(7, 0), imu(1, 20_000), device_info(7, 2), imu(3, 40_000)])
    assert len(out) == 4 and dec.counters.restarts == 0


# ------------------------------------------------------------------------------------------
# Resynchronisation, unknown types and versions, the bounded buffer


def test_resync_starts_after_the_bad_sync_word_not_after_its_claimed_length():
    # a header claiming the maximum payload of an unknown type, then good frames inside that span
    fake = bytes([0xA5, 0x4F, 1, 0x80, L.MAX_PAYLOAD, 0, 0, 0, 0, 0])
    good = [imu(i, 20_000 * i) for i in range(1, 12)]
    dec, out = feed_all([fake] + good)
    assert [m.seq for m in out] == list(range(1, 12))
    assert dec.counters.bad_checksum == 1


def test_truncated_frame_does_not_swallow_the_next_one():
    a, b, c = (encode(imu(i, 20_000 * i)) for i in (1, 2, 3))
    dec, out = feed_all([a, b[:30], c, encode(imu(4, 80_000))])
    assert [m.seq for m in out] == [1, 3, 4]
    assert dec.counters.bad_checksum == 1 and dec.counters.sequence_gap == 1
    assert dec.counters.garbage_bytes == 30


def test_known_type_with_wrong_length_is_refused_at_once():
    payload = encode(imu(1, 20_000))[L.HEADER_LEN:-4]
    bad = raw_frame(MsgType.IMU_SAMPLE, payload + b"\0\0", seq=1)  # CRC-valid, 2 bytes too long
    dec, out = feed_all([bad, imu(2, 40_000)])
    assert [m.seq for m in out] == [2] and dec.counters.bad_length == 1


def test_unknown_type_and_version_are_skipped_whole():
    unknown = raw_frame(0x80, b"vendor debug \xa5\x4f text", seq=2)
    future = raw_frame(MsgType.IMU_SAMPLE, b"\x00" * 40, seq=3, version=2)
    dec, out = feed_all([imu(1, 20_000), unknown, future, imu(4, 40_000)])
    assert [m.seq for m in out] == [1, 4]
    assert dec.counters.unknown_type == 1 and dec.counters.bad_version == 1
    assert dec.counters.garbage_bytes == 0


def test_oversized_length_is_refused():
    fake = bytes([0xA5, 0x4F, 1, 0x80, 0xF5, 0, 0, 0, 0, 0])  # 245 > MAX_PAYLOAD
    dec, out = feed_all([fake, imu(1, 20_000)])
    assert len(out) == 1 and dec.counters.bad_length == 1


def test_buffer_stays_bounded():
    dec = FrameDecoder()
    rng = random.Random(5)
    assert dec.feed(rng.randbytes(2_000_000)) == []
    assert dec.buffered < MAX_FRAME_LEN
    header = bytes([0xA5, 0x4F, 1, 0x80, L.MAX_PAYLOAD, 0, 0, 0, 0, 0])
    dec.feed(header + b"\0" * 100)
    assert dec.buffered == len(header) + 100 <= MAX_FRAME_LEN
    for _ in range(10):
        dec.feed(header)
        assert dec.buffered < MAX_FRAME_LEN


def test_split_sync_word_across_chunks():
    frame = encode(imu(1, 20_000))
    dec = FrameDecoder()
    assert dec.feed(b"junk" + frame[:1]) == []
    assert len(dec.feed(frame[1:])) == 1
    assert dec.counters.garbage_bytes == 4


def test_close_finds_frames_hidden_behind_a_garbage_header_at_the_end():
    fake = bytes([0xA5, 0x4F, 1, 0x80, 200, 0, 0, 0, 0, 0])
    frames = [encode(imu(i, 20_000 * i)) for i in (1, 2)]
    dec = FrameDecoder()
    assert dec.feed(fake + b"".join(frames)) == []  # waiting for the claimed 200 bytes
    out = dec.close()
    assert [m.seq for m in out] == [1, 2]
    assert dec.counters.truncated == 1 and dec.buffered == 0 and dec.counters.garbage_bytes == len(fake)
    assert dec.close() == []
