"""python-can ``socketcan`` on a REAL vcan0 (kernel SocketCAN, not python-can's virtual bus).

These run inside the QEMU guest of tools/vcan_guest.py (or on a host whose kernel has CAN):

    python tools/vcan_guest.py run -- .venv/bin/python -m pytest -q tests/vcan

On a host without SocketCAN they are skipped (the reason says so), unless
ODONETD_VCAN_REQUIRE=1 (set by tools/vcan_guest.py), which turns the skip into a failure.
The reader is tests/vcan/can_capture.py in a separate process with its own CAN socket.

ODONETD_VCAN_SELFTEST_FAIL=1 makes the sender put one corrupted payload on the wire while the
expected list keeps the right one: the stream comparison must then fail (this is how the host
test tests/test_vcan_in_qemu.py is shown to fail when the guest tests fail).
"""

from __future__ import annotations

import errno
import json
import os
import selectors
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

SELFTEST_FAIL = os.environ.get("ODONETD_VCAN_SELFTEST_FAIL") == "1"
CAPTURE = Path(__file__).with_name("can_capture.py")
RATE_HZ = 50.0
PERIOD_S = 1.0 / RATE_HZ
ARPHRD_CAN = 280
IFF_UP = 0x1
# python-can's import is slow under emulation (~10 s); the reader's READY may take a while.
READY_TIMEOUT_S = 180.0


@dataclass(frozen=True)
class Frame:
    arbitration_id: int
    is_extended_id: bool
    data: bytes

    def message(self) -> can.Message:
        return can.Message(arbitration_id=self.arbitration_id,
                           is_extended_id=self.is_extended_id, data=self.data)


def frame_sequence(n: int) -> list[Frame]:
    """Standard and extended IDs, every DLC 0..8, payload bytes that differ frame to frame."""
    ids = [(0x0C0, False), (0x123, False), (0x7FE, False), (0x18FEF100, True)]
    out = []
    for k in range(n):
        arb, ext = ids[k % len(ids)]
        out.append(Frame(arb, ext, bytes((k * 7 + 31 * i + 1) & 0xFF for i in range(k % 9))))
    return out


class Capture:
    """tests/vcan/can_capture.py in its own process: an independent reader on the channel."""

    def __init__(self, channel: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(CAPTURE), "--channel", channel, "--timeout", "300"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.channel = channel
        self._wait_ready()

    def _wait_ready(self) -> None:
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if sel.select(timeout=1.0):
                line = self.proc.stdout.readline()
                if line.strip() == "READY":
                    return
                if line == "":
                    break
        self.proc.kill()
        _, err = self.proc.communicate()
        pytest.fail(f"capture process never became READY on {self.channel}: {err[-2000:]}")

    def finish(self, bus: can.BusABC) -> dict:
        """Send the end marker and collect what the reader saw."""
        bus.send(can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=b"END"))
        try:
            out, err = self.proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        assert self.proc.returncode == 0, (
            f"capture process exited {self.proc.returncode} (2: end marker never arrived): {err[-2000:]}")
        return json.loads(out)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def send_paced(bus: can.BusABC, frames: list[Frame], on_tick=None) -> tuple[list[float], list[tuple[int, int | None]]]:
    """Send frame k at t0 + k/RATE_HZ (absolute schedule, no drift).

    Returns the send times and the refused frames as (index, errno). A refused send raises
    can.CanError (python-can wraps OSError as CanOperationError) or a plain OSError: both count.
    """
    sent_t: list[float] = []
    refused: list[tuple[int, int | None]] = []
    t0 = time.monotonic() + PERIOD_S
    for k, frame in enumerate(frames):
        if on_tick is not None:
            on_tick(k)
        delay = t0 + k * PERIOD_S - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        msg = frame.message()
        if SELFTEST_FAIL and k == 17:  # deliberate fault: wrong byte on the wire
            msg.data[0] ^= 0x5A
        try:
            bus.send(msg, timeout=0.1)
        except (can.CanError, OSError) as exc:
            code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
            if code is None and isinstance(exc.__cause__, OSError):
                code = exc.__cause__.errno
            refused.append((k, code))
            continue
        sent_t.append(time.monotonic())
    return sent_t, refused


def as_frames(capture: dict) -> list[Frame]:
    return [Frame(f["id"], f["ext"], bytes.fromhex(f["data"])) for f in capture["frames"]]


