"""A network not yet checked against GNSS on the drive is not used in an outage
(``nav.odometer.outage_refuse_unverified``), on the WID validation drive of ``odonetlab/splits.yaml``.

wid_trial06 is 91 s long; outages of 60 s placed 25 and 30 s after its first fix begin when its
mounting has just been found and the network's error has not been measured for 20 s. With the
rule (shipped), each of the two outages is no more than 10 % worse than NHC alone (the issue's
tolerance); without it, the learned speed is used there and the first is more than twice NHC's
(docs/results.md, eighth session). The new box, the shipped model, the evaluation's own path.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from odonetd.data.drive import load_drive
from odonetlab.evaluation.experiments import outage_experiment

REPO = Path(__file__).resolve().parents[2]
OFFSETS_S = (25.0, 30.0)


def _maxima(drive, overrides: dict | None) -> tuple[dict[str, list[float]], list[dict]]:
    res = outage_experiment([drive], 60.0, 180.0, OFFSETS_S, model_path=REPO / "models" / "odonet.onnx",
                            modes=("nhc", "pseudo_odo"), overrides=overrides)  # fmt: skip
    maxima = {m: [r["max_h_err_m"] for r in res.doc["modes"][m]["outages"]] for m in ("nhc", "pseudo_odo")}
    counters = [run.trace.counters for run in res.runs if run.mode == "pseudo_odo"]
    return maxima, counters


@pytest.mark.parametrize("drive_name", ["wid_trial06"])
def test_early_outages_of_the_validation_drive_are_no_worse_than_nhc(drives_dir, drive_name):
    drive = load_drive(drives_dir / drive_name)
    shipped, counters = _maxima(drive, None)
    trusted, _ = _maxima(drive, {"nav": {"odometer": {"outage_refuse_unverified": False}}})
    print(f"\nmax error per outage (m) at {OFFSETS_S} s: NHC {shipped['nhc']}, learned speed {shipped['pseudo_odo']} "
          f"(without the rule {trusted['pseudo_odo']})")  # fmt: skip
    assert all(c["nav.pseudo_odo_unverified_in_outage"] == 1 for c in counters)
    for nhc, pseudo in zip(shipped["nhc"], shipped["pseudo_odo"]):
        assert pseudo <= 1.10 * nhc
    assert trusted["nhc"] == shipped["nhc"]
    assert trusted["pseudo_odo"][0] > 2.0 * shipped["nhc"][0]  # the case the rule is for
