#!/usr/bin/env python3
"""A box learning a car it was never trained on, through the daemon's own path.

    .venv/bin/python tools/adapt_on_box.py --base out/odonet_eval_c/models/wid-only \\
        --drive ../shared/data/drives/gnssimu_drive0708a --minutes 1,2,2.9 --test-tail-s 90 [--json]

For each number of minutes M:

1. the first M minutes of the drive (never reaching into the test tail) go, as their firmware and
   UBX bytes (:func:`odonetd.io.drive_stream.drive_stream`), through the processing core
   (:class:`odonetd.core.ProcessingCore`, the daemon's) running the base model, with the label
   store on: the samples the network sees, labelled with the filter's GNSS-aided forward speed,
   exactly what ``odonetd run`` with ``speed.label_store.enabled`` keeps on the box;
2. ``tools/odonet_finetune.py``'s :func:`finetune` tunes a copy of the base model on that store,
   with its safeguards (a held-back part must improve, else the model is left unchanged);
3. the whole drive goes through the core again with the resulting model, GNSS removed over the
   test tail (the last ``--test-tail-s`` seconds): the tail's raw and filtered network speed and
   the speed put on the bus (pseudo-odometer-aided there) are scored against ``speed_ref.csv``.

No reference speed is used for the training. The mounting is the box's installation estimate
(:func:`odonetlab.nav.mounting.estimate_mounting`) from the driving before the tail.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from odonetd.data.drive import Drive, load_drive
from odonetd.io.drive_stream import drive_stream
from odonetlab.training.on_box import box_config, finetune_copy, harvest, run_core


def score_tail(drive: Drive, model_dir: Path, tail_s: float, mount_before_s: float, wheel_line: bool = True) -> dict:
    """Step 3: the whole drive through the core, GNSS removed over the tail; tail errors vs speed_ref."""
    t_end = drive.t_span_s[1]
    t0_tail = t_end - tail_s
    records = drive_stream(drive, keep_fix=drive.gnss.t_s < t0_tail)
    gps0 = json.loads(records[0].data)["gps0_s"]
    samples, _ = run_core(box_config(drive, model_dir, mount_before_s, wheel_line=wheel_line), records)
    rows = []
    for s in samples:
        td = s.t_s - gps0
        if td < t0_tail or s.pseudo is None:
            continue
        bus = s.solution.speed_mps if s.solution is not None and s.solution.initialised else np.nan
        rows.append((td, s.pseudo.speed_raw_mps, s.pseudo.speed_filtered_mps, bus))
    t, raw, filt, bus = np.array(rows).T
    ref = drive.speed_ref.at(t)

    def err(x):
        ok = np.isfinite(ref) & np.isfinite(x)
        e = x[ok] - ref[ok]
        return {"rmse": round(float(np.sqrt(np.mean(e**2))), 3), "mae": round(float(np.mean(np.abs(e))), 3), "n": int(ok.sum())}

    return {"raw": err(raw), "filtered": err(filt), "bus_no_gnss": err(bus)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="folder with the base model (odonet.onnx, .json, .pt)")
    ap.add_argument("--drive", type=Path, required=True, help="drive folder of the car to learn")
    ap.add_argument("--minutes", default="1,2,2.9", help="minutes of driving to learn from (comma-separated)")
    ap.add_argument("--test-tail-s", type=float, default=90.0, help="seconds at the end kept for scoring")
    ap.add_argument("--wheel-line", choices=("on", "off"), default="on",
                    help="the wheel-rotation line in the scoring runs (speed.wheel_line.enabled; default on, as shipped)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    wl = args.wheel_line == "on"

    drive = load_drive(args.drive)
    t_tail = drive.t_span_s[1] - args.test_tail_s
    t_start = drive.t_span_s[0]
    work = Path(tempfile.mkdtemp(prefix="odonet-box-"))
    report = {"drive": drive.name, "base": str(args.base), "test": f"last {args.test_tail_s:g} s, GNSS removed there",
              "wheel_line": args.wheel_line, "before": score_tail(drive, args.base, args.test_tail_s, t_tail - 1.0, wl),
              "after": []}
    b = report["before"]
    print(f"{drive.name}, base {args.base}: tail raw {b['raw']['rmse']:.3f} filtered {b['filtered']['rmse']:.3f} "
          f"bus (no GNSS) {b['bus_no_gnss']['rmse']:.3f} m/s", file=sys.stderr)
    try:
        for mins in (float(x) for x in args.minutes.split(",")):
            t0 = time.monotonic()
            until = min(t_start + 60.0 * mins, t_tail - 1.0) - t_start
            store_dir = work / f"labels-{mins:g}"
            counters = harvest(drive, args.base, until, t_tail - 1.0, store_dir)
            model_dir = work / f"model-{mins:g}"
            row = {"minutes": mins, "labels": counters,
                   **finetune_copy(args.base, model_dir, store_dir, command=f"tools/adapt_on_box.py --minutes {mins:g}")}
            row["score"] = score_tail(drive, model_dir, args.test_tail_s, t_tail - 1.0, wl)
            row["seconds"] = round(time.monotonic() - t0, 1)
            report["after"].append(row)
            s = row["score"]
            print(f"  {mins:g} min: {counters['kept']} labelled samples, "
                  f"{'written' if row['written'] else 'unchanged: ' + row.get('error', 'refused by the held-back check')}; "
                  f"tail raw {s['raw']['rmse']:.3f} filtered {s['filtered']['rmse']:.3f} bus (no GNSS) "
                  f"{s['bus_no_gnss']['rmse']:.3f} m/s ({row['seconds']:.0f} s)", file=sys.stderr)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
