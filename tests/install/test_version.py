"""``odonetd --version``: the version and the sha256 of the model the default configuration loads."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

import odonetd
from odonetd.about import model_identity, version_text
from odonetd.cli import main

REPO = Path(__file__).resolve().parents[2]


def test_version_prints_the_version_and_the_shipped_models_sha256(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    lines = capsys.readouterr().out.splitlines()
    sha = hashlib.sha256((REPO / "models" / "odonet.onnx").read_bytes()).hexdigest()
    assert sha == json.loads((REPO / "models" / "odonet.json").read_text())["onnx_sha256"]
    assert lines == [f"odonetd {odonetd.__version__}", f"model {REPO / 'models' / 'odonet.onnx'} sha256 {sha}"]


def test_the_version_is_written_once_and_is_the_packages():
    from importlib.metadata import version

    assert version("odonetd") == odonetd.__version__
    assert 'dynamic = ["version"]' in (REPO / "pyproject.toml").read_text()


def test_a_model_beside_the_config_wins_and_a_missing_one_is_named(tmp_path):
    (tmp_path / "models").mkdir()
    shutil.copy(REPO / "models" / "odonet.onnx", tmp_path / "models" / "odonet.onnx")
    with open(tmp_path / "models" / "odonet.onnx", "ab") as fh:
        fh.write(b"\0")  # another file: another digest
    m = model_identity(config_dir=tmp_path)
    assert m.path == tmp_path / "models" / "odonet.onnx"
    assert m.sha256 == hashlib.sha256(m.path.read_bytes()).hexdigest()
    gone = model_identity(tmp_path / "nowhere" / "odonet.onnx")
    assert gone.sha256 is None
    assert version_text(gone).splitlines()[1] == f"model {tmp_path / 'nowhere' / 'odonet.onnx'} not found"
