"""The shipped model keeps the protocol of odonetlab/splits.yaml: it was trained on the training
drives only (the part of a drive the split gives them), and its card says so with the split file's
sha256, each drive's vehicle and the sha256 of its files."""

from __future__ import annotations

import json

from odonetd.speed.cleaning import SAMPLE_RATE_HZ, WINDOW_SAMPLES
from odonetlab.splits import load_splits
from odonetlab.training import pipeline


def test_the_shipped_model_saw_no_validation_or_test_drive(committed_model):
    card = json.loads(committed_model[1].read_text())
    tr = card["training"]
    splits = load_splits()
    sp = tr.get("splits")
    assert sp is not None, f"{committed_model[1]}: the card names no split file (trained without odonetlab/splits.yaml)"
    assert sp["sha256"] == splits.sha256, "odonetlab/splits.yaml changed since the model was trained: python tools/odonet_train.py"
    assert sp["role"] == "train"
    train = {e.drive: e for e in splits.role("train")}
    names = [d["name"] for d in tr["drives"]]
    outside = sorted(set(names) - set(train))
    assert not outside, f"trained on drives that are not training drives: {outside}"
    assert set(names) | set(sp["not_trainable"]) == set(train), "a training drive is neither trained on nor reported refused"
    for d in tr["drives"]:
        e = train[d["name"]]
        assert d["vehicle"] == e.vehicle and len(d["files_sha256"]) >= 2
        assert (d["span_s"] is None) == e.whole, f"{d['name']}: span {d['span_s']} for a split entry {e.before_end_s}"
    assert sum(len(v) for v in sp["drives_by_vehicle"].values()) == len(names)
    assert set(sp["drives_by_vehicle"]) == set(splits.vehicles)


def test_the_split_training_set_stops_a_window_before_validation(drives_dir):
    names, spans, splits = pipeline.split_training_set(drives_dir, "train")
    assert names == list(dict.fromkeys(e.drive for e in splits.role("train")))
    partial = [e for e in splits.role("train") if not e.whole]
    assert set(spans) == {e.drive for e in partial}
    for e in partial:
        (val,) = [v for v in splits.role("validation") if v.drive == e.drive]
        train_end = spans[e.drive][1]
        t_end = train_end + e.before_end_s[1]
        val_start = t_end - val.before_end_s[0]
        # a training window ends before train_end; a validation window starts one window before its end
        assert val_start - WINDOW_SAMPLES / SAMPLE_RATE_HZ >= train_end - 1e-9
