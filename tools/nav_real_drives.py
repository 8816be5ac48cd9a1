"""Navigation on every real drive: all-GNSS agreement with RTK, and 60 s GNSS outages.

    .venv/bin/python tools/nav_real_drives.py [--drives DIR] [--only NAME ...] [--first-outage-s 30]

For each drive in ../shared/data/drives (native IMU rate; configuration from the drive itself,
see odonetlab.nav.replay.drive_setup):
- all GNSS used: horizontal distance of the filter's antenna position from each RTK fix (RMS,
  95th percentile, max), and what the gate did with the fixes;
- GNSS removed for 60 s every 180 s (the first outage ``--first-outage-s`` after the filter is
  GNSS-aided; only outages that fit in the drive): the maximum horizontal error during each
  outage against the withheld RTK fixes, NHC only and with the reference speed (speed_ref.csv)
  as a 0.1 m/s wheel odometer at its own rate;
then the RMS over all outages of the per-outage maximum (the paper's figure: 12.31 m NHC only,
3.14 m wheel odometer on its own data).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np


from odonetd.data.drive import find_drives, load_drive
from odonetlab.nav import replay
from odonetd.nav.config import NavConfig

DEFAULT_DRIVES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "drives"


def all_gnss(drive, setup):
    r = replay.replay_drive(drive, setup.cfg, C_bv=setup.C_bv, mounting_sd_rad=setup.mounting_sd_rad, stationary=setup.stationary)
    _, eh = replay.horizontal_errors(r, drive)
    return r, eh


def outages(drive, setup, t_aided, first_s):
    t0, t1 = drive.t_span_s
    wins = replay.outage_windows(t_aided, t1, first_s)
    rows = []
    for a, b in wins:
        errs = []
        for mode in (None, "wheel"):
            r = replay.replay_drive(
                drive, setup.cfg, C_bv=setup.C_bv, mounting_sd_rad=setup.mounting_sd_rad, stationary=setup.stationary,
                outages=((a, b),), speed_source=mode, speed_sigma_mps=0.1,
            )  # fmt: skip
            _, eh = replay.horizontal_errors(r, drive, a, b)
            errs.append(float(eh.max()) if eh.size else float("nan"))
        rows.append((a - t0, b - t0, errs[0], errs[1]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=Path, default=DEFAULT_DRIVES)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--first-outage-s", type=float, default=30.0)
    ap.add_argument("--arw", type=float, default=None, help="override imu.arw_deg_per_sqrt_h (deg/sqrt(h))")
    ap.add_argument("--vrw", type=float, default=None, help="override imu.vrw_mps_per_sqrt_h (m/s/sqrt(h))")
    args = ap.parse_args()
    base = NavConfig()
    if args.arw is not None:
        base = dataclasses.replace(base, imu=dataclasses.replace(base.imu, arw_deg_per_sqrt_h=args.arw))
    if args.vrw is not None:
        base = dataclasses.replace(base, imu=dataclasses.replace(base.imu, vrw_mps_per_sqrt_h=args.vrw))
    paths = [p for p in find_drives(args.drives) if not args.only or p.name in args.only]
    if not paths:
        sys.exit(f"no drives in {args.drives}")
    table1, table2 = [], []
    for p in paths:
        t_start = time.perf_counter()
        d = load_drive(p)
        setup = replay.drive_setup(d, base)
        r, eh = all_gnss(d, setup)
        h = r.navigator.health
        g = h["gnss"]
        ok = replay.consistent_fixes(d)
        tf, eh_all = replay.horizontal_errors(r, d)
        e_ok = eh_all[np.isin(tf, d.gnss.t_s[ok])]
        clean = bool(ok.mean() > 0.98)
        table1.append(
            (p.name, eh.size, float(np.sqrt(np.mean(e_ok**2))), clean, float(np.sqrt(np.mean(eh**2))), float(np.percentile(eh, 95)), float(eh.max()),
             g.rejected_components / max(g.components, 1), h.counters["gnss_steps"], h.counters["gnss_resets"], setup.note)
        )  # fmt: skip
        rows = outages(d, setup, r.t_aided_s, args.first_outage_s)
        for a, b, e_nhc, e_odo in rows:
            table2.append((p.name, a, b, e_nhc, e_odo, clean))
        print(f"# {p.name}: {time.perf_counter() - t_start:.1f} s", file=sys.stderr)

    print("All GNSS used: filter antenna position vs RTK fixes (horizontal)")
    print("(RMS ok: against the fixes consistent with their neighbours, |a| < 5 m/s^2; RTK clean: > 98 % of them)")
    print(f"{'drive':20s} {'fixes':>5s} {'RMS ok':>7s} {'clean':>5s} {'RMS m':>7s} {'p95 m':>7s} {'max m':>7s} {'rej %':>6s} {'steps':>5s} {'resets':>6s}  setup")
    for name, n, rms_ok, clean, rms_, p95, mx, rej, steps, resets, note in table1:
        print(f"{name:20s} {n:5d} {rms_ok:7.3f} {'yes' if clean else 'no':>5s} {rms_:7.3f} {p95:7.3f} {mx:7.3f} {100 * rej:6.1f} {steps:5d} {resets:6d}  {note}")
    print()
    print("60 s GNSS outages (every 180 s): max horizontal error during each outage")
    print(f"{'drive':20s} {'from s':>7s} {'to s':>7s} {'NHC m':>8s} {'ref-odo m':>9s}")
    for name, a, b, e1, e2, _ in table2:
        print(f"{name:20s} {a:7.1f} {b:7.1f} {e1:8.2f} {e2:9.2f}")
    for label, rows in (("all", table2), ("clean-RTK drives", [r for r in table2 if r[5]])):
        if rows:
            e1 = np.array([r[3] for r in rows])
            e2 = np.array([r[4] for r in rows])
            print(f"{'RMS, ' + label + ' (' + str(len(rows)) + ' outages)':37s} {np.sqrt(np.mean(e1**2)):8.2f} {np.sqrt(np.mean(e2**2)):9.2f}")


if __name__ == "__main__":
    main()
