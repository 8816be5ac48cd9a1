#!/usr/bin/env python3
"""Throughput of the input decoders on this machine (one thread), printed as frames per second.

    python tools/bench_decoder.py [--frames 50000] [--repeat 3]

- IMU link FrameDecoder, clean stream and a stream with 1 % of the frames corrupted, fed in
  64-byte chunks (what a serial read returns at 115200 Bd);
- the UBX framer alone, and framer + parse_frame (the struct decoder of odonetd.gnss.ubx_decode for the epoch messages, pyubx2 for the rest), on a synthetic NAV-PVT + NAV-HPPOSLLH
  stream and on the real logs in ../shared/data/ubx when they are there;
- the CAN SPEED frame encoder, for scale.

The best of ``--repeat`` runs is reported.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from firmware_protocol import can_frames
from firmware_protocol.imu_link import FrameDecoder, ImuSample, encode
from odonetd.gnss.fix import FixType, GnssFix
from odonetd.gnss.ubx_fix import encode_nav_hpposllh, encode_nav_pvt
from odonetd.gnss.ubx_stream import UbxFramer, parse_frame

UBX_DIR = REPO.parent / "shared" / "data" / "ubx"


def best(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls of fn()."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def imu_stream(n: int, corrupt_fraction: float, seed: int = 1) -> bytes:
    rng = random.Random(seed)
    parts = []
    for i in range(n):
        m = ImuSample(t_fw_us=20_000 * (i + 1), omega_ib_b=(round(rng.uniform(-1, 1), 6), 0.01, -0.02),
                      f_ib_b=(0.1, -0.2, 9.81), temp_c=25.0, seq=i)
        f = bytearray(encode(m))
        if rng.random() < corrupt_fraction:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        parts.append(bytes(f))
    return b"".join(parts)


def feed_imu(stream: bytes, chunk: int = 64) -> int:
    dec = FrameDecoder()
    n = 0
    for i in range(0, len(stream), chunk):
        n += len(dec.feed(stream[i : i + chunk]))
    return n


def ubx_synthetic(n: int) -> bytes:
    parts = []
    for i in range(n):
        fix = GnssFix(t_s=1.4e9 + 0.1 * i, lat_rad=math.radians(47.1 + 1e-7 * i), lon_rad=math.radians(8.5),
                      h_m=500.0, sd_ned_m=np.array([0.02, 0.02, 0.04]), v_n=np.array([10.0, 0.0, 0.0]),
                      sd_v_mps=0.05, fix_type=FixType.RTK_FIXED, num_sv=20)
        parts += [encode_nav_pvt(fix), encode_nav_hpposllh(fix)]
    return b"".join(parts)


def frame_ubx(data: bytes, chunk: int = 4096) -> list[bytes]:
    f = UbxFramer()
    out = []
    for i in range(0, len(data), chunk):
        out += f.feed(data[i : i + chunk])
    return out + f.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50_000, help="IMU frames per stream")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    r = args.repeat

    print(f"python {sys.version.split()[0]}, best of {r}")
    for label, frac in (("clean", 0.0), ("1% corrupted", 0.01)):
        s = imu_stream(args.frames, frac)
        got = feed_imu(s)
        t = best(lambda: feed_imu(s), r)
        print(f"IMU FrameDecoder, {label:13s} 64-byte chunks: {args.frames / t:10,.0f} frames/s "
              f"({len(s) / t / 1e6:.1f} MB/s; {got} of {args.frames} frames delivered)")

    syn = ubx_synthetic(2000)
    n_syn = len(frame_ubx(syn))
    t = best(lambda: frame_ubx(syn), r)
    print(f"UBX framer, synthetic NAV-PVT+HPPOSLLH:     {n_syn / t:10,.0f} messages/s")
    frames = frame_ubx(syn)
    t = best(lambda: [parse_frame(x) for x in frame_ubx(syn)], 1)
    print(f"UBX framer + parse_frame, synthetic:        {len(frames) / t:10,.0f} messages/s")

    if UBX_DIR.is_dir():
        data = b"".join(p.read_bytes() for p in sorted(UBX_DIR.iterdir()) if p.is_file())
        n_real = len(frame_ubx(data))
        t = best(lambda: frame_ubx(data), r)
        print(f"UBX framer, all real logs ({len(data) / 1e6:.1f} MB):        {n_real / t:10,.0f} messages/s "
              f"({len(data) / t / 1e6:.1f} MB/s)")
        real = frame_ubx(data)
        t = best(lambda: [parse_frame(x) for x in real], 1)
        print(f"parse_frame alone, real logs (mixed types): {len(real) / t:10,.0f} messages/s")
    else:
        print(f"(no real logs at {UBX_DIR})")

    frame = can_frames.SpeedFrame(speed_mps=12.34, speed_sd_mps=0.2, valid=True, latency_ms=3, counter=1)
    n = 20_000
    t = best(lambda: [can_frames.encode_speed(frame) for _ in range(n)], r)
    print(f"CAN encode_speed:                           {n / t:10,.0f} frames/s")


if __name__ == "__main__":
    main()
