"""The metric functions that tools/odonet_eval.py and tools/evaluate.py share."""

from __future__ import annotations

import math

import numpy as np

from odonetlab.speed import metrics


def test_rmse_mae_ignore_nan():
    est = np.array([1.0, 2.0, np.nan, 4.0])
    tru = np.array([1.0, 3.0, 5.0, np.nan])
    assert metrics.rmse(est, tru) == math.sqrt(0.5)
    assert metrics.mae(est, tru) == 0.5


def test_bins_by_truth_and_last_bin_closed():
    tru = np.array([0.0, 4.9, 5.0, 12.0, 25.0, 26.0])
    est = tru + np.array([1.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    b = metrics.speed_bins(est, tru)
    assert [x["n"] for x in b] == [2, 1, 1, 0, 1]
    assert b[0]["rmse"] == 1.0 and b[1]["mae"] == 2.0 and b[4]["rmse"] == 4.0
    assert math.isnan(b[3]["rmse"]) and math.isnan(b[3]["bias"])
    # the signed mean error: high in one bin, low in another, zero mean in a third
    est2 = tru + np.array([0.5, 1.5, -2.0, 3.0, -4.0, 5.0])
    b2 = metrics.speed_bins(est2, tru, bins=((0.0, 5.0), (5.0, 10.0), (10.0, 26.0)))
    assert [x["bias"] for x in b2] == [1.0, -2.0, 4.0 / 3.0]
    assert b2[0]["mae"] == 1.0


def test_zero_velocity_confusion():
    flag = np.array([True, True, False, False, True])
    tru = np.array([0.0, 0.5, 0.05, 2.0, np.nan])
    z = metrics.zero_velocity_confusion(flag, tru, 0.1)
    assert (z["tp"], z["fp"], z["tn"], z["fn"]) == (1, 1, 1, 1)
    assert z["precision"] == 0.5 and z["recall"] == 0.5


def test_report_keys_are_the_issue6_keys():
    t = np.linspace(0, 12, 100)
    r = metrics.speed_report(t + 0.1, t, t < 0.1, t)
    assert set(r) >= {"samples", "raw", "filtered", "bins", "zero_velocity"}
    assert set(r["raw"]) == {"rmse", "mae"}
    assert set(r["bins"][0]) == {"lo", "hi", "n", "rmse", "mae", "bias"}
    assert set(r["zero_velocity"]) == {"tp", "fp", "tn", "fn", "precision", "recall"}
