"""Fixtures of the reliability tests (issue 8): the fault harnesses of ``tools/faults``.

The harnesses live in ``tools/faults/`` (also used by ``tools/soak.py`` and
``tools/reliability_report.py``); this puts ``tools/`` on ``sys.path`` so that ``import faults``
works here. Test modules import from ``faults``, never from this file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"
if str(TOOLS) not in sys.path:
    sys.path.insert(0, str(TOOLS))


@pytest.fixture(scope="session")
def standin(tmp_path_factory):
    """(onnx, card) of the stand-in model (a real ONNX graph; not a speedometer)."""
    pytest.importorskip("onnx", reason="onnx builds the stand-in model (pip install -e '.[train]')")
    from faults.model import standin_model

    return standin_model(tmp_path_factory.mktemp("standin"))


@pytest.fixture(scope="session")
def base_drive(tmp_path_factory):
    """(Drive, SimResult, records) of the fault scenario without any fault."""
    from faults import inputs as fi

    drive, res = fi.simulate_drive(tmp_path_factory.mktemp("base_drive"))
    return drive, res, fi.records_of(drive)
