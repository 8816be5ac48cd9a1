"""The ensemble-spread measurement (odonetlab.studies.ensemble_spread) on synthetic ensembles whose
calibration is known: seeds drawn around the truth with the spread the error has (calibrated: 68 %
within one sigma), and seeds that agree while all being off (overconfident)."""

from __future__ import annotations

import numpy as np
import pytest

from odonetlab.studies.ensemble_spread import aligned_raw, calibration


def test_a_calibrated_ensemble_covers_two_thirds_within_one_spread():
    rng = np.random.default_rng(3)
    truth = rng.uniform(0.0, 20.0, 200_000)
    # 30 seeds scattered about the truth with sd 1: the mean's error has sd 1/sqrt(30), the sample
    # spread estimates 1 -> the error of a single seed (not of the mean) is what one spread covers
    raws = truth + rng.normal(0.0, 1.0, (30, truth.size))
    single = calibration("synthetic", range(30), [(raws, truth)])
    assert single.median_spread_mps == pytest.approx(1.0, rel=0.02)
    # a seed's own error against the ensemble's spread: the Gaussian 68 % / 95 %
    e = np.abs(raws[0] - truth)
    s = raws.std(axis=0, ddof=1)
    assert np.mean(e <= s) == pytest.approx(0.683, abs=0.01)
    assert single.within_1sd > 0.99  # the mean is sqrt(30) times closer than one spread


def test_seeds_that_agree_while_off_are_reported_overconfident():
    rng = np.random.default_rng(4)
    truth = rng.uniform(0.0, 20.0, 50_000)
    raws = truth - 3.0 + rng.normal(0.0, 0.2, (3, truth.size))  # all three read 3 m/s low
    r = calibration("overconfident", (0, 1, 2), [(raws, truth)])
    assert r.ensemble_rmse_mps == pytest.approx(3.0, rel=0.02)
    assert r.within_1sd < 0.01 and r.median_error_over_spread > 10.0


def test_only_the_instants_every_seed_has_are_used():
    t_a = np.arange(0.0, 10.0, 0.02)
    t_b = t_a[10:]  # seed b's run started its output 10 samples later
    truth = np.ones_like(t_a)
    per_seed = [{"d": (t_a, truth + 0.1, truth)}, {"d": (t_b, truth[10:] - 0.1, truth[10:])}, {"e": (t_a, truth, truth)}]
    with pytest.raises(ValueError, match="at least one seed"):
        aligned_raw([])
    assert aligned_raw(per_seed) == []  # no drive is in every seed's run
    (raws, tr), = aligned_raw(per_seed[:2])
    assert raws.shape == (2, t_b.size) and np.allclose(raws[0] - raws[1], 0.2)


def test_fewer_than_two_seeds_is_refused_naming_the_fold():
    with pytest.raises(ValueError, match="fold kitti: 1 seed"):
        calibration("kitti", (0,), [])
