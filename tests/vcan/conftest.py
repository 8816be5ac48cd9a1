"""Fixtures of the real-SocketCAN tests (they run inside the QEMU guest of tools/vcan_guest.py,
or on a host whose kernel has CAN)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

CHANNEL = os.environ.get("ODONETD_VCAN_CHANNEL", "vcan0")
REQUIRED = os.environ.get("ODONETD_VCAN_REQUIRE") == "1"
IFF_UP = 0x1


def unavailable_reason(channel: str = CHANNEL) -> str | None:
    how = ("run them through `python tools/vcan_guest.py run -- .venv/bin/python -m pytest -q "
           "tests/vcan` (QEMU guest with a real vcan0)")
    if not hasattr(socket, "AF_CAN"):
        return f"this Python has no socket.AF_CAN; {how}"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"this kernel has no SocketCAN (socket(AF_CAN) failed: {exc}); {how}"
    sysfs = Path("/sys/class/net") / channel
    if not sysfs.exists():
        return (f"SocketCAN works but {channel} does not exist (ip link add dev {channel} type "
                f"vcan && ip link set {channel} up); or {how}")
    if not int((sysfs / "flags").read_text(), 16) & IFF_UP:
        return f"{channel} exists but is down (ip link set {channel} up)"
    return None


@pytest.fixture(scope="session")
def vcan() -> str:
    """The name of a usable vcan interface; skip (fail with ODONETD_VCAN_REQUIRE=1) without one."""
    reason = unavailable_reason()
    if reason is not None:
        if REQUIRED:
            pytest.fail(f"ODONETD_VCAN_REQUIRE=1 but no usable {CHANNEL}: {reason}")
        pytest.skip(reason)
    return CHANNEL
