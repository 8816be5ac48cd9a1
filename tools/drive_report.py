#!/usr/bin/env python3
"""What reading each drive folder dropped and bridged: the load report of odonetd.data.drive.

    python tools/drive_report.py ../shared/data/drives/*
    python tools/drive_report.py ../shared/data/drives/kitti_* --json

One row per drive: its length, IMU rate, the rows dropped from each file for a time not later
than the last row kept, the IMU gaps (bridged by the 50 Hz resampler, or cutting the series) and
the longest gap. A folder that does not load prints its error and makes the exit status 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

from odonetd.data.drive import DriveError, load_drive


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drives", type=Path, nargs="+", help="drive folders")
    ap.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    args = ap.parse_args(argv)
    rows, failed = [], 0
    for path in args.drives:
        if not (path / "imu.csv").is_file():
            continue
        try:
            d = load_drive(path)
        except DriveError as exc:
            print(f"{path.name}: {exc}", file=sys.stderr)
            failed += 1
            continue
        r = {"drive": d.name, "length_s": round(float(d.imu.t_s[-1] - d.imu.t_s[0]), 1),
             "imu_rate_hz": round(d.imu.rate_hz, 1), **d.report.as_dict()}
        rows.append(r)
    if args.json:
        print(json.dumps({"drives": rows, "failed": failed}, indent=1))
    else:
        print(f"{'drive':<20} {'s':>6} {'Hz':>6} {'imu drop':>8} {'gnss drop':>9} {'ref drop':>8} "
              f"{'gaps':>5} {'bridged':>7} {'cut':>4} {'longest s':>9}")
        for r in rows:
            dr = r["dropped_rows"]
            print(f"{r['drive']:<20} {r['length_s']:>6.1f} {r['imu_rate_hz']:>6.1f} {dr['imu.csv']:>8} {dr['gnss.csv']:>9} "
                  f"{dr['speed_ref.csv']:>8} {r['imu_gaps']:>5} {r['bridged']:>7} {r['cut']:>4} {r['longest_gap_s']:>9.3f}")
        print(f"{len(rows)} drives loaded, {failed} failed; rule: {rows[0]['rule'] if rows else '-'}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
