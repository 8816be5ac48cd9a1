"""CAN output on python-can's virtual bus, into a candump log, and on buses that refuse frames.

The refusing buses are real python-can ``BusABC`` subclasses (the environment); the thing under
test is :class:`odonetd.io.can_output.CanOutput`.
"""

from __future__ import annotations

import errno
import uuid

import can
import pytest

from odonetd.health import Health
from odonetd.io.can_output import (
    CAN_ERR_BUSOFF,
    CAN_ERR_RESTARTED,
    CandumpLogBackend,
    CanOutput,
    OutFrame,
    PythonCanBackend,
)


def frames(n: int, t0: float = 1000.0) -> list[OutFrame]:
    return [OutFrame(t0 + 0.02 * i, 0x123, bytes([i % 256, 1, 2, 3, 4, 5, 6, 7]), False, "speed") for i in range(n)]


def test_frames_reach_a_reader_on_the_virtual_bus():
    channel = f"test-{uuid.uuid4().hex}"
    reader = can.Bus(interface="virtual", channel=channel)
    out = CanOutput(PythonCanBackend("virtual", channel))
    try:
        sent = frames(100) + [OutFrame(2000.0, 0x18FEF180, b"\x00\x01\x02\x03\x04\x05\x06\x07", True, "ccvs1")]
        for f in sent:
            out.submit(f)
        got = [reader.recv(1.0) for _ in sent]
    finally:
        out.close()
        reader.shutdown()
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == [
        (f.can_id, f.data, f.extended) for f in sent
    ]
    assert out.sent == len(sent) and not out.queue
    assert out.health.states["can.bus"] == "closed"


def test_candump_log_reads_back_with_python_can(tmp_path):
    path = tmp_path / "out.log"
    out = CanOutput(CandumpLogBackend(path, channel="vcan0"))
    sent = frames(20)
    for f in sent:
        out.submit(f)
    out.flush()
    out.close()
    got = list(can.LogReader(str(path)))
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in got] == [(f.t_s, f.can_id, f.data) for f in sent]
    assert path.read_text().splitlines()[0] == "(1000.000000) vcan0 123#0001020304050607 T"


class RefusingBus(can.BusABC):
    """A bus whose transmit path misbehaves on command."""

    def __init__(self, channel=None, **kw):
        self.mode = "ok"
        self.sent: list[can.Message] = []
        self.errors: list[can.Message] = []
        self.channel_info = "refusing"
        super().__init__(channel=channel, **kw)

    def send(self, msg, timeout=None):
        if self.mode == "full":
            raise can.CanOperationError("Transmit buffer full")
        if self.mode == "enobufs":
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        if self.mode == "down":
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        if self.mode == "gone":
            raise can.CanOperationError("Failed to transmit: No such device", errno.ENODEV)
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        if self.errors:
            return self.errors.pop(0), False
        return None, False


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize("mode, counter, state", [
    ("full", "can.tx_full", "full"),
    ("enobufs", "can.tx_full", "full"),
    ("down", "can.bus_down", "down"),
])
def test_refused_frames_are_counted_bounded_and_resume(mode, counter, state):
    clock = Clock()
    bus = RefusingBus()
    health = Health()
    out = CanOutput(PythonCanBackend("test", "x", factory=lambda: bus), health=health, queue_max=10,
                    max_age_s=100.0, clock=clock)
    out.submit(frames(1)[0])
    assert len(bus.sent) == 1
    bus.mode = mode
    for f in frames(50, t0=2000.0):
        clock.t += 0.02
        out.submit(f)
    assert len(out.queue) == 10  # bounded: the oldest were dropped
    assert health.get("can.dropped_queue_full") == 40
    assert health.get(counter) >= 1 and health.states["can.bus"] == state
    bus.mode = "ok"
    clock.t += 1.0
    out.poll()
    assert not out.queue and health.states["can.bus"] == "up"
    assert [m.timestamp for m in bus.sent[1:]] == [f.t_s for f in frames(50, t0=2000.0)[-10:]]


def test_stale_frames_are_dropped_not_sent_late():
    clock = Clock()
    bus = RefusingBus()
    out = CanOutput(PythonCanBackend("test", "x", factory=lambda: bus), queue_max=100, max_age_s=0.1, clock=clock)
    bus.mode = "down"
    for f in frames(20):
        clock.t += 0.02
        out.submit(f)
    bus.mode = "ok"
    clock.t += 0.5
    out.poll()
    assert bus.sent == [] and out.health.get("can.dropped_stale") == 20


def test_vanished_interface_is_reopened_periodically():
    clock = Clock()
    opened = []

    def factory():
        if len(opened) == 1:
            opened.append("refused")
            raise OSError(errno.ENODEV, "No such device")
        bus = RefusingBus()
        opened.append(bus)
        return bus

    out = CanOutput(PythonCanBackend("test", "x", factory=factory), reopen_period_s=1.0, clock=clock, max_age_s=100)
    out.submit(frames(1)[0])
    first = opened[0]
    first.mode = "gone"
    clock.t = 0.1
    out.submit(frames(1)[0])
    assert out.state == "gone" and out.health.get("can.send_failed") == 1
    clock.t = 1.2
    out.poll()  # reopen refused (ENODEV)
    assert out.health.get("can.open_failures") == 1
    clock.t = 1.5
    out.poll()  # too early to retry
    assert len(opened) == 2
    clock.t = 2.3
    out.poll()  # reopened, the queued frame goes out
    assert len(opened) == 3 and len(opened[2].sent) == 1 and out.state == "up"


def test_socketcan_on_a_kernel_without_can_is_a_counted_open_failure():
    clock = Clock()
    out = CanOutput(PythonCanBackend("socketcan", "odonetd-nonexistent0"), clock=clock)
    assert out.open() is False
    assert out.state == "gone" and out.health.get("can.open_failures") == 1
    out.submit(frames(1)[0])  # queued, no exception
    assert len(out.queue) == 1


def test_error_frames_report_bus_off_and_recovery():
    bus = RefusingBus()
    out = CanOutput(PythonCanBackend("test", "x", factory=lambda: bus))
    out.submit(frames(1)[0])
    bus.errors.append(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8))
    out.poll()
    assert out.state == "bus-off" and out.health.get("can.bus_off") == 1
    bus.errors.append(can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True, dlc=8))
    out.poll()
    assert out.state == "up" and out.health.get("can.error_frames") == 2
