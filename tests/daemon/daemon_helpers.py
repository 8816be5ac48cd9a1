"""Helpers the daemon tests import (a module of its own: a name like ``conftest`` is shared with
tests/reliability, and ``from conftest import ...`` would find the other one when files of both
folders are on one pytest command line)."""

from __future__ import annotations

from pathlib import Path

from odonetlab.faults.pty_feed import FEEDER, make_pty, write_schedule  # (re-exported for the tests)

__all__ = ["FEEDER", "make_pty", "with_model", "write_schedule"]


def with_model(cfg_map: dict, onnx_path: Path, card_path: Path) -> dict:
    """A copy of the config mapping ``cfg_map`` with ``speed.model`` pointing at the given ONNX file and card."""
    cfg_map = dict(cfg_map)
    speed = dict(cfg_map.get("speed", {}))
    speed["model"] = {**speed.get("model", {}), "onnx_path": str(onnx_path), "card_path": str(card_path)}
    cfg_map["speed"] = speed
    return cfg_map
