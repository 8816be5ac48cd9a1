"""Loading the network against its card (refusals), inference, and the streaming pseudo-odometer."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from odonetd.speed.config import ModelConfig, SpeedConfig
from odonetlab.speed.dataset import windows_at
from odonetd.speed.model import ModelError, OdoNetModel
from odonetd.speed.postfilter import filter_series, make_postfilter
from odonetd.speed.pseudo_odometer import PseudoOdometer


@pytest.fixture()
def model_copy(tmp_path, committed_model) -> tuple[Path, Path]:
    onnx, card = committed_model
    shutil.copy2(onnx, tmp_path / "odonet.onnx")
    shutil.copy2(card, tmp_path / "odonet.json")
    return tmp_path / "odonet.onnx", tmp_path / "odonet.json"


def _edit_card(card: Path, **changes) -> None:
    d = json.loads(card.read_text())
    d.update(changes)
    card.write_text(json.dumps(d))


def test_committed_model_loads_and_predicts(committed_model):
    m = OdoNetModel.load(*committed_model, ModelConfig())
    rng = np.random.default_rng(0)
    w = np.zeros((4, ModelConfig().window, 6), np.float32)
    w[..., 5] = -9.8
    w += rng.normal(0, 0.05, w.shape).astype(np.float32)
    one = [m.predict(w[i : i + 1]) for i in range(4)]
    batch = m.predict_batch(w)
    assert all(v >= 0.0 for v in one)
    assert np.allclose(one, batch, atol=1e-5)
    card = m.info.card
    assert card["param_count"] > 0 and card["cost_per_window"]["median_us"] > 0
    assert card["onnx_sha256"] == m.info.sha256


def test_missing_files_are_refused(model_copy, tmp_path):
    onnx, card = model_copy
    with pytest.raises(ModelError, match=r"nope\.onnx: model file not found"):
        OdoNetModel.load(tmp_path / "nope.onnx", card, ModelConfig())
    with pytest.raises(ModelError, match=r"nope\.json: model card not found"):
        OdoNetModel.load(onnx, tmp_path / "nope.json", ModelConfig())
    card.write_text("{not json")
    with pytest.raises(ModelError, match="not readable JSON"):
        OdoNetModel.load(onnx, card, ModelConfig())


def test_hash_mismatch_is_refused(model_copy):
    onnx, card = model_copy
    data = bytearray(onnx.read_bytes())
    data[-1] ^= 0x01  # one bit of the file changed
    onnx.write_bytes(bytes(data))
    with pytest.raises(ModelError) as ei:
        OdoNetModel.load(onnx, card, ModelConfig())
    msg = str(ei.value)
    assert str(onnx) in msg and "onnx_sha256" in msg and "does not match" in msg


@pytest.mark.parametrize(
    "expected, field, want, found",
    [
        (dict(window=40), "window", "40", "50"),
        (dict(sample_rate_hz=100.0), "sample_rate_hz", "100.0", "50.0"),
        (dict(channels=("ax", "ay", "az", "gx", "gy", "gz")), "channels", "'ax'", "'gx'"),
        (dict(units=("deg/s",) * 3 + ("m/s^2",) * 3), "units", "deg/s", "rad/s"),
        (dict(speed_scale=20.0), "speed_scale", "20.0", "30.0"),
        (dict(input_layout="NCT"), "input_layout", "NCT", "NTC"),
        (dict(input_name="x"), "input_name", "'x'", "'imu_window'"),
    ],
)
def test_config_mismatch_is_refused_naming_field_and_values(model_copy, expected, field, want, found):
    onnx, card = model_copy
    with pytest.raises(ModelError) as ei:
        OdoNetModel.load(onnx, card, dataclasses.replace(ModelConfig(), **expected))
    msg = str(ei.value)
    assert str(card) in msg and f"'{field}'" in msg and want in msg and found in msg


def test_card_that_lies_about_the_graph_is_refused(model_copy):
    onnx, card = model_copy
    _edit_card(card, input_name="imu")  # the card says "imu", the graph's input is "imu_window"
    with pytest.raises(ModelError, match="graph input expected one named 'imu'"):
        OdoNetModel.load(onnx, card, dataclasses.replace(ModelConfig(), input_name="imu"))
    _edit_card(card, input_name="imu_window", input_shape=["N", 6, 50])
    with pytest.raises(ModelError, match="input_shape"):
        OdoNetModel.load(onnx, card, ModelConfig())


@pytest.mark.parametrize("stride", [1, 5])
def test_pseudo_odometer_streams_what_the_batch_path_computes(committed_model, car2_clean, stride):
    """The daemon's per-sample path equals the evaluation's batch path on a real drive: the
    network on every ``stride``-th full window, the post-filter on every sample in between."""
    cd = car2_clean
    m = OdoNetModel.load(*committed_model, ModelConfig())
    cfg = dataclasses.replace(SpeedConfig(), network_stride=stride)
    po = PseudoOdometer(m, cfg)
    lo, hi, L = 2000, 3000, cfg.model.window

    def stream(po: PseudoOdometer) -> list:
        outs = (po.push(float(cd.t_s[i]), cd.x[i, :3], cd.x[i, 3:]) for i in range(lo, hi))
        return [o for o in outs if o is not None]

    outs = stream(po)
    every = np.arange(lo + L - 1, hi)  # the samples with a full window
    ends = every[::stride]
    assert len(outs) == len(ends) and po.counters.outputs == len(outs)
    raw = m.predict_batch(windows_at(cd.x, ends))
    assert np.allclose([o.speed_raw_mps for o in outs], raw, atol=1e-4)
    flt = make_postfilter(cfg, stride=stride)
    z = dict(zip(ends.tolist(), raw.tolist()))
    filt_every = [flt.step(z.get(i), float(cd.x[i, 3])) for i in every.tolist()]
    filt = np.array(filt_every)[::stride]
    if stride == 1:
        assert np.allclose(filt, filter_series(make_postfilter(cfg), raw, cd.x[ends, 3]), atol=1e-12)
    assert np.allclose([o.speed_filtered_mps for o in outs], filt, atol=1e-4)
    assert [o.t_s for o in outs] == list(cd.t_s[ends])
    assert all(o.sigma_mps == cfg.pseudo_odo_sd_mps for o in outs)
    assert [o.zero_velocity for o in outs] == list(filt < cfg.zero_velocity_mps)


def test_pseudo_odometer_restarts_after_gap_and_skips_bad_samples(committed_model):
    m = OdoNetModel.load(*committed_model, ModelConfig())
    po = PseudoOdometer(m, SpeedConfig())
    L = SpeedConfig().model.window
    f = np.array([0.0, 0.0, -9.8])
    got = [po.push(i * 0.02, np.zeros(3), f) for i in range(L + 10)]
    assert got[L - 2] is None and got[L - 1] is not None  # the first output once the window is full
    assert po.push(10.0, np.zeros(3), f) is None  # a gap of several seconds: the window starts again
    assert po.counters.gaps == 1
    assert po.push(10.02, np.array([np.nan, 0, 0]), f) is None
    assert po.counters.bad_samples == 1
    outs = [po.push(10.04 + i * 0.02, np.zeros(3), f) for i in range(L)]
    assert outs[L - 2] is None and outs[L - 1] is not None
