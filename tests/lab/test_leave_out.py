"""tools/odonet_leave_out.py: the folds never train on what they score, and the command runs end to
end on a tiny budget (a few real drives, one fold, one seed, one epoch) writing the card, the JSON
and the table, resuming without retraining and refusing a model made for another run."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from odonetlab.studies.leave_out import Fold, LeaveOutError, lodo_folds, lovo_folds, select_folds, training_drives

REPO = Path(__file__).resolve().parents[2]
TOOL = REPO / "tools" / "odonet_leave_out.py"
VEHICLE_OF = {
    "wid_trial02": "wid", "wid_trial03": "wid", "gnssimu_drive0708a": "gnssimu",
    "kitti_0926_0009": "kitti", "kitti_0926_0014": "kitti", "kitti_0930_0016": "kitti",
}  # fmt: skip


def test_lovo_folds_train_on_no_drive_of_the_left_out_vehicle():
    folds = {f.vehicle: f for f in lovo_folds(VEHICLE_OF)}
    assert set(folds) == {"wid", "gnssimu", "kitti"}
    for v, f in folds.items():
        assert set(f.scored) == {n for n, w in VEHICLE_OF.items() if w == v}
        train = training_drives(f, VEHICLE_OF, VEHICLE_OF)
        assert train and not {VEHICLE_OF[n] for n in train} & {v}


def test_lodo_folds_kitti_by_day_wid_by_drive_gnssimu_none():
    folds, skipped = lodo_folds(VEHICLE_OF)
    assert [f.key for f in folds] == ["kitti/0926", "kitti/0930", "wid/wid_trial02", "wid/wid_trial03"]
    assert folds[0].scored == ("kitti_0926_0009", "kitti_0926_0014")
    assert [s["vehicle"] for s in skipped] == ["gnssimu"]
    for f in folds:  # trained on every other drive, of every vehicle
        assert set(training_drives(f, VEHICLE_OF, VEHICLE_OF)) == set(VEHICLE_OF) - set(f.scored)
    assert [f.key for f in select_folds(folds, ["wid"])] == ["wid/wid_trial02", "wid/wid_trial03"]
    with pytest.raises(LeaveOutError, match="kitti/0101"):
        select_folds(folds, ["kitti/0101"])


def test_training_drives_only_those_the_cleaning_accepted():
    f = Fold("lodo", "wid", "wid_trial02", ("wid_trial02",))
    assert training_drives(f, VEHICLE_OF, ["wid_trial03", "kitti_0926_0009"]) == ("kitti_0926_0009", "wid_trial03")


SMOKE_DRIVES = ("wid_trial02", "wid_trial06", "wid_trial07", "gnssimu_drive0708a", "kitti_0926_0009", "kitti_0928_0039")
FOLD = "wid/wid_trial07"


def _run(out: Path, drives: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(TOOL), "--protocol", "lodo", "--only", FOLD, "--seeds", "0", "--threads", "1",
           "--out", str(out), "--drives", str(drives), *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO)


@pytest.fixture(scope="module")
def smoke(drives_dir: Path, tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    missing = [d for d in SMOKE_DRIVES if not (drives_dir / d).is_dir()]
    if missing:
        pytest.skip(f"drives {', '.join(missing)} not in {drives_dir}")
    root = tmp_path_factory.mktemp("leave_out")
    few = root / "drives"
    few.mkdir()
    for d in SMOKE_DRIVES:
        (few / d).symlink_to(drives_dir / d, target_is_directory=True)
    out = root / "out"
    return out, few, _run(out, few, "--epochs", "1")


def test_end_to_end_fold_model_never_saw_the_scored_drive(smoke):
    out, _, res = smoke
    assert res.returncode == 0, res.stderr[-3000:]
    run_dir = out / "lodo" / "seed0" / "wid-wid_trial07"
    card = json.loads((run_dir / "odonet.json").read_text())
    trained_on = {d["name"] for d in card["training"]["drives"]}
    # every other drive of every vehicle, less the one the offline cleaning refuses (parked throughout)
    assert trained_on == set(SMOKE_DRIVES) - {"wid_trial07", "kitti_0928_0039"}
    assert card["training"]["config"]["seed"] == 0 and card["training"]["config"]["epochs"] == 1
    assert card["leave_out"] == {"protocol": "lodo", "fold": FOLD, "left_out": ["wid_trial07"]}

    report = json.loads((out / "lodo" / "leave_out_lodo.json").read_text())
    assert report["protocol"] == "lodo" and report["seeds"] == [0] and report["epochs"] == 1
    assert "kitti_0928_0039" in report["not_trainable"]
    assert [s["vehicle"] for s in report["skipped"]] == ["gnssimu"]
    fold = next(f for f in report["folds"] if f["key"] == FOLD)
    assert fold["scored"] == ["wid_trial07"] and len(fold["runs"]) == 1
    run = fold["runs"][0]
    assert "wid_trial07" not in run["training"]["drives"]
    for k in ("raw_rmse", "filtered_rmse", "bus_rmse"):
        assert math.isfinite(run["speed"][k]) and run["speed"][k] >= 0, k
        assert fold["aggregate"][k]["n"] == 1 and fold["aggregate"][k]["mean"] == pytest.approx(run["speed"][k])
    assert run["speed"]["samples"] > 1000
    # the evaluator was given the fold's model (through the --model-per-drive layout), not another one
    used = Path(run["per_drive"]["wid_trial07"]["model"])
    assert hashlib.sha256(used.read_bytes()).digest() == hashlib.sha256((run_dir / "odonet.onnx").read_bytes()).digest()
    assert run["outages"] is not None and run["outages"]["outages_used"]["pseudo_odo"] >= 1
    assert fold["aggregate"]["outage_rms_nhc_m"]["n"] == 1
    assert all(not f["runs"] for f in report["folds"] if f["key"] != FOLD)

    table = (out / "lodo" / "leave_out_lodo.md").read_text()
    assert table.startswith("| fold | drives | seeds | raw RMSE m/s | filtered RMSE m/s |")
    row = next(line for line in table.splitlines() if line.startswith(f"| {FOLD} |"))
    assert f"{run['speed']['raw_rmse']:.2f}" in row
    assert "SMOKE RUN: 1 epochs" in table and table in res.stdout
    assert (out / "lodo" / "leave_out_lodo.png").stat().st_size > 1000


def test_rerun_skips_the_done_run_and_refuses_a_mismatched_model(smoke):
    out, few, first = smoke
    assert first.returncode == 0, first.stderr[-3000:]
    card = out / "lodo" / "seed0" / "wid-wid_trial07" / "odonet.json"
    before = card.stat().st_mtime_ns
    again = _run(out, few, "--epochs", "1")
    assert again.returncode == 0, again.stderr[-3000:]
    assert "training skipped" in again.stderr and "scoring skipped" in again.stderr
    assert card.stat().st_mtime_ns == before
    other = _run(out, few, "--epochs", "2")
    assert other.returncode == 2
    assert str(card) in other.stderr and "training.config.epochs is 1" in other.stderr
