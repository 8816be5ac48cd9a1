"""Host side of the real-SocketCAN tests: run tests/vcan on a real vcan0 and check the result.

tools/vcan_guest.py boots a Debian kernel under QEMU (TCG) with vcan0 and runs
``.venv/bin/python -m pytest -q tests/vcan`` inside it (or runs it directly on a host whose
kernel has CAN). QEMU exits 0 whatever the guest did: the tool returns the guest command's own
exit code, and this test also checks pytest's summary (tests ran and passed, none skipped).

Skipped only when QEMU is missing and cannot be installed (not root, no apt-get) on a host
without SocketCAN; ODONETD_VCAN_REQUIRE=1 turns that skip into a failure.
ODONETD_VCAN_SELFTEST_FAIL=1 (passed into the guest) corrupts one frame on purpose, so this
test must fail: that shows a failing guest test is not lost on the way out.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "vcan_guest.py"
GUEST_TIMEOUT_S = 900


def _tool():
    spec = importlib.util.spec_from_file_location("vcan_guest", TOOL)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules.setdefault("vcan_guest", mod)  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_vcan_tests_pass_on_a_real_vcan0() -> None:
    if os.environ.get("ODONETD_VCAN_GUEST") == "1":
        pytest.skip("already inside the vcan guest: not booting another one")
    reason = _tool().cannot_prepare_reason()
    if reason is not None:
        if os.environ.get("ODONETD_VCAN_REQUIRE") == "1" or os.environ.get("CI") == "true":
            pytest.fail(f"CI (or ODONETD_VCAN_REQUIRE=1) needs the vcan test, but {reason}")
        pytest.skip(reason)
    python = REPO / ".venv" / "bin" / "python"
    python_arg = ".venv/bin/python" if python.exists() else sys.executable
    cmd = [sys.executable, str(TOOL), "run", "--timeout", str(GUEST_TIMEOUT_S), "--",
           python_arg, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "tests/vcan"]
    t0 = time.monotonic()
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                         timeout=GUEST_TIMEOUT_S + 600)
    wall = time.monotonic() - t0
    report = (f"$ {' '.join(cmd)}\nexit {res.returncode} after {wall:.1f} s\n"
              f"--- stdout (guest command) ---\n{res.stdout[-6000:]}\n"
              f"--- stderr (vcan_guest) ---\n{res.stderr[-4000:]}")
    print(report)
    assert res.returncode == 0, f"tests/vcan failed on vcan0:\n{report}"
    summary = [line for line in res.stdout.splitlines() if re.search(r"\d+ (passed|failed|skipped|errors?)\b", line)]
    assert summary, f"no pytest summary line in the guest output:\n{report}"
    last = summary[-1]
    assert re.search(r"\b[1-9]\d* passed\b", last), f"no test passed on vcan0: {last!r}\n{report}"
    assert not re.search(r"\b(failed|skipped|errors?|deselected)\b", last), (
        f"tests/vcan did not all run and pass on vcan0: {last!r}\n{report}")


def test_module_load_order_puts_dependencies_first_and_names_what_is_missing() -> None:
    tool = _tool()
    infos = {"vcan": {"depends": ["can-dev"]}, "can_dev": {"depends": [""]},
             "can_raw": {"depends": ["can"]}, "can": {"depends": [""]},
             "virtio_pci": {"depends": ["virtio,virtio_ring"]}, "virtio": {"depends": [""]},
             "9pnet_virtio": {"depends": ["9pnet,virtio_ring"]}, "9pnet": {"depends": [""]},
             "9p": {"depends": ["9pnet,netfs"]}, "netfs": {"depends": [""]}}
    order = tool.module_load_order(infos, builtin={"virtio_ring"})
    assert sorted(order) == sorted(infos)  # builtin virtio_ring is not loaded
    for mod, info in infos.items():
        for dep in filter(None, info["depends"][0].split(",")):
            if dep != "virtio_ring":
                assert order.index(dep.replace("-", "_")) < order.index(mod), (dep, mod, order)
    del infos["netfs"]
    with pytest.raises(tool.PrepareError, match=r"module netfs \(needed by 9p\)"):
        tool.module_load_order(infos, builtin={"virtio_ring"})
