"""Does the spread of an ensemble of seeds say how wrong the network is on a car it never saw?

    python tools/odonet_ensemble_spread.py --lovo OUT/lovo [--seeds 0 1 2] [--json]

The models of one leave-one-out fold trained with different seeds (``tools/odonet_leave_out.py``,
its ``PROTOCOL/seedS/FOLD/series.npz``: the raw network speed of every left-out drive, paired with
the reference) form an ensemble. At each network output the ensemble's speed is the mean over the
seeds, its uncertainty the sample standard deviation (ddof 1) across them. A calibrated
uncertainty covers the error inside one sigma 68 % of the time (a Gaussian error; the issue asks
for 60-75 %) and inside two sigma 95 %.

Per fold (for LOVO, per left-out vehicle), over the output instants that every seed's run has:
the ensemble mean's RMSE, the median spread, the shares of ``|mean - truth|`` within one and two
spreads, and the median of ``|mean - truth| / spread`` (1.0 calibrated at the median; above, the
ensemble is overconfident by about that factor). Nothing is fitted: this measures the spread as
the models give it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from odonetlab.studies.leave_out import load_series

Array = np.ndarray


@dataclass(frozen=True)
class SpreadCalibration:
    fold: str
    seeds: tuple[int, ...]
    drives: int
    samples: int
    ensemble_rmse_mps: float
    median_spread_mps: float
    within_1sd: float  # share of |mean - truth| <= spread
    within_2sd: float
    median_error_over_spread: float


def aligned_raw(per_seed: Sequence[dict[str, tuple[Array, Array, Array]]]) -> list[tuple[Array, Array]]:
    """Per drive present in every seed's run: (raw speeds, seeds x instants; truth) at the output
    instants all seeds share. ``per_seed[i][drive] = (t_net_s, raw, truth_raw)``."""
    if not per_seed:
        raise ValueError("an ensemble needs the runs of at least one seed")
    drives = sorted(set.intersection(*(set(s) for s in per_seed)))
    out = []
    for d in drives:
        common = per_seed[0][d][0]
        for s in per_seed[1:]:
            common = np.intersect1d(common, s[d][0])
        if common.size == 0:
            continue
        raws = [s[d][1][np.searchsorted(s[d][0], common)] for s in per_seed]
        t0, _, truth = per_seed[0][d]
        out.append((np.array(raws), truth[np.searchsorted(t0, common)]))
    return out


def calibration(fold: str, seeds: Sequence[int], drives: Sequence[tuple[Array, Array]]) -> SpreadCalibration:
    """The module docstring's figures of one fold's ensemble (``drives`` from :func:`aligned_raw`)."""
    if len(seeds) < 2:
        raise ValueError(f"ensemble of fold {fold}: {len(seeds)} seed(s); a spread needs at least 2")
    err, sd = [], []
    for raws, truth in drives:
        mean = raws.mean(axis=0)
        s = raws.std(axis=0, ddof=1)
        ok = np.isfinite(mean) & np.isfinite(truth) & np.isfinite(s)
        err.append(np.abs(mean - truth)[ok])
        sd.append(s[ok])
    e = np.concatenate(err) if err else np.zeros(0)
    s = np.concatenate(sd) if sd else np.zeros(0)
    if e.size == 0:
        raise ValueError(f"ensemble of fold {fold}: no instant with every seed's output and a reference")
    return SpreadCalibration(
        fold=fold, seeds=tuple(seeds), drives=len(drives), samples=int(e.size),
        ensemble_rmse_mps=float(np.sqrt(np.mean(e * e))), median_spread_mps=float(np.median(s)),
        within_1sd=float(np.mean(e <= s)), within_2sd=float(np.mean(e <= 2.0 * s)),
        median_error_over_spread=float(np.median(e / np.maximum(s, 1e-9))),
    )  # fmt: skip


def fold_calibration(protocol_dir: Path, fold: str, seeds: Sequence[int]) -> SpreadCalibration:
    """Read ``protocol_dir/seedS/fold/series.npz`` of each seed and measure the fold's ensemble."""
    per_seed = []
    for s in seeds:
        path = protocol_dir / f"seed{s}" / fold / "series.npz"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no scored series for fold {fold} seed {s} (run tools/odonet_leave_out.py)")
        per_seed.append({x.name: (np.asarray(x.t_net_s, float), np.asarray(x.raw, float), np.asarray(x.truth_raw, float))
                         for x in load_series(path)})  # fmt: skip
    return calibration(fold, seeds, aligned_raw(per_seed))


def markdown(rows: Sequence[SpreadCalibration]) -> str:
    lines = ["| fold | seeds | drives | samples | ensemble RMSE m/s | median spread m/s | within 1 sd | within 2 sd | median err/spread |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r.fold} | {' '.join(map(str, r.seeds))} | {r.drives} | {r.samples} | {r.ensemble_rmse_mps:.2f} | "
                     f"{r.median_spread_mps:.2f} | {100 * r.within_1sd:.1f} % | {100 * r.within_2sd:.1f} % | "
                     f"{r.median_error_over_spread:.1f} |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lovo", type=Path, required=True, metavar="DIR",
                    help="a protocol folder of tools/odonet_leave_out.py (OUT/lovo or OUT/lodo)")  # fmt: skip
    ap.add_argument("--folds", nargs="+", default=["wid", "gnssimu", "kitti"], help="fold folders (default the LOVO vehicles)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    try:
        rows = [fold_calibration(args.lovo, f, args.seeds) for f in args.folds]
    except (FileNotFoundError, ValueError) as exc:
        print(f"odonet_ensemble_spread: {exc}", file=sys.stderr)
        return 1
    print(json.dumps([asdict(r) for r in rows]) if args.json else markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
