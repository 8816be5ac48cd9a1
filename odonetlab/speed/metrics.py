"""Speed error metrics shared by tools/odonet_eval.py and tools/evaluate.py.

Every function takes the estimate and the truth at the same instants and ignores pairs where
either is not finite. Zero velocity: the positive class is standstill (speed below the threshold),
``precision = tp / (tp + fp)``, ``recall = tp / (tp + fn)`` (paper sec. IV.C).
"""

from __future__ import annotations

import numpy as np

PAPER_BINS: tuple[tuple[float, float], ...] = ((0.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, 20.0), (20.0, 25.0))


def _pair(est: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    est = np.asarray(est, dtype=float)
    truth = np.asarray(truth, dtype=float)
    if est.shape != truth.shape:
        raise ValueError(f"estimate shape {est.shape} differs from truth shape {truth.shape}")
    ok = np.isfinite(est) & np.isfinite(truth)
    return est[ok], truth[ok]


def rmse(est: np.ndarray, truth: np.ndarray) -> float:
    e, t = _pair(est, truth)
    return float(np.sqrt(np.mean((e - t) ** 2))) if e.size else float("nan")


def mae(est: np.ndarray, truth: np.ndarray) -> float:
    e, t = _pair(est, truth)
    return float(np.mean(np.abs(e - t))) if e.size else float("nan")


def error_stats(est: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    return {"rmse": rmse(est, truth), "mae": mae(est, truth)}


def speed_bins(est: np.ndarray, truth: np.ndarray, bins=PAPER_BINS) -> list[dict[str, float]]:
    """Error per reference-speed bin ``[lo, hi)`` (the last bin includes ``hi``): RMSE, MAE and the
    mean signed error ``bias`` (estimate - truth), which shows a network reading high at low speeds
    and low at high ones (the conditional mean of an MSE fit shrinks towards the usual speed) where
    the RMSE alone does not."""
    e, t = _pair(est, truth)
    out = []
    for i, (lo, hi) in enumerate(bins):
        sel = (t >= lo) & ((t <= hi) if i == len(bins) - 1 else (t < hi))
        n = int(sel.sum())
        out.append(
            {
                "lo": lo,
                "hi": hi,
                "n": n,
                "rmse": float(np.sqrt(np.mean((e[sel] - t[sel]) ** 2))) if n else float("nan"),
                "mae": float(np.mean(np.abs(e[sel] - t[sel]))) if n else float("nan"),
                "bias": float(np.mean(e[sel] - t[sel])) if n else float("nan"),
            }
        )
    return out


def zero_velocity_confusion(
    est_zero: np.ndarray, truth_speed: np.ndarray, threshold_mps: float = 0.1
) -> dict[str, float]:
    """Confusion counts of a standstill flag against ``truth_speed < threshold_mps``."""
    flag = np.asarray(est_zero)
    truth_speed = np.asarray(truth_speed, dtype=float)
    ok = np.isfinite(truth_speed)
    if flag.dtype != bool:
        ok &= np.isfinite(flag.astype(float))
    flag = flag[ok].astype(bool)
    truth = truth_speed[ok] < threshold_mps
    tp = int(np.sum(flag & truth))
    fp = int(np.sum(flag & ~truth))
    tn = int(np.sum(~flag & ~truth))
    fn = int(np.sum(~flag & truth))
    return {
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / (tp + fn) if tp + fn else float("nan"),
    }


def speed_report(
    raw: np.ndarray, filtered: np.ndarray, zero_flag: np.ndarray, truth: np.ndarray, threshold_mps: float = 0.1
) -> dict:
    """One drive's (or a pool's) block of the issue-6 JSON: samples, raw, filtered, bins, zero_velocity.

    The bins are of the filtered speed (the paper's Tables I-III); ``bins_raw`` holds the raw ones.
    """
    truth = np.asarray(truth, dtype=float)
    return {
        "samples": int(np.sum(np.isfinite(truth) & np.isfinite(np.asarray(raw, dtype=float)))),
        "raw": error_stats(raw, truth),
        "filtered": error_stats(filtered, truth),
        "bins": speed_bins(filtered, truth),
        "bins_raw": speed_bins(raw, truth),
        "zero_velocity": zero_velocity_confusion(zero_flag, truth, threshold_mps),
    }
