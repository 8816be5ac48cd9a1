"""The sigma laws of odonetlab.studies.uncertainty: fitted on errors of a known law they find it and
cover 68 / 95 %; a model that trained on a scored drive is refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from odonetlab.studies.uncertainty import UncertaintyError, check_unseen, coverage, fit_constant, fit_linear


def test_the_linear_law_finds_a_speed_dependent_sigma_and_covers_68_percent():
    rng = np.random.default_rng(0)
    v = rng.uniform(0.0, 20.0, 200_000)
    e = rng.normal(0.0, 0.3 + 0.1 * v)
    lin, const = fit_linear(v, e), fit_constant(v, e)
    assert lin.a_mps == pytest.approx(0.3, abs=0.02) and lin.b == pytest.approx(0.1, abs=0.003)
    c = coverage(lin, v, e)
    assert c["within_1"] == pytest.approx(0.683, abs=0.005) and c["within_2"] == pytest.approx(0.954, abs=0.005)
    k = coverage(const, v, e)
    assert k["nll"] > c["nll"]  # the constant law is the worse fit of a speed-dependent error
    slow, fast = k["bins"][0], k["bins"][-1]
    assert slow["within_1"] > 0.9 and fast["within_1"] < 0.6  # and it is too wide slow, too narrow fast


def test_a_model_that_trained_on_a_scored_drive_or_part_is_refused():
    card = {"training": {"drives": [{"name": "a", "span_s": None}, {"name": "g", "span_s": [None, 100.0]}]}}
    check_unseen(card, {"b": None, "g": (101.0, 130.0)}, Path("c.json"))  # g scored after its trained span
    with pytest.raises(UncertaintyError, match="trained on a"):
        check_unseen(card, {"a": None}, Path("c.json"))
    with pytest.raises(UncertaintyError, match="trained on g"):
        check_unseen(card, {"g": (90.0, 130.0)}, Path("c.json"))