def assert_same_stream(got: list[Frame], want: list[Frame]) -> None:
    if got == want:
        return
    first = next((i for i, (g, w) in enumerate(zip(got, want)) if g != w), min(len(got), len(want)))
    pytest.fail(f"captured stream differs from the sent one: {len(got)} frames captured, "
                f"{len(want)} expected; first difference at index {first}: "
                f"got {got[first] if first < len(got) else None}, "
                f"want {want[first] if first < len(want) else None}")


def interval_stats(ts: list[float]) -> dict[str, float]:
    d = [b - a for a, b in zip(ts, ts[1:])]
    d_sorted = sorted(d)
    return {"rate_hz": (len(ts) - 1) / (ts[-1] - ts[0]), "median_ms": 1e3 * statistics.median(d),
            "p95_ms": 1e3 * d_sorted[int(0.95 * (len(d) - 1))], "max_ms": 1e3 * max(d),
            "min_ms": 1e3 * min(d)}


def ip_link(channel: str, state: str) -> None:
    ip = shutil.which("ip") or "/usr/sbin/ip"
    res = subprocess.run([ip, "link", "set", channel, state], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.fail(f"`ip link set {channel} {state}` failed (needs root / CAP_NET_ADMIN): "
                    f"{res.stderr.strip()}")


def link_is_up(channel: str) -> bool:
    return bool(int((Path("/sys/class/net") / channel / "flags").read_text(), 16) & IFF_UP)


def test_vcan0_is_a_kernel_can_interface(vcan: str) -> None:
    assert int((Path("/sys/class/net") / vcan / "type").read_text()) == ARPHRD_CAN
    assert link_is_up(vcan)


def test_frames_at_50hz_reach_an_independent_reader_unchanged(vcan: str) -> None:
    n = 150  # 3 s at 50 Hz
    want = frame_sequence(n)
    cap = Capture(vcan)
    try:
        with can.Bus(interface="socketcan", channel=vcan) as bus:
            sent_t, refused = send_paced(bus, want)
            result = cap.finish(bus)
    finally:
        cap.kill()
    assert refused == [], f"sends refused on an up {vcan}: {refused}"
    assert result["errors"] == [], f"reader saw receive errors: {result['errors']}"
    assert not any(f["error_frame"] or f["remote"] for f in result["frames"])
    assert_same_stream(as_frames(result), want)
    # Rate: from the reader's kernel receive timestamps (SO_TIMESTAMP), not the sender's clock.
    rx = interval_stats([f["ts"] for f in result["frames"]])
    tx = interval_stats(sent_t)
    print(f"\n{vcan}: {n} frames; rx {rx}; tx {tx}")
    assert abs(rx["rate_hz"] - RATE_HZ) < 0.05 * RATE_HZ, f"received rate off: {rx}"
    assert rx["median_ms"] == pytest.approx(1e3 * PERIOD_S, abs=2.0), f"interval median off: {rx}"


def test_link_down_refuses_frames_then_sends_resume_after_up(vcan: str) -> None:
    n, down_at, up_at = 120, 40, 80
    want = frame_sequence(n)

    def on_tick(k: int) -> None:
        if k == down_at:
            ip_link(vcan, "down")
        elif k == up_at:
            ip_link(vcan, "up")

    cap = Capture(vcan)
    try:
        with can.Bus(interface="socketcan", channel=vcan) as bus:
            try:
                _, refused = send_paced(bus, want, on_tick)
            finally:
                if not link_is_up(vcan):
                    ip_link(vcan, "up")  # never leave the channel down for the next test
            result = cap.finish(bus)
    finally:
        cap.kill()
    print(f"\n{vcan}: {len(refused)} refused frames; reader errors: {result['errors']}")
    assert [k for k, _ in refused] == list(range(down_at, up_at)), (
        f"expected exactly frames {down_at}..{up_at - 1} refused while {vcan} was down, got {refused}")
    assert {code for _, code in refused} == {errno.ENETDOWN}, f"refusal errno: {refused}"
    # The reader kept its socket through down/up and saw every accepted frame, in order.
    accepted = want[:down_at] + want[up_at:]
    assert_same_stream(as_frames(result), accepted)
    assert all(e["errno"] == errno.ENETDOWN for e in result["errors"]), result["errors"]
