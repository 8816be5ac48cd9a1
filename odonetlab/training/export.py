"""Export a trained OdoNet to one self-contained ONNX file, check it, and write its model card."""

from __future__ import annotations

import datetime as _dt
import io
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from odonetd.speed.cleaning import CHANNELS, FRAME, SAMPLE_RATE_HZ, UNITS
from odonetd.speed.config import ModelConfig
from odonetd.speed.model import CARD_FORMAT, sha256_file

from .net import ArchSpec, OdoNet, param_count

OPSET = 17


def export_onnx(model: OdoNet, path: Path, cfg: ModelConfig = ModelConfig()) -> None:
    """Single-file ONNX (``dynamo=False``), dynamic batch, input ``(N, window, 6)``."""
    model = model.eval()
    dummy = torch.zeros(1, model.spec.window, len(cfg.channels))
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # dynamo=False is the legacy exporter, on purpose
        _export(model, dummy, tmp, cfg)
    os.replace(tmp, path)


def _export(model, dummy, tmp, cfg) -> None:
    torch.onnx.export(
        model,
        (dummy,),
        str(tmp),
        input_names=[cfg.input_name],
        output_names=[cfg.output_name],
        dynamic_axes={cfg.input_name: {0: "N"}, cfg.output_name: {0: "N"}},
        opset_version=OPSET,
        do_constant_folding=True,
        dynamo=False,
    )


def save_state(model: OdoNet, path: Path) -> None:
    """The torch weights (for fine-tuning) with the architecture, written atomically."""
    buf = io.BytesIO()
    torch.save({"arch": model.spec.to_dict(), "state_dict": model.state_dict()}, buf)
    tmp = Path(str(path) + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def load_state(path: Path) -> OdoNet:
    d = torch.load(str(path), map_location="cpu", weights_only=True)
    m = OdoNet(ArchSpec.from_dict(d["arch"]))
    m.load_state_dict(d["state_dict"])
    return m.eval()


def onnx_session(path: Path):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def check_against_torch(model: OdoNet, onnx_path: Path, windows: np.ndarray) -> float:
    """Max |onnxruntime - torch| of the scaled output over ``windows`` (N, window, 6)."""
    sess = onnx_session(onnx_path)
    x = np.ascontiguousarray(windows, dtype=np.float32)
    y_ort = sess.run(None, {sess.get_inputs()[0].name: x})[0].reshape(-1)
    with torch.no_grad():
        y_t = model.eval()(torch.from_numpy(x)).numpy().reshape(-1)
    return float(np.max(np.abs(y_ort - y_t)))


def measure_cost(onnx_path: Path, n: int = 3000, window: np.ndarray | None = None) -> dict:
    """Per-window inference time with onnxruntime, one thread, one (1, window, 6) window per call."""
    sess = onnx_session(onnx_path)
    inp = sess.get_inputs()[0]
    shape = (1, *inp.shape[1:])  # the graph's own (window, channels)
    x = np.ascontiguousarray(window if window is not None else np.random.default_rng(0).normal(size=shape), dtype=np.float32)
    for _ in range(200):
        sess.run(None, {inp.name: x})
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        sess.run(None, {inp.name: x})
        ts[i] = time.perf_counter() - t0
    return {
        "median_us": round(float(np.median(ts)) * 1e6, 1),
        "p99_us": round(float(np.percentile(ts, 99)) * 1e6, 1),
        "runtime": f"onnxruntime {__import__('onnxruntime').__version__}, 1 thread, sequential",
        "machine": f"{platform.machine()} {os.cpu_count()} cores (shared)",
    }


def macs(spec: ArchSpec) -> int:
    """Multiply-accumulates of one window."""
    t, c_in, total = spec.window, spec.channels, 0
    for c_out, k, p in zip(spec.conv_channels, spec.kernels, spec.pools):
        total += t * c_out * c_in * k
        t //= p
        c_in = c_out
    n_in = c_in * t
    for u in spec.fc_units:
        total += n_in * u
        n_in = u
    return total + n_in


def base_card(model: OdoNet, onnx_path: Path, state_path: Path, cfg: ModelConfig = ModelConfig()) -> dict:
    """The contract part of the card (what :meth:`OdoNetModel.load` checks) plus the files."""
    return {
        "format": CARD_FORMAT,
        "name": "odonet",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "sample_rate_hz": float(SAMPLE_RATE_HZ),
        "window": model.spec.window,  # the model's own; the daemon refuses it unless speed.model.window agrees
        "channels": list(CHANNELS),
        "units": list(UNITS),
        "frame": FRAME,
        "input_layout": "NTC",
        "input_shape": ["N", model.spec.window, len(CHANNELS)],
        "input_name": cfg.input_name,
        "output_name": cfg.output_name,
        "output": "speed_scaled (N, 1) = forward speed / speed_scale, ReLU (>= 0)",
        "speed_scale": float(cfg.speed_scale),
        "label_time": "window_end: the speed at the time of the window's last sample",
        "cleaning": "odonetd.speed.cleaning: resample (Blackman-windowed sinc, 20 Hz cut-off, zero phase) to 50 Hz; "
        "compensate (bias subtraction, full estimated C_bv)",
        "onnx_file": Path(onnx_path).name,
        "onnx_sha256": sha256_file(onnx_path),
        "onnx_opset": OPSET,
        "torch_state": {"file": Path(state_path).name, "sha256": sha256_file(state_path)},
        "architecture": model.spec.to_dict(),
        "param_count": param_count(model),
        "macs_per_window": macs(model.spec),
    }


def write_card(card: dict, path: Path) -> None:
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(card, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)
