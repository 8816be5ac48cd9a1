"""Fixtures of the daemon tests: a small ONNX stand-in for OdoNet, configs, recordings.

The stand-in model is a real ONNX graph run by onnxruntime through the real model loader
(card, sha256, contract checks); it is not OdoNet (its speed is a smooth function of the
window), so tests that judge speed accuracy use the shipped model and skip without it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daemon_helpers import with_model

from odonetd.config import Config, config_from_mapping
from odonetd.params import to_mapping

REPO = Path(__file__).resolve().parents[2]
SHIPPED_ONNX = REPO / "models" / "odonet.onnx"
SHIPPED_CARD = REPO / "models" / "odonet.json"


def make_tiny_model(folder: Path) -> tuple[Path, Path]:
    """speed_scaled = relu(mean over the window of |f_x| + |omega_z|) / 10: an ONNX graph with its
    card (the reliability tests' stand-in, :func:`odonetlab.faults.model.standin_model`)."""
    pytest.importorskip("onnx")
    from odonetlab.faults.model import standin_model

    return standin_model(folder, stem="tiny", name="tiny-test-model")


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> tuple[Path, Path]:
    return make_tiny_model(tmp_path_factory.mktemp("model"))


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
