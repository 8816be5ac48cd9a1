"""The evaluation's figures say what was scored: installation, model, in-sample or unseen."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from odonetlab.evaluation.experiments import SpeedSeries  # noqa: E402
from odonetlab.evaluation.plots import scored_what, speed_figures, trained_on  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "odonet.onnx"


def test_the_title_line_names_the_installation_and_whether_the_model_saw_the_drive():
    seen = trained_on(MODEL)
    assert seen and "wid_trial02" in seen
    assert scored_what("wid_trial02", "new", MODEL) == (
        "new box (nothing saved, mounting found while driving); model odonet.onnx, trained on this drive (in-sample)"
    )
    assert scored_what("some_other_car", "calibrated", MODEL).endswith("drive unseen by the model")
    assert scored_what("x", "offline", None) == "mounting estimated offline from the whole drive; no model"
    assert trained_on(REPO / "no_such_model.onnx") is None


def test_speed_figures_are_written_with_their_titles(tmp_path):
    import matplotlib.pyplot as plt

    t = np.arange(0.0, 60.0, 0.02)
    v = 5.0 + np.sin(t / 10.0)
    s = SpeedSeries("wid_trial02", t, v + 0.1, v, v < 0.1, v, v, t, v + 0.05, v)
    titles: list[str] = []
    real_savefig = plt.Figure.savefig

    def savefig(fig, path, *a, **k):
        titles.extend(ax.get_title() for ax in fig.axes)
        if fig._suptitle is not None:
            titles.append(fig._suptitle.get_text())
        return real_savefig(fig, path, *a, **k)

    plt.Figure.savefig = savefig
    try:
        paths = speed_figures([s], tmp_path, {"installation": "new", "drives": [{"name": "wid_trial02", "installation": {"mounting_status": "none"}, "model": str(MODEL)}]})
    finally:
        plt.Figure.savefig = real_savefig
    assert [p.name for p in paths] == ["speed_wid_trial02.png", "speed_error_distribution.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert any("new box" in x and "in-sample" in x for x in titles)
    assert any(x.startswith("Speed error over 1 drive(s)") for x in titles)
