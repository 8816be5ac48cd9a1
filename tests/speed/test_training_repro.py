"""Training is reproducible from its seed.

The fast test trains a small configuration twice on one real drive and requires identical
weights and metrics. Re-training the committed model (about 2-5 min on 2 shared cores) and
comparing with its card within ``validation.repro_tolerance_mps`` runs when ODONETD_SLOW=1; it holds
on the machine that trained the model: torch's CPU kernels may take other paths on another processor,
and on another machine the same seed gave another model (models/README.md has the figures).
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from odonetlab.training import pipeline
from odonetlab.training.net import ArchSpec
from odonetlab.training.train import Segment, TrainConfig, train

def test_same_seed_same_model(car2_clean):
    cfg = dataclasses.replace(TrainConfig(), epochs=2, arch=ArchSpec(conv_channels=(8, 8, 8, 8), fc_units=(16, 8)))
    seg = [Segment(car2_clean, car2_clean.window_ends(stride=3))]
    a = train(seg, None, cfg, log=lambda *x: None)
    b = train(seg, None, cfg, log=lambda *x: None)
    assert a.history == b.history
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    c = train(seg, None, dataclasses.replace(cfg, seed=1), log=lambda *x: None)
    assert c.history != a.history  # the seed matters (the test can fail)


@pytest.mark.skipif(os.environ.get("ODONETD_SLOW") != "1", reason="re-training the committed model takes minutes: set ODONETD_SLOW=1")
def test_committed_model_retrains_to_its_card(tmp_path, committed_model, drives_dir):
    card = json.loads(committed_model[1].read_text())
    tol = card["validation"]["repro_tolerance_mps"]
    names = [d["name"] for d in card["training"]["drives"]]
    cds = pipeline.clean_all(drives_dir, names, log=lambda *a: None)
    for d in card["training"]["drives"]:
        assert cds[d["name"]].file_sha256 == d["files_sha256"], f"{d['name']}: the drive files changed since training"
        got = cds[d["name"]].compensation.describe()
        want = dict(d["compensation"])
        # the estimator's module moved (odonetd.nav.mounting -> odonetlab.nav.mounting); its figures must not
        assert got.pop("mounting_source").endswith("nav.mounting.estimate_mounting")
        assert want.pop("mounting_source").endswith("nav.mounting.estimate_mounting")
        assert got == want, f"{d['name']}: the mounting/bias estimate changed since training: {got} != {want}"
    cfg = pipeline.DEFAULT_TRAIN
    assert cfg.to_dict() == card["training"]["config"], "the training recipe changed since the committed model"
    spans = {d["name"]: pipeline.span_from_card(d["span_s"]) for d in card["training"]["drives"] if d.get("span_s")}
    res = train(pipeline.segments(cds, names, spans, length=cfg.arch.window), None, cfg, log=lambda *a: None)
    assert abs(res.best_val_rmse - card["validation"]["rmse_mps"]) <= tol
    assert np.isfinite(res.best_val_rmse)


def test_training_uses_the_architectures_window(car2_clean, tmp_path):
    """A window other than the shipped one: the windows the trainer gathers are the net's length,
    end at their label's sample, the validation guard grows with them, and the exported model's
    card and ONNX input carry that window, which the daemon loads only when configured for it."""
    from odonetlab.training.train import _Pool, block_split

    from odonetd.speed.cleaning import WINDOW_SAMPLES
    from odonetd.speed.config import ModelConfig, SpeedConfig
    from odonetlab.speed.dataset import windows_at
    from odonetd.speed.model import ModelError, OdoNetModel
    from odonetd.speed.pseudo_odometer import PseudoOdometer

    L = WINDOW_SAMPLES + 50  # not the default: a card written from the default would fail below
    seg = [Segment(car2_clean, car2_clean.window_ends(length=L, stride=7))]
    assert seg[0].ends.min() >= L - 1
    pool = _Pool(seg, L)
    x, y = pool.batch(np.arange(3))
    e = seg[0].ends[:3]
    assert x.shape == (3, L, 6)
    assert torch.equal(x[:, -1, :], torch.from_numpy(car2_clean.x[e].astype(np.float32)))  # ends at the label
    assert torch.equal(x[:, 0, :], torch.from_numpy(car2_clean.x[e - L + 1].astype(np.float32)))
    tr_short, _ = block_split(car2_clean, seg[0].ends, 10.0, 5, window=50)
    tr_long, _ = block_split(car2_clean, seg[0].ends, 10.0, 5, window=L)
    assert tr_long.size < tr_short.size  # a longer window drops more training windows around each validation block
    cfg = dataclasses.replace(TrainConfig(), epochs=1, arch=ArchSpec(conv_channels=(8, 8, 8, 8), fc_units=(16, 8), window=L))
    res = train(seg, None, cfg, log=lambda *a: None)
    with torch.no_grad():
        out = res.model(torch.zeros(2, L, 6))
    assert out.shape == (2, 1) and torch.isfinite(out).all()
    with pytest.raises(ValueError, match=f"gnssimu_drive0708a.*before the {L}-sample window"):
        _Pool([Segment(car2_clean, car2_clean.window_ends(length=50, stride=7))], L)  # segments of 1 s windows
    card = pipeline.write_model(res, {car2_clean.name: car2_clean}, tmp_path, "test")
    assert card["window"] == L and card["input_shape"] == ["N", L, 6] and card["architecture"]["window"] == L
    m = OdoNetModel.load(tmp_path / "odonet.onnx", tmp_path / "odonet.json", ModelConfig(window=L))
    w = windows_at(car2_clean.x, e, L).astype(np.float32)
    assert np.allclose(m.predict_batch(w), pipeline.torch_predictor(res.model)(w), atol=1e-4)  # ONNX of that window = torch
    with pytest.raises(ModelError, match="window"):
        OdoNetModel.load(tmp_path / "odonet.onnx", tmp_path / "odonet.json", ModelConfig())  # the daemon's default window
    # the daemon's per-sample path with that window: the ring fills after L samples, then the batch path's speeds
    scfg = SpeedConfig(model=ModelConfig(window=L))
    po = PseudoOdometer(m, scfg)
    lo, hi = 1000, 1300
    outs = [po.push(float(car2_clean.t_s[i]), car2_clean.x[i, :3], car2_clean.x[i, 3:]) for i in range(lo, hi)]
    ran = [k for k, o in enumerate(outs) if o is not None]  # the network on every network_stride-th full window
    assert ran == list(range(L - 1, hi - lo, scfg.network_stride))
    ends = lo + np.array(ran)
    assert np.allclose([outs[k].speed_raw_mps for k in ran], m.predict_batch(windows_at(car2_clean.x, ends, L)), atol=1e-4)


def test_window_study_test_names():
    """tools/odonet_window_study.py: a test drive left out whole, or only its tail (a car with one drive)."""
    from odonetlab.studies import window_study as study

    assert study._parse_test("wid_trial02") == ("wid_trial02", None)
    assert study._parse_test("gnssimu_drive0708a:tail=90") == ("gnssimu_drive0708a", 90.0)
    assert study._parse_test("gnssimu_drive0708a:tail=12.5") == ("gnssimu_drive0708a", 12.5)
    for bad in ("x:tail=", "x:tail=-3", "x:head=90", "x:tail=9o"):
        with pytest.raises(SystemExit, match="expected NAME or NAME:tail=SECONDS"):
            study._parse_test(bad)
    with pytest.raises(ValueError, match=r"window 15: at least 16 samples for pools \[2, 2, 2, 2\]"):
        ArchSpec(window=15)  # what the study and the trainer refuse before cleaning any drive



def test_weight_average_is_the_polyak_recursion(car2_clean):
    """``ema_decay``: the average follows ``a <- d_k a + (1 - d_k) w`` with the ramped decay
    ``d_k = min(d, (1 + k) / (10 + k))``, integer buffers are copied, the live weights train as
    without averaging, and the model that comes back is the average that validated best."""
    from odonetlab.training.net import OdoNet
    from odonetlab.training.train import SPEED_SCALE, _Pool, _WeightAverage, block_split, predict_pool

    small = ArchSpec(conv_channels=(8, 8, 8, 8), fc_units=(16, 8))
    net = OdoNet(small)
    avg = _WeightAverage(net, 0.9)
    a = {n: v.clone() for n, v in net.state_dict().items()}
    for k in range(1, 100):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.01 * k)
            net.features[1].num_batches_tracked.add_(7)
        avg.update(net)
        d = min(0.9, (1 + k) / (10 + k))
        w = net.state_dict()
        for n, v in avg.state.items():
            if v.dtype.is_floating_point:
                assert torch.allclose(v, d * a[n] + (1 - d) * w[n], atol=1e-5), (k, n)
            else:
                assert torch.equal(v, w[n]), n
        a = {n: v.clone() for n, v in avg.state.items()}
    assert d == 0.9  # the ramp reached the decay
    with pytest.raises(ValueError, match="ema_decay 1.0"):
        _WeightAverage(net, 1.0)

    seg = [Segment(car2_clean, car2_clean.window_ends(stride=3))]
    cfg = dataclasses.replace(TrainConfig(), epochs=3, arch=small)
    plain = train(seg, None, cfg, log=lambda *x: None)
    averaged = train(seg, None, dataclasses.replace(cfg, ema_decay=0.99), log=lambda *x: None)
    assert [h["train_rmse"] for h in averaged.history] == [h["train_rmse"] for h in plain.history]
    assert [h["val_rmse"] for h in averaged.history] != [h["val_rmse"] for h in plain.history]
    # the validation split train() draws from the seed, rebuilt here to score the returned model
    offset = int(np.random.default_rng(cfg.seed).integers(cfg.val_every))
    _, va = block_split(car2_clean, seg[0].ends, cfg.val_block_s, cfg.val_every, offset=offset)
    vpool = _Pool([Segment(car2_clean, va)], small.window)
    rmse = float(np.sqrt(np.mean((predict_pool(averaged.model, vpool) - vpool.y.numpy() * SPEED_SCALE) ** 2)))
    assert abs(rmse - averaged.best_val_rmse) < 1e-4
    assert averaged.best_val_rmse == min(h["val_rmse"] for h in averaged.history)


def test_trainer_augmentation_overrides(capsys):
    """tools/odonet_train.py --aug FIELD=VALUE: an ablation of one augmentation, the rest as shipped;
    a field that does not exist or a value of the wrong type is refused with the field named."""
    from odonetlab.training import train_cli as odonet_train
    from odonetlab.training.train import AugSpec

    got = odonet_train._aug_overrides(["vib_gain=0", "roll_any_fraction=0.5", "enabled=true"])
    assert got == dataclasses.replace(AugSpec(), vib_gain=0.0, roll_any_fraction=0.5)
    assert odonet_train._aug_overrides([]) == AugSpec()
    for bad, says in (("vib=0", "FIELD one of roll_deg"), ("vib_gain", "expected FIELD=VALUE"),
                      ("vib_gain=lots", "vib_gain takes a number"), ("enabled=1", "enabled is true or false")):
        with pytest.raises(ValueError, match=says):
            odonet_train._aug_overrides([bad])
    for argv, says in ((["--aug", "vib=0"], "--aug: 'vib=0'"), (["--dropout", "1.0"], "dropout 1.0: must lie in"),
                       (["--ema", "1.0"], "ema_decay 1.0: must lie in")):
        with pytest.raises(SystemExit):  # refused before any drive is cleaned (the folder does not exist)
            odonet_train.main([*argv, "--out", "/nonexistent", "--drives", "/nonexistent"])
        assert says in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"dropout 1.0: must lie in \[0, 1\)"):
        ArchSpec(dropout=1.0)
