"""Fixtures of the daemon tests: a small ONNX stand-in for OdoNet, configs, recordings.

The stand-in model is a real ONNX graph run by onnxruntime through the real model loader
(card, sha256, contract checks); it is not OdoNet (its speed is a smooth function of the
window), so tests that judge speed accuracy use the shipped model and skip without it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from odonetd.config import Config, config_from_mapping
from odonetd.params import to_mapping

REPO = Path(__file__).resolve().parents[2]
SHIPPED_ONNX = REPO / "models" / "odonet.onnx"
SHIPPED_CARD = REPO / "models" / "odonet.json"


def make_tiny_model(folder: Path) -> tuple[Path, Path]:
    """speed_scaled = relu(mean over the window of |f_x| + |omega_z|) / 10: an ONNX graph."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    from odonetd.speed.config import ModelConfig

    mc = ModelConfig()
    sel = helper.make_tensor("sel", TensorProto.FLOAT, [6, 1], [0, 0, 1, 1, 0, 0])
    scale = helper.make_tensor("scale", TensorProto.FLOAT, [1], [0.1])
    nodes = [
        helper.make_node("Abs", [mc.input_name], ["a"]),
        helper.make_node("ReduceMean", ["a"], ["m"], axes=[1], keepdims=0),  # (N, 6)
        helper.make_node("MatMul", ["m", "sel"], ["s"]),  # (N, 1)
        helper.make_node("Mul", ["s", "scale"], ["y0"]),
        helper.make_node("Relu", ["y0"], [mc.output_name]),
    ]
    graph = helper.make_graph(
        nodes, "tiny",
        [helper.make_tensor_value_info(mc.input_name, TensorProto.FLOAT, ["N", mc.window, len(mc.channels)])],
        [helper.make_tensor_value_info(mc.output_name, TensorProto.FLOAT, ["N", 1])],
        initializer=[sel, scale],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    folder.mkdir(parents=True, exist_ok=True)
    onnx_path = folder / "tiny.onnx"
    onnx.save(model, str(onnx_path))
    card = {
        "format": "odonet-card/1",
        "name": "tiny-test-model",
        "sample_rate_hz": mc.sample_rate_hz, "window": mc.window, "channels": list(mc.channels),
        "units": list(mc.units), "frame": mc.frame, "input_layout": mc.input_layout,
        "input_name": mc.input_name, "output_name": mc.output_name, "speed_scale": mc.speed_scale,
        "input_shape": ["N", mc.window, len(mc.channels)],
        "onnx_sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
    }
    card_path = folder / "tiny.json"
    card_path.write_text(json.dumps(card))
    return onnx_path, card_path


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> tuple[Path, Path]:
    return make_tiny_model(tmp_path_factory.mktemp("model"))


def with_model(cfg_map: dict, onnx_path: Path, card_path: Path) -> dict:
    cfg_map = dict(cfg_map)
    speed = dict(cfg_map.get("speed", {}))
    speed["model"] = {**speed.get("model", {}), "onnx_path": str(onnx_path), "card_path": str(card_path)}
    cfg_map["speed"] = speed
    return cfg_map


@pytest.fixture()
def tiny_config(tiny_model) -> Config:
    return config_from_mapping(with_model({}, *tiny_model))


@pytest.fixture(scope="session")
def shipped_model() -> tuple[Path, Path]:
    if not (SHIPPED_ONNX.is_file() and SHIPPED_CARD.is_file()):
        pytest.skip(f"the trained model {SHIPPED_ONNX} is not in this checkout")
    return SHIPPED_ONNX, SHIPPED_CARD


@pytest.fixture(scope="session")
def sim_drive(tmp_path_factory):
    """The demo's simulated drive (drive folder, recording) generated into a temporary folder."""
    from odonetd.io.demo import ensure_demo_drive

    return ensure_demo_drive(tmp_path_factory.mktemp("demo"))


__all__ = ["make_tiny_model", "with_model", "to_mapping", "np"]
