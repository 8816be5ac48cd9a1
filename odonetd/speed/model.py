"""The OdoNet network at run time: onnxruntime, one thread, checked against its model card.

:meth:`OdoNetModel.load` refuses, with a :class:`ModelError` naming the file, the field, the
expected and the found value: a missing file, a card that is not JSON or lacks a field, a card
whose contract (rate, window, channels and their order, units, frame, layout, scale, input and
output names) differs from the configuration, an ONNX file whose sha256 is not the card's, and an
ONNX graph whose input/output do not match the card.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from odonetd.speed.config import ModelConfig

CARD_FORMAT = "odonet-card/1"

# card key -> ModelConfig attribute (the contract the daemon and the model must share)
CONTRACT_FIELDS: tuple[tuple[str, str], ...] = (
    ("sample_rate_hz", "sample_rate_hz"),
    ("window", "window"),
    ("channels", "channels"),
    ("units", "units"),
    ("frame", "frame"),
    ("input_layout", "input_layout"),
    ("input_name", "input_name"),
    ("output_name", "output_name"),
    ("speed_scale", "speed_scale"),
)


class ModelError(RuntimeError):
    """The model or its card cannot be used; the message names the file, field and values."""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _same(expected: Any, found: Any) -> bool:
    if isinstance(expected, float) or isinstance(found, float):
        try:
            return abs(float(expected) - float(found)) <= 1e-9 * max(1.0, abs(float(expected)))
        except (TypeError, ValueError):
            return False
    if isinstance(expected, (tuple, list)):
        return isinstance(found, (tuple, list)) and list(expected) == list(found)
    return expected == found


def read_card(card_path: Path) -> dict[str, Any]:
    card_path = Path(card_path)
    if not card_path.is_file():
        raise ModelError(f"{card_path}: model card not found")
    try:
        card = json.loads(card_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{card_path}: model card is not readable JSON ({exc})") from None
    if not isinstance(card, dict):
        raise ModelError(f"{card_path}: model card is not a JSON object")
    if card.get("format") != CARD_FORMAT:
        raise ModelError(f"{card_path}: field 'format' expected {CARD_FORMAT!r}, found {card.get('format')!r}")
    return card


def check_card(card: dict[str, Any], expected: ModelConfig, card_path: Path) -> None:
    """Refuse a card whose contract differs from ``expected``."""
    for key, attr in CONTRACT_FIELDS:
        if key not in card:
            raise ModelError(f"{card_path}: field '{key}' missing (expected {getattr(expected, attr)!r})")
        want, got = getattr(expected, attr), card[key]
        if not _same(want, got):
            raise ModelError(f"{card_path}: field '{key}' does not match the configuration: expected {want!r}, found {got!r}")
    shape = card.get("input_shape")
    want_shape = ["N", expected.window, len(expected.channels)] if expected.input_layout == "NTC" else ["N", len(expected.channels), expected.window]
    if shape != want_shape:
        raise ModelError(f"{card_path}: field 'input_shape' expected {want_shape!r}, found {shape!r}")


@dataclass(frozen=True)
class ModelInfo:
    onnx_path: Path
    card_path: Path
    sha256: str
    card: dict[str, Any]


class OdoNetModel:
    """A loaded, verified network: :meth:`predict` turns one window into a forward speed (m/s)."""

    def __init__(self, session: Any, info: ModelInfo, config: ModelConfig) -> None:
        self._session = session
        self.info = info
        self.config = config
        self._input = config.input_name
        self._outputs = [config.output_name]
        self._scale = float(config.speed_scale)
        self._nct = config.input_layout == "NCT"

    @classmethod
    def load(cls, onnx_path: Path | str, card_path: Path | str, expected: ModelConfig) -> "OdoNetModel":
        import onnxruntime as ort

        onnx_path, card_path = Path(onnx_path), Path(card_path)
        if not onnx_path.is_file():
            raise ModelError(f"{onnx_path}: model file not found")
        card = read_card(card_path)
        check_card(card, expected, card_path)
        found = sha256_file(onnx_path)
        want = card.get("onnx_sha256")
        if found != want:
            raise ModelError(
                f"{onnx_path}: sha256 {found} does not match field 'onnx_sha256' of {card_path} ({want}): "
                "the model file is not the one the card describes"
            )
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = expected.intra_op_threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            session = ort.InferenceSession(str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"{onnx_path}: onnxruntime cannot load it ({exc})") from None
        inputs = session.get_inputs()
        outputs = session.get_outputs()
        if len(inputs) != 1 or inputs[0].name != expected.input_name:
            raise ModelError(
                f"{onnx_path}: graph input expected one named {expected.input_name!r}, found {[i.name for i in inputs]!r}"
            )
        dims = list(inputs[0].shape[1:])
        want_dims = (
            [expected.window, len(expected.channels)] if expected.input_layout == "NTC" else [len(expected.channels), expected.window]
        )
        if dims != want_dims:
            raise ModelError(f"{onnx_path}: graph input '{inputs[0].name}' shape expected [N, {want_dims}], found {inputs[0].shape!r}")
        if expected.output_name not in [o.name for o in outputs]:
            raise ModelError(
                f"{onnx_path}: graph output expected {expected.output_name!r}, found {[o.name for o in outputs]!r}"
            )
        return cls(session, ModelInfo(onnx_path, card_path, found, card), expected)

    @classmethod
    def from_config(cls, config: ModelConfig) -> "OdoNetModel":
        return cls.load(config.onnx_path, config.card_path, config)

    def predict(self, window: np.ndarray) -> float:
        """Forward speed (m/s, >= 0) for one window: float32 (1, T, C) (or (1, C, T) for NCT)."""
        out = self._session.run(self._outputs, {self._input: window})[0]
        return max(float(out.reshape(-1)[0]), 0.0) * self._scale

    def predict_batch(self, windows: np.ndarray, batch: int = 4096) -> np.ndarray:
        """Speeds (m/s) of many windows (N, T, C) at once (evaluation, fine-tuning)."""
        windows = np.ascontiguousarray(windows, dtype=np.float32)
        if self._nct and windows.ndim == 3 and windows.shape[1] != len(self.config.channels):
            windows = np.ascontiguousarray(windows.transpose(0, 2, 1))
        out = np.empty(windows.shape[0], dtype=np.float64)
        for i in range(0, windows.shape[0], batch):
            y = self._session.run(self._outputs, {self._input: windows[i : i + batch]})[0]
            out[i : i + batch] = np.maximum(y.reshape(-1), 0.0) * self._scale
        return out
