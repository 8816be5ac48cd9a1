"""Fixtures of the reliability tests: the fault harnesses of :mod:`odonetlab.faults` (also used by
``tools/soak.py`` and ``tools/reliability_report.py``). Test modules import from
``odonetlab.faults``, never from this file.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def standin(tmp_path_factory):
    """(onnx, card) of the stand-in model (a real ONNX graph; not a speedometer)."""
    pytest.importorskip("onnx", reason="onnx builds the stand-in model (pip install -e '.[train]')")
    from odonetlab.faults.model import standin_model

    return standin_model(tmp_path_factory.mktemp("standin"))


@pytest.fixture(scope="session")
def base_drive(tmp_path_factory):
    """(Drive, SimResult, records) of the fault scenario without any fault."""
    from odonetlab.faults import inputs as fi

    drive, res = fi.simulate_drive(tmp_path_factory.mktemp("base_drive"))
    return drive, res, fi.records_of(drive)
