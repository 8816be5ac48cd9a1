"""Fixtures of the speed tests: the committed model, a cleaned drive."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

MODELS = REPO / "models"


@pytest.fixture(scope="session")
def committed_model() -> tuple[Path, Path]:
    """models/odonet.onnx and its card (they are part of the repository: missing is a failure)."""
    onnx, card = MODELS / "odonet.onnx", MODELS / "odonet.json"
    assert onnx.is_file() and card.is_file(), f"the committed model {onnx} / {card} is missing"
    return onnx, card


@pytest.fixture(scope="session")
def car2_clean(drives_dir: Path):
    """gnssimu_drive0708a resampled, compensated and labelled (the real cleaning)."""
    from odonetlab.speed.dataset import clean_drive

    path = drives_dir / "gnssimu_drive0708a"
    if not path.is_dir():
        pytest.skip(f"{path} not found")
    return clean_drive(path)
