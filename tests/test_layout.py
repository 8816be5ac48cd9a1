"""The product and the laboratory apart: the daemon's modules import nothing of odonetlab, torch
or matplotlib, and no tool or test edits sys.path to reach the lab."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

DAEMON_ENTRY_POINTS = ("odonetd.cli", "odonetd.daemon", "odonetd.core", "odonetd.io.demo", "odonetd.io.drive_stream")


def test_the_daemon_imports_none_of_the_laboratory():
    code = (
        f"import importlib, sys\n"
        f"for m in {DAEMON_ENTRY_POINTS!r}: importlib.import_module(m)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('odonetlab', 'torch', 'matplotlib', 'scipy'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/", timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"the daemon imports {out.stdout.strip()}"


def test_the_product_package_does_not_import_the_laboratory():
    for path in (REPO / "odonetd").rglob("*.py"):
        for line in path.read_text().splitlines():
            s = line.strip()
            assert not (s.startswith(("import odonetlab", "from odonetlab"))), f"{path.relative_to(REPO)}: {s}"


def test_the_lab_is_reached_as_a_package_without_sys_path_edits():
    """Tools and tests import odonetlab as an installed package; what still puts a folder on sys.path
    does so for the fault harness (tools/faults), the benchmarks and the vcan guest only."""
    allowed = ("tools/faults/", "tools/bench", "tools/vcan", "tools/soak.py", "tools/reliability_report.py",
               "tests/vcan/", "tests/test_vcan_in_qemu.py", "tests/reliability/", "tests/daemon/conftest.py",
               "tests/daemon/daemon_helpers.py", "tests/test_layout.py")  # fmt: skip
    offenders = []
    for root in ("tools", "tests", "odonetlab"):
        for path in (REPO / root).rglob("*.py"):
            rel = str(path.relative_to(REPO))
            if "sys.path.insert" in path.read_text() and not rel.startswith(allowed):
                offenders.append(rel)
    assert offenders == []
