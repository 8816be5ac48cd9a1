"""A stand-in for OdoNet when ``models/odonet.onnx`` is not in the checkout.

A real ONNX graph, run by onnxruntime through the daemon's real model loader (card, sha256 and
contract checks): speed_scaled = relu(mean over the window of |f_x| + |omega_z|) / 10. It is no
speedometer, so configs that use it give the pseudo-odometer little weight
(``speed.pseudo_odo_sd_mps: 3.0``); the fault tests judge flags, counters and recovery, not
speed accuracy.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path


def standin_model(folder: str | Path, stem: str = "standin", name: str = "reliability-standin") -> tuple[Path, Path]:
    """Write ``<stem>.onnx`` and ``<stem>.json`` (card ``name``) into ``folder`` (mode 0644); returns
    both paths. Also the ``tiny_model`` of tests/daemon."""
    import onnx
    from onnx import TensorProto, helper

    from odonetd.speed.config import ModelConfig

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    onnx_path, card_path = folder / f"{stem}.onnx", folder / f"{stem}.json"
    if onnx_path.is_file() and card_path.is_file():
        return onnx_path, card_path
    mc = ModelConfig()
    sel = helper.make_tensor("sel", TensorProto.FLOAT, [6, 1], [0, 0, 1, 1, 0, 0])
    scale = helper.make_tensor("scale", TensorProto.FLOAT, [1], [0.1])
    nodes = [
        helper.make_node("Abs", [mc.input_name], ["a"]),
        helper.make_node("ReduceMean", ["a"], ["m"], axes=[1], keepdims=0),
        helper.make_node("MatMul", ["m", "sel"], ["s"]),
        helper.make_node("Mul", ["s", "scale"], ["y0"]),
        helper.make_node("Relu", ["y0"], [mc.output_name]),
    ]
    graph = helper.make_graph(
        nodes, stem,
        [helper.make_tensor_value_info(mc.input_name, TensorProto.FLOAT, ["N", mc.window, len(mc.channels)])],
        [helper.make_tensor_value_info(mc.output_name, TensorProto.FLOAT, ["N", 1])],
        initializer=[sel, scale],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    tmp = onnx_path.with_suffix(".tmp")
    onnx.save(model, str(tmp))
    tmp.replace(onnx_path)
    card = {
        "format": "odonet-card/1", "name": name,
        "sample_rate_hz": mc.sample_rate_hz, "window": mc.window, "channels": list(mc.channels),
        "units": list(mc.units), "frame": mc.frame, "input_layout": mc.input_layout,
        "input_name": mc.input_name, "output_name": mc.output_name, "speed_scale": mc.speed_scale,
        "input_shape": ["N", mc.window, len(mc.channels)],
        "onnx_sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
    }
    card_path.write_text(json.dumps(card))
    for p in (onnx_path, card_path):
        p.chmod(0o644)
    return onnx_path, card_path
