"""The drive splits: every drive of ../shared/data/drives in one vehicle, in exactly one role."""

from __future__ import annotations

from pathlib import Path

import pytest

from odonetlab.splits import SplitError, load_splits

REPO = Path(__file__).resolve().parents[1]
DRIVES = REPO.parent / "shared" / "data" / "drives"


def test_every_drive_is_split_once():
    if not DRIVES.is_dir():
        pytest.skip(f"{DRIVES} not present: the recorded drives live beside the repository")
    s = load_splits()
    on_disk = sorted(p.parent.name for p in DRIVES.glob("*/imu.csv"))
    assert sorted(s.drives()) == on_disk
    assert s.vehicles == ("wid", "gnssimu", "kitti")
    for name in on_disk:
        assert s.vehicle_of(name) == name.split("_")[0]
    for vehicle in s.vehicles:
        for role in ("train", "validation", "test"):
            assert s.role(role, vehicle), (vehicle, role)  # each vehicle has drives (or parts) in each role
    whole = [e for e in s.entries if e.whole]
    assert len({e.drive for e in whole}) == len(whole)
    assert len(s.sha256) == 64


def test_a_bad_splits_file_is_refused_with_the_entry_named(tmp_path):
    p = tmp_path / "splits.yaml"
    p.write_text("format: odonet-splits/1\nvehicles:\n  a:\n    train: [x]\n    test: [x]\n")
    with pytest.raises(SplitError, match="drive x is listed 2 times, once as a whole drive"):
        load_splits(p)
    p.write_text("format: odonet-splits/1\nvehicles:\n  a:\n    train: [x]\n  b:\n    test: [x]\n")
    with pytest.raises(SplitError, match=r"drive x is listed under vehicles \['a', 'b'\]"):
        load_splits(p)
    p.write_text("format: odonet-splits/1\nvehicles:\n  a:\n    train: [{drive: x, before_end_s: [.inf, 50]}]\n"
                 "    test: [{drive: x, before_end_s: [60, 0]}]\n")
    with pytest.raises(SplitError, match="overlap"):
        load_splits(p)
    p.write_text("format: odonet-splits/1\nvehicles:\n  a:\n    tests: [x]\n")
    with pytest.raises(SplitError, match=r"vehicles.a: unknown key\(s\) \['tests'\]"):
        load_splits(p)


def test_evaluate_split_selects_the_role_and_scores_a_part_within_it():
    from types import SimpleNamespace

    import numpy as np

    from odonetlab.splits import select_split

    drives = [SimpleNamespace(name=n, imu=SimpleNamespace(t_s=np.array([0.0, 262.0])))
              for n in ("wid_trial02", "wid_trial07", "gnssimu_drive0708a", "kitti_0926_0093")]  # fmt: skip
    chosen, spans, notes = select_split(drives, "test", "speed")
    assert [d.name for d in chosen] == ["wid_trial07", "gnssimu_drive0708a", "kitti_0926_0093"]
    assert spans == {"gnssimu_drive0708a": (172.0, 262.0)}  # its last 90 s
    assert any("not among the folders given" in n for n in notes)
    chosen, spans, notes = select_split(drives, "test", "outages")
    assert "gnssimu_drive0708a" not in [d.name for d in chosen] and any("outages need the whole drive" in n for n in notes)
    assert select_split(drives, None, "speed")[0] == drives
    with pytest.raises(SplitError, match="no drive of the validation split"):
        select_split(drives[:1], "validation", "speed")


def test_a_part_of_a_drive_is_scored_within_its_span_only():
    import numpy as np

    from odonetlab.evaluation.experiments import SpeedSeries, speed_block

    t = np.arange(0.0, 100.0, 0.02)
    truth = np.full(t.size, 10.0)
    raw = np.where(t < 50.0, 12.0, 10.5)  # 2 m/s off in the first half, 0.5 in the second
    s = SpeedSeries("d", t, raw, raw, raw < 0.1, truth, truth, t, raw, truth)
    assert speed_block(s)["raw"]["rmse"] > 1.0
    part = speed_block(s.scored_within(50.0, 100.0))
    assert part["raw"]["rmse"] == pytest.approx(0.5) and part["bus"]["rmse"] == pytest.approx(0.5)
    assert part["samples"] == int(np.sum(t >= 50.0))
