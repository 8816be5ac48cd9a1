"""The wheel-rotation line on real drives: its k, and how well it measures the speed along a track.

    python tools/wheel_line_report.py ../shared/data/drives/*  [--offset 0.6] [--drift 0.01] [--bench]

Per drive, through :class:`odonetd.speed.wheel_line.WheelLine` (the daemon's code) on the drive's
IMU resampled to 50 Hz (:func:`odonetd.speed.cleaning.resample`, as the converter does):

- the first half is "GNSS-aided": the reference speed stands for the filter's speed and k is
  learned from it (0 where the drive is too short or too slow to learn it);
- the second half is an "outage": the track is the reference speed plus an arbitrary constant, a
  known offset ``--offset`` and a drift of ``--drift`` m/s^2 from the half-way point, and the
  filter's speed is the reference plus half the offset (wrong). Each measurement of the line is
  compared with the reference speed at its time.

``--bench`` also prints the cost of :meth:`WheelLine.push` per sample (median, p99, max), and of
the samples that compute a spectrogram column or a measurement, pooled over the drives.

This isolates the line from the navigator: how the navigator uses it is measured by
``tools/evaluate.py outages`` with ``speed.wheel_line.enabled: true`` in ``--config``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


from odonetd.data.drive import DriveError, find_drives, load_drive
from odonetd.nav.navigator import SpeedTrack
from odonetd.speed.cleaning import SAMPLE_RATE_HZ, resample
from odonetd.speed.config import WheelLineConfig
from odonetd.speed.wheel_line import WheelLine

TRACK_CONSTANT_MPS = 7.0  # the track's own arbitrary offset (the navigator's starts wherever)


def drive_report(path: Path, offset_mps: float, drift_mps2: float, cfg: WheelLineConfig | None = None,
                 costs: list | None = None) -> dict:
    """The line on one drive (module docstring); ``costs`` collects (microseconds, kind) per sample."""
    drive = load_drive(path)
    t, x = resample(drive.imu.t_s, np.column_stack([drive.imu.omega_ib_b, drive.imu.f_ib_b]), SAMPLE_RATE_HZ)
    v = drive.speed_ref.at(t)
    v = np.where(np.isfinite(v), v, 0.0)
    half = t.size // 2
    wl = WheelLine(cfg or WheelLineConfig(enabled=True), SAMPLE_RATE_HZ)
    err, contrast = [], []
    for i in range(t.size):
        aided = i < half
        off = 0.0 if aided else offset_mps + drift_mps2 * (t[i] - t[half])
        track = SpeedTrack(0, v[i] + off + TRACK_CONSTANT_MPS, v[i] + 0.5 * off, aided)
        n_col, n_try = wl.counters.columns, _tries(wl)
        a = time.perf_counter()
        m = wl.push(float(t[i]), x[i, :3], x[i, 3:], track)
        us = (time.perf_counter() - a) * 1e6
        if costs is not None:
            costs.append((us, "measurement" if _tries(wl) > n_try else "column" if wl.counters.columns > n_col else "sample"))
        if m is not None:
            err.append(m.speed_mps - v[i])
            contrast.append(m.contrast)
    e = np.array(err)
    return {
        "drive": drive.name,
        "k_hz_per_mps": wl.k_hz_per_mps,
        "outage_s": float(t[-1] - t[half]),
        "measurements": int(e.size),
        "refused": wl.counters.refused,
        "rmse": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "median_abs": float(np.median(np.abs(e))) if e.size else float("nan"),
        "within_0_1": float(np.mean(np.abs(e) < 0.1)) if e.size else float("nan"),
        "contrast_median": float(np.median(contrast)) if contrast else float("nan"),
    }


def _tries(wl: WheelLine) -> int:
    c = wl.counters
    return c.measurements + c.refused


def print_costs(costs: list) -> None:
    us = np.array([c[0] for c in costs])
    kind = np.array([c[1] for c in costs])
    print(f"WheelLine.push, {us.size} samples at {SAMPLE_RATE_HZ:g} Hz: median {np.median(us):.1f} us, "
          f"p99 {np.percentile(us, 99):.1f} us, max {us.max():.0f} us, mean {us.mean():.1f} us")
    for k in ("sample", "column", "measurement"):
        m = kind == k
        if m.any():
            print(f"  {k:12s} {int(m.sum()):6d} x  median {np.median(us[m]):8.1f} us  max {us[m].max():8.0f} us")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drives", nargs="+", help="drive folder(s), or a folder of drive folders")
    ap.add_argument("--offset", type=float, default=0.6, help="the track's offset in the outage half (m/s, default 0.6)")
    ap.add_argument("--drift", type=float, default=0.01, help="the track's drift in the outage half (m/s^2, default 0.01)")
    ap.add_argument("--bench", action="store_true", help="also print the cost per sample")
    args = ap.parse_args(argv)
    paths: list[Path] = []
    for d in args.drives:
        p = Path(d)
        paths += [p] if (p / "imu.csv").exists() else find_drives(p)
    print(f"wheel line, second half of each drive as an outage: track offset {args.offset} m/s, drift {args.drift} m/s^2")
    print(f"{'drive':20s} {'k Hz/(m/s)':>10s} {'outage s':>8s} {'meas':>5s} {'refused':>7s} {'rmse':>6s} "
          f"{'med|e|':>6s} {'<0.1':>5s} {'contrast':>8s}")  # fmt: skip
    costs: list | None = [] if args.bench else None
    for p in paths:
        try:
            r = drive_report(p, args.offset, args.drift, costs=costs)
        except DriveError as e:
            print(f"{p}: {e}", file=sys.stderr)
            return 1
        print(f"{r['drive']:20s} {r['k_hz_per_mps']:10.4f} {r['outage_s']:8.0f} {r['measurements']:5d} {r['refused']:7d} "
              f"{r['rmse']:6.3f} {r['median_abs']:6.3f} {r['within_0_1']:5.2f} {r['contrast_median']:8.2f}")  # fmt: skip
    if costs:
        print_costs(costs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
