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
    """Tools and tests import odonetlab as an installed package. What still puts a folder on
    sys.path: the benchmarks (their own checkout first, to compare an old tree with a new one), the
    vcan frame checks shared by the host and the QEMU guest, and the sandbox guest script (run by
    path by the guest's system Python, beside its sibling)."""
    allowed = ("tools/bench", "tools/vcan_emit.py", "tests/vcan/", "tests/test_vcan_in_qemu.py",
               "odonetlab/faults/vm_sandbox_guest.py", "tests/test_layout.py")  # fmt: skip
    offenders = []
    for root in ("tools", "tests", "odonetlab"):
        for path in (REPO / root).rglob("*.py"):
            rel = str(path.relative_to(REPO))
            if "sys.path.insert" in path.read_text() and not rel.startswith(allowed):
                offenders.append(rel)
    assert offenders == []


def _literal_state_indices(source: str) -> list[tuple[int, str]]:
    """Subscripts with an integer constant of 7 or more (an attitude, bias, odometer or mounting
    state: the lower ones are also the components of 3- and 6-vectors, which this cannot tell apart)."""
    import ast

    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Subscript):
            continue
        negative = {id(u.operand) for u in ast.walk(node.slice) if isinstance(u, ast.UnaryOp)}  # x[-10:]: from the end
        for sub in ast.walk(node.slice):
            if id(sub) not in negative and isinstance(sub, ast.Constant) and isinstance(sub.value, int) and not isinstance(sub.value, bool) and sub.value >= 7:
                found.append((node.lineno, ast.unparse(node)))
                break
    return found


def test_no_literal_state_index_outside_the_filter():
    """The navigation code names the error states by ekf's slices (ekf.MOUNT, ekf.CALIB, ...), never by number."""
    offenders = []
    for path in sorted((REPO / "odonetd" / "nav").rglob("*.py")):
        if path.name == "ekf.py":
            continue
        offenders += [f"{path.relative_to(REPO)}:{line}: {text}" for line, text in _literal_state_indices(path.read_text())]
    assert offenders == []


def test_the_literal_index_check_finds_one():
    assert [t for _, t in _literal_state_indices("H[0:2, 17:19] = 0.0\nsd[3:6]\nw[2]\nx[-10:]")] == ["H[0:2, 17:19]"]
