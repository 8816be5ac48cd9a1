"""A regular (non-editable) ``pip install .`` ships the model: ``odonetd demo`` runs from any folder.

The installed package, not the source tree, is what runs: the copy of the source is removed
before the demo, and the model ``odonetd --version`` names lies inside the virtualenv.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

from install_helpers import REPO, copy_source_tree, seed_venv, site_packages, user_env


def test_non_editable_install_runs_the_demo_and_names_its_model_from_another_folder(tmp_path):
    src = copy_source_tree(tmp_path / "src")
    venv = seed_venv(tmp_path / "venv")
    env = user_env(tmp_path)
    r = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", "."], cwd=src, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    shutil.rmtree(src)  # nothing may come from the source tree now
    installed = site_packages(venv) / "odonetd"
    assert not list(site_packages(venv).glob("__editable__*"))
    assert (installed / "models" / "odonet.onnx").is_file() and (installed / "models" / "odonet.json").is_file()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    v = subprocess.run([str(venv / "bin" / "odonetd"), "--version"], cwd=elsewhere, env=env, capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    card = json.loads((REPO / "models" / "odonet.json").read_text())
    want_sha = hashlib.sha256((REPO / "models" / "odonet.onnx").read_bytes()).hexdigest()
    assert card["onnx_sha256"] == want_sha
    import odonetd

    assert v.stdout.splitlines() == [f"odonetd {odonetd.__version__}",
                                     f"model {installed / 'models' / 'odonet.onnx'} sha256 {want_sha}"], v.stdout

    d = subprocess.run([str(venv / "bin" / "odonetd"), "demo", "--every", "30"], cwd=elsewhere, env=env,
                       capture_output=True, text=True, timeout=300)
    assert d.returncode == 0, d.stdout + d.stderr
    assert "ModelError" not in d.stderr and "not found" not in d.stderr, d.stderr
    assert "frames received on the bus" in d.stdout and "0 failed their CRC" in d.stdout, d.stdout
    assert list(elsewhere.iterdir()) == []  # the demo writes only into its cache folder
