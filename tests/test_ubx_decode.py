"""The struct decoder of the epoch's UBX messages gives what pyubx2 gives, field for field."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pyubx2 import UBXMessage, UBXReader

from odonetd.gnss.fix import FixType, GnssFix
from odonetd.gnss.ubx_decode import FAST_IDENTITIES, LAYOUTS, UbxMessage, compile_layout
from odonetd.gnss.ubx_fix import encode_nav_hpposllh, encode_nav_pvt
from odonetd.gnss.ubx_stream import UbxFramer, parse_frame, ubx_frame


def _fields(msg) -> dict:
    return {k: v for k, v in vars(msg).items() if not k.startswith("_")}


def _same_as_pyubx2(raw: bytes) -> None:
    ours, theirs = parse_frame(raw), UBXReader.parse(raw)
    assert isinstance(ours, UbxMessage)
    assert ours.identity == theirs.identity and ours.payload == theirs.payload
    a, b = _fields(ours), _fields(theirs)
    assert a.keys() == b.keys(), (ours.identity, a.keys() ^ b.keys())
    for k in a:
        assert type(a[k]) is type(b[k]) and a[k] == b[k], (ours.identity, k, a[k], b[k])


def test_every_epoch_message_of_the_recorded_logs(ubx_dir):
    n = 0
    for path in sorted(ubx_dir.iterdir()):
        framer = UbxFramer()
        for raw in [*framer.feed(path.read_bytes()), *framer.close()]:
            layout = LAYOUTS.get(bytes(raw[2:4]))
            if layout is not None and len(raw) - 8 == layout.struct.size:
                _same_as_pyubx2(raw)
                n += 1
    assert n > 1000, f"only {n} NAV-PVT/HPPOSLLH/TIMEGPS/EOE frames in {ubx_dir}"


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_payloads(seed):
    rng = random.Random(seed)
    for key, layout in LAYOUTS.items():
        for _ in range(300):
            payload = bytes(rng.getrandbits(8) for _ in range(layout.struct.size))
            _same_as_pyubx2(ubx_frame(key[0], key[1], payload))


def test_frames_of_the_encoders():
    rng = np.random.default_rng(7)
    for _ in range(200):
        fix = GnssFix(t_s=1.4e9 + rng.uniform(0, 1e6), lat_rad=math.radians(rng.uniform(-89, 89)),
                      lon_rad=math.radians(rng.uniform(-179, 179)), h_m=rng.uniform(-100, 3000),
                      sd_ned_m=np.abs(rng.normal(0.02, 0.01, 3)) + 1e-3, v_n=rng.normal(0, 10, 3),
                      sd_v_mps=0.05, fix_type=FixType.RTK_FIXED, num_sv=20)  # fmt: skip
        _same_as_pyubx2(encode_nav_pvt(fix))
        _same_as_pyubx2(encode_nav_hpposllh(fix))


def test_other_lengths_and_messages_go_to_pyubx2():
    short_pvt = ubx_frame(0x01, 0x07, bytes(84))  # NAV-PVT before protocol 15
    assert isinstance(parse_frame(short_pvt), UBXMessage)
    sat = ubx_frame(0x01, 0x35, bytes(8))  # NAV-SAT, no satellites
    assert isinstance(parse_frame(sat), UBXMessage)
    assert set(FAST_IDENTITIES) == {layout.identity for layout in LAYOUTS.values()}


def test_a_repeating_group_is_not_compiled():
    with pytest.raises(ValueError, match="NAV-SAT: field .* repeating group"):
        compile_layout("NAV-SAT")
