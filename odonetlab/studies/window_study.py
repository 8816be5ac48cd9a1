"""Would a longer window help? Leave-one-drive-out OdoNet at other window lengths (a study, not the shipped model).

    .venv/bin/python tools/odonet_window_study.py --windows 50 100 --test wid_trial02 wid_trial03 wid_trial04 wid_trial07 wid_trial08

For each window length L and each test drive: a model of the shipped recipe with an L-sample window
(``ArchSpec.window``; the same four conv/pool stages, so the fully connected layer grows with L),
trained from ``--seed`` on every other drive, scored on the test drive's windows against
``speed_ref.csv`` at the window's end: the raw network's RMSE per drive, pooled, and by
5 m/s bin with the signed mean error (``odonetlab.speed.metrics.speed_bins``).

Why: at 50 Hz a 1 s window resolves the wheel-rotation line (``odonetd/speed/wheel_line.py``,
k v = 2-6 Hz at 4-12 m/s) only to about 1 Hz, about 2 m/s. The daemon refuses a model whose card's
window differs from ``speed.model.window`` (50 by default), so this measures the network alone, in torch, on the offline cleaning (``odonetlab.speed.dataset``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np


from odonetlab.training import pipeline
from odonetlab.training.train import train

from odonetlab.speed import metrics
from odonetlab.speed.dataset import windows_at


def _parse_test(test: str) -> tuple[str, float | None]:
    """``NAME`` (the whole drive left out) or ``NAME:tail=S`` (only its last S seconds)."""
    name, _, opt = test.partition(":")
    if not opt:
        return name, None
    key, _, value = opt.partition("=")
    try:
        tail_s = float(value) if key == "tail" else -1.0
    except ValueError:
        tail_s = -1.0
    if not tail_s > 0:
        raise SystemExit(f"--test {test}: expected NAME or NAME:tail=SECONDS")
    return name, tail_s


def study(drives_dir: Path, windows: list[int], tests: list[str], seed: int, log) -> dict:
    cds = pipeline.clean_all(drives_dir, None, log=lambda *a: None)
    missing = [t for t in tests if _parse_test(t)[0] not in cds]
    if missing:
        raise SystemExit(f"{drives_dir}: no drive {', '.join(missing)} (found {', '.join(cds)})")
    out: dict = {"seed": seed, "windows": {}}
    for L in windows:
        cfg = dataclasses.replace(pipeline.DEFAULT_TRAIN, seed=seed, arch=dataclasses.replace(pipeline.DEFAULT_TRAIN.arch, window=L))
        per, est_all, ref_all = [], [], []
        for test in tests:
            t0 = time.perf_counter()
            name, tail_s = _parse_test(test)
            cd = cds[name]
            if tail_s is None:  # the whole drive left out
                names, t_train, t_test = [n for n in cds if n != name], None, None
            else:  # the drive's last tail_s seconds left out, one window of guard before them
                train_range, t_test = pipeline.tail_range(cd, tail_s, L)
                names, t_train = list(cds), {name: train_range}
            res = train(pipeline.segments(cds, names, t_train, length=L), None, cfg, log=lambda *a: None)
            ends = cd.window_ends(length=L, t_range=t_test)
            est = pipeline.torch_predictor(res.model)(windows_at(cd.x, ends, L).astype(np.float32))
            ref = cd.speed_ref_raw[ends]
            per.append({"drive": test, "samples": int(ends.size), "rmse": metrics.rmse(est, ref), "val_rmse": res.best_val_rmse})
            est_all.append(est)
            ref_all.append(ref)
            log(f"window {L}: {test} raw RMSE {per[-1]['rmse']:.3f} m/s ({time.perf_counter() - t0:.0f} s)")
        est, ref = np.concatenate(est_all), np.concatenate(ref_all)
        out["windows"][str(L)] = {"drives": per, "pooled_rmse": metrics.rmse(est, ref), "bins": metrics.speed_bins(est, ref)}
    return out


def table(doc: dict) -> str:
    lines = [f"leave-one-drive-out raw network RMSE against speed_ref (m/s), seed {doc['seed']}"]
    for L, w in doc["windows"].items():
        cells = "  ".join(f"{d['drive']} {d['rmse']:.3f}" for d in w["drives"])
        bins = "  ".join(f"{b['lo']:.0f}-{b['hi']:.0f}: {b['rmse']:.2f} / {b['bias']:+.2f}" for b in w["bins"] if b["n"])
        lines.append(f"window {L:>4} ({int(L) / 50:.1f} s): {cells}  pooled {w['pooled_rmse']:.3f}   bins rmse / bias {bins}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=Path, default=pipeline.DEFAULT_DRIVES, help="folder of drive folders")
    ap.add_argument("--windows", type=int, nargs="+", default=[50, 100], help="window lengths in 50 Hz samples")
    ap.add_argument("--test", nargs="+", required=True, help="drives to leave out, one model each; NAME:tail=90 leaves "
                    "out only the drive's last 90 s (a car with one drive)")
    ap.add_argument("--seed", type=int, default=pipeline.DEFAULT_TRAIN.seed)
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = ap.parse_args(argv)
    for L in args.windows:
        try:
            dataclasses.replace(pipeline.DEFAULT_TRAIN.arch, window=L)
        except ValueError as exc:
            ap.error(f"--windows: {exc}")
    doc = study(args.drives, args.windows, args.test, args.seed, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps(doc, indent=1) if args.json else table(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
