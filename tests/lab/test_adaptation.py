"""tools/odonet_adapt_study.py: the car's own driving and the scored set never share a drive (or a
part of one), and the command runs end to end on a tiny case (KITTI, three short drives to learn
from, one to score, a one-epoch model trained on wid_trial02 as the model that never saw the car,
seed 0, 1 minute, two epochs): the labels are the filter's speed, not ``speed_ref.csv``, and a rerun redoes nothing."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from odonetlab.splits import load_splits
from odonetlab.training import pipeline
from odonetlab.studies.adaptation import plan_vehicle
from odonetd.speed.config import SpeedConfig

REPO = Path(__file__).resolve().parents[2]
TOOL = REPO / "tools" / "odonet_adapt_study.py"


def _spans(names, t_end: float = 300.0) -> dict[str, tuple[float, float]]:
    return {n: (0.0, t_end) for n in names}


def test_plans_adapt_on_train_then_validation_and_score_the_test_entries():
    splits = load_splits()
    for v in splits.vehicles:
        names = [e.drive for e in splits.entries if e.vehicle == v]
        plan = plan_vehicle(splits, v, _spans(names))
        assert plan.adapt and plan.scored and not plan.missing
        for a in plan.adapt:
            assert not any(a.overlaps(s) for s in plan.scored), (v, a)
    wid = plan_vehicle(splits, "wid", _spans(e.drive for e in splits.entries if e.vehicle == "wid"))
    assert [s.drive for s in wid.adapt] == ["wid_trial02", "wid_trial03", "wid_trial04", "wid_trial06"]
    assert [s.drive for s in wid.scored] == ["wid_trial07", "wid_trial08"] and wid.whole == {"wid_trial07", "wid_trial08"}
    # gnssimu: one drive, learned on up to 91 s before its end (its train and validation parts), scored on the last 90 s
    g = plan_vehicle(splits, "gnssimu", {"gnssimu_drive0708a": (10.0, 272.0)})
    assert [(s.t0_s, s.t1_s) for s in g.adapt] == [(10.0, 181.0)]
    assert [(s.t0_s, s.t1_s) for s in g.scored] == [(182.0, 272.0)] and not g.whole
    # a drive not among the folders given is named, not silently used
    part = plan_vehicle(splits, "wid", _spans(["wid_trial02", "wid_trial07"]))
    assert [s.drive for s in part.adapt] == ["wid_trial02"] and "wid_trial03" in part.missing


LEARN = ("kitti_0926_0009", "kitti_0926_0015", "kitti_0926_0019")  # train split of splits.yaml, 128 s in all
SCORED = "kitti_0926_0018"  # its test split
POISON_MPS = 55.0  # what speed_ref.csv of the drives learned from says in this test


def _run(out: Path, lovo: Path, drives: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(TOOL), "--lovo", str(lovo), "--out", str(out), "--drives", str(drives), "--vehicles", "kitti",
           "--seeds", "0", "--minutes", "1", "--epochs", "2", "--threads", "1"]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)


@pytest.fixture(scope="module")
def smoke(drives_dir: Path, tmp_path_factory):
    missing = [d for d in (*LEARN, SCORED) if not (drives_dir / d).is_dir()]
    if missing:
        pytest.skip(f"drives {', '.join(missing)} not in {drives_dir}")
    if not (drives_dir / "wid_trial02").is_dir():
        pytest.skip(f"no drive wid_trial02 in {drives_dir} to train the model that never saw KITTI")
    root = tmp_path_factory.mktemp("adapt")
    few = root / "drives"
    for d in LEARN:  # the real IMU and GNSS; a reference speed that is wrong everywhere
        (few / d).mkdir(parents=True)
        for f in (drives_dir / d).iterdir():
            if f.name != "speed_ref.csv":
                (few / d / f.name).symlink_to(f)
        t = np.loadtxt(drives_dir / d / "speed_ref.csv", delimiter=",", skiprows=1)[:, 0]
        (few / d / "speed_ref.csv").write_text("t,speed\n" + "".join(f"{x:.4f},{POISON_MPS}\n" for x in t))
    (few / SCORED).symlink_to(drives_dir / SCORED, target_is_directory=True)
    lovo = root / "lo" / "lovo" / "seed0" / "kitti"  # a model that never saw KITTI (the shipped one did)
    cds = pipeline.clean_all(drives_dir, ["wid_trial02"], log=lambda *a: None)
    cfg = dataclasses.replace(pipeline.DEFAULT_TRAIN, epochs=1)
    trained = pipeline.train(pipeline.segments(cds, list(cds), length=cfg.arch.window), None, cfg, log=lambda *a: None)
    pipeline.write_model(trained, cds, lovo, "tests/lab/test_adaptation.py: one epoch on wid_trial02")
    out = root / "out"
    return out, root / "lo", few, drives_dir, _run(out, root / "lo", few)


def test_end_to_end_learns_from_the_filter_and_scores_other_drives(smoke):
    out, _, _, real_drives, res = smoke
    assert res.returncode == 0, res.stderr[-3000:]
    vdir = out / "seed0" / "kitti"
    harvest = json.loads((vdir / "harvest.json").read_text())
    used = [d for d in harvest["drives"] if d.get("counters", {}).get("kept")]
    assert used and {d["drive"] for d in used} <= set(LEARN)
    assert harvest["minutes_available"] >= 1
    ft = json.loads((vdir / "m1" / "finetune.json").read_text())
    assert ft["available"] and set(ft["labels"]["drives"]) <= set(LEARN) and SCORED not in ft["labels"]["drives"]
    for m in ("m0", "m1"):
        score = json.loads((vdir / m / "score.json").read_text())
        assert set(score["per_drive"]) == {SCORED}
        # 20 s of network outputs (one every speed.network_stride samples)
        assert math.isfinite(score["speed"]["raw_rmse"]) and score["speed"]["samples"] > 1000 // SpeedConfig().network_stride

    # the labels are the navigation filter's speed: near the true reference, nowhere the poisoned one
    from odonetd.data.drive import load_drive
    from odonetd.speed.labels import load_store

    data = load_store(vdir / "m1" / "store")
    assert len(data) == 3000
    assert np.all(np.abs(data.label_mps - POISON_MPS) > 10.0)
    errs = []
    for d in used:
        lo, hi = d["gps_span_s"]
        sel = (data.t_s >= lo) & (data.t_s <= hi)
        ref = load_drive(real_drives / d["drive"]).speed_ref.at(data.t_s[sel] - lo + d["span_s"][0])
        errs.append(data.label_mps[sel] - ref)
    e = np.concatenate(errs)
    e = e[np.isfinite(e)]
    assert e.size > 2000 and float(np.sqrt(np.mean(e**2))) < 1.0

    report = json.loads((out / "adaptation.json").read_text())
    (veh,) = report["vehicles"]
    assert veh["vehicle"] == "kitti" and report["smoke"] and report["minutes"] == [1]
    assert [s["drive"] for s in veh["plan"]["scored"]] == [SCORED]
    assert [a["minutes"] for a in veh["aggregate"]] == [0, 1] and veh["aggregate"][1]["seeds"] == 1
    table = (out / "adaptation.md").read_text()
    assert "| kitti |" in table and "SMOKE RUN" in table and table in res.stdout
    assert (out / "adaptation.png").stat().st_size > 1000


def test_rerun_redoes_nothing(smoke):
    out, lovo, few, _, first = smoke
    assert first.returncode == 0, first.stderr[-3000:]
    vdir = out / "seed0" / "kitti"
    files = [vdir / "harvest.json", vdir / "m1" / "finetune.json", vdir / "m0" / "score.json", vdir / "m1" / "score.json"]
    before = [f.stat().st_mtime_ns for f in files]
    again = _run(out, lovo, few)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "harvest skipped" in again.stderr and "fine-tune skipped" in again.stderr and "scoring skipped" in again.stderr
    assert [f.stat().st_mtime_ns for f in files] == before
