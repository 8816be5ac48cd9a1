#!/usr/bin/env python3
"""Convert a drive folder into a recording that ``odonetd replay`` feeds through the real parsers.

    python tools/drive_to_recording.py ../shared/data/drives/wid_trial02 -o /tmp/wid02.orec
    python tools/drive_to_recording.py DRIVE_DIR -o OUT.orec --no-hpposllh --outage 60:90

IMU: resampled to 50 Hz (odonetd.speed.cleaning.resample), IMU_SAMPLE frames of the firmware
protocol with PPS_SYNC once per GPS second and DEVICE_INFO; GNSS: UBX NAV-PVT + NAV-HPPOSLLH per
fix. Missing std and velocity are filled as documented in odonetd/io/drive_stream.py. The first
record is a note with the GPS time of drive time 0 (``gps0_s``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from odonetd.data.drive import DriveError, load_drive
from odonetd.io.drive_stream import StreamTiming, drive_stream, write_recording


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drive", type=Path, help="drive folder (imu.csv, gnss.csv, speed_ref.csv, meta.yaml)")
    ap.add_argument("-o", "--out", type=Path, required=True, help="recording file to write (.orec)")
    ap.add_argument("--no-hpposllh", action="store_true", help="send NAV-PVT only")
    ap.add_argument("--outage", action="append", default=[], metavar="START:END",
                    help="leave out the fixes in [START, END) s of drive time (repeatable)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the receive-time jitter")
    args = ap.parse_args(argv)
    try:
        drive = load_drive(args.drive)
    except DriveError as exc:
        print(exc, file=sys.stderr)
        return 1
    keep = np.ones(len(drive.gnss.t_s), dtype=bool)
    for spec in args.outage:
        try:
            a, b = (float(x) for x in spec.split(":"))
        except ValueError:
            print(f"--outage {spec!r}: expected START:END in seconds", file=sys.stderr)
            return 2
        keep &= ~((drive.gnss.t_s >= a) & (drive.gnss.t_s < b))
    records = drive_stream(drive, StreamTiming(seed=args.seed), keep_fix=keep, hpposllh=not args.no_hpposllh)
    write_recording(records, args.out)
    n_imu = sum(r.source == "imu" for r in records)
    n_gnss = sum(r.source == "gnss" for r in records)
    print(f"wrote {args.out}: {len(records)} records ({n_imu} IMU frames, {n_gnss} GNSS epochs), "
          f"{args.out.stat().st_size} bytes, {records[-1].t_rx - records[0].t_rx:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
