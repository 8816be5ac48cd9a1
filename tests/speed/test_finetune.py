"""Fine-tuning on a label store: a worse model is never written; a better one is, with rollback kept."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from odonetlab.training import finetune as ft
from odonetd.speed.config import LabelStoreConfig, ModelConfig
from odonetd.speed.labels import LabelStore, load_store
from odonetd.speed.model import OdoNetModel, sha256_file

FAST = dataclasses.replace(ft.FINETUNE, epochs=3, patience=3)


@pytest.fixture()
def models(tmp_path, committed_model) -> Path:
    d = tmp_path / "models"
    d.mkdir()
    for f in ("odonet.onnx", "odonet.pt", "odonet.json"):
        shutil.copy2(committed_model[0].parent / f, d / f)
    return d


def _store(tmp_path: Path, cd, label_fn) -> Path:
    cfg = dataclasses.replace(LabelStoreConfig(), enabled=True, directory=tmp_path / "store", chunk_s=60.0)
    s = LabelStore(cfg)
    n = len(cd.t_s)
    for i in range(n):
        lab = cd.speed_label[i]
        if np.isfinite(lab):
            s.add(float(cd.t_s[i]), cd.x[i, :3], cd.x[i, 3:], float(label_fn(i, n, lab)), 0.03, True)
    s.close()
    return cfg.directory


def test_worse_model_is_not_written(tmp_path, models, car2_clean):
    # the training part's labels are wrong by +6 m/s, the held-back part's are right
    store = _store(tmp_path, car2_clean, lambda i, n, v: v + 6.0 if i < 0.75 * n else v)
    before = {p.name: sha256_file(p) for p in models.iterdir()}
    r = ft.finetune(store, models, cfg=FAST, log=lambda *a: None)
    assert not r.written and r.new_rmse > r.old_rmse
    assert {p.name: sha256_file(p) for p in models.iterdir()} == before  # nothing touched, no prev files
    assert not (models / ".odonet.new").exists()


def test_better_model_is_written_with_rollback_and_provenance(tmp_path, models, car2_clean):
    # this "vehicle" reads 3 m/s faster everywhere than the model believes: tuning must learn it
    store = _store(tmp_path, car2_clean, lambda i, n, v: v + 3.0)
    old_sha = sha256_file(models / "odonet.onnx")
    r = ft.finetune(store, models, cfg=FAST, log=lambda *a: None, command="test")
    assert r.written and r.new_rmse < r.old_rmse
    card = json.loads((models / "odonet.json").read_text())
    assert card["onnx_sha256"] == sha256_file(models / "odonet.onnx") != old_sha
    assert card["base_model"]["onnx_sha256"] == old_sha
    t = card["tuned_on"]
    assert t["samples"] == len(load_store(store)) and t["chunks"] and t["holdout_rmse_mps"]["new"] < t["holdout_rmse_mps"]["old"]
    OdoNetModel.load(models / "odonet.onnx", models / "odonet.json", ModelConfig())  # the new card is valid
    assert sha256_file(models / "odonet.prev.onnx") == old_sha
    assert (models / f"odonet.{old_sha[:8]}.onnx").is_file()
    ft.rollback(models)
    assert sha256_file(models / "odonet.onnx") == old_sha
    OdoNetModel.load(models / "odonet.onnx", models / "odonet.json", ModelConfig())


def test_too_small_store_is_refused(tmp_path, models, car2_clean):
    small = dataclasses.replace(car2_clean, t_s=car2_clean.t_s[:300], x=car2_clean.x[:300], speed_label=car2_clean.speed_label[:300])
    store = _store(tmp_path, small, lambda i, n, v: v)
    with pytest.raises(ValueError, match="too few windows"):
        ft.finetune(store, models, cfg=FAST, log=lambda *a: None)
    assert ft.main(["--store", str(store), "--models", str(models)]) == ft.EXIT_BAD_INPUT
