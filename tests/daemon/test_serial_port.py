"""The serial input on a real pty pair: data with receive times, the port closing and coming back."""

from __future__ import annotations

import asyncio
import os
import tty
from pathlib import Path


from odonetd.health import Health
from odonetd.io.serial_port import SerialInput


class Pty:
    """A pty whose slave is reachable through a stable symlink (as udev's /dev/serial/by-id)."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master: int | None = None
        self.plug()

    def plug(self) -> None:
        m, s = os.openpty()
        tty.setraw(m)
        name = os.ttyname(s)
        os.close(s)  # the reader opens it by name
        self.master = m
        tmp = self.link.with_suffix(".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(name)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        os.close(self.master)
        self.master = None
        self.link.unlink(missing_ok=True)

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def read(self, timeout: float = 1.0) -> bytes:
        import select

        r, _, _ = select.select([self.master], [], [], timeout)
        return os.read(self.master, 4096) if r else b""


async def _wait_for(pred, timeout: float = 3.0) -> None:
    end = asyncio.get_running_loop().time() + timeout
    while not pred():
        if asyncio.get_running_loop().time() > end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.01)


def test_bytes_arrive_in_order_with_increasing_receive_times(tmp_path):
    async def main():
        pty = Pty(tmp_path / "ttyIMU")
        got: list[tuple[bytes, float]] = []
        si = SerialInput("imu", pty.link, 921600, lambda d, t: got.append((d, t)))
        task = asyncio.ensure_future(si.run())
        await asyncio.wait_for(si.opened.wait(), 3)
        sent = b""
        for i in range(50):
            chunk = bytes([i]) * (i + 1)
            pty.write(chunk)
            sent += chunk
            await asyncio.sleep(0.002)
        await _wait_for(lambda: sum(len(d) for d, _ in got) == len(sent))
        si.stop()
        await task
        pty.unplug()
        return sent, got, si

    sent, got, si = asyncio.run(main())
    assert b"".join(d for d, _ in got) == sent
    times = [t for _, t in got]
    assert times == sorted(times) and len(set(times)) == len(times)
    assert si.bytes_in == len(sent)
    assert si.state == "closed"


def test_port_that_disappears_and_comes_back_is_reopened(tmp_path):
    async def main():
        health = Health()
        pty = Pty(tmp_path / "ttyGNSS")
        got = bytearray()
        si = SerialInput("gnss", pty.link, 460800, lambda d, t: got.extend(d), health=health,
                         backoff_min_s=0.02, backoff_max_s=0.1)
        task = asyncio.ensure_future(si.run())
        await asyncio.wait_for(si.opened.wait(), 3)
        pty.write(b"before")
        await _wait_for(lambda: bytes(got) == b"before")
        pty.unplug()  # the USB adapter is pulled: the reader sees EIO/EOF, the path vanishes
        await _wait_for(lambda: si.state == "waiting")
        await asyncio.sleep(0.3)  # several failed reopen attempts meanwhile
        assert health.get("gnss.port_open_failures") >= 2
        pty.plug()  # plugged back, a new pty behind the same name
        await _wait_for(lambda: si.state == "open")
        pty.write(b"after")
        await _wait_for(lambda: bytes(got) == b"beforeafter")
        si.stop()
        await task
        pty.unplug()
        return health

    health = asyncio.run(main())
    assert health.get("gnss.port_opens") == 2
    assert health.get("gnss.port_losses") == 1
    # one state change per transition, not one per retry: open, lost, waiting, open, closed
    assert health.state_changes == 5


def test_silent_port_is_reopened_after_idle_timeout(tmp_path):
    async def main():
        health = Health()
        pty = Pty(tmp_path / "ttyIMU")
        si = SerialInput("imu", pty.link, 921600, lambda d, t: None, health=health,
                         backoff_min_s=0.02, idle_reopen_s=0.2)
        task = asyncio.ensure_future(si.run())
        await _wait_for(lambda: health.get("imu.port_opens") >= 2, timeout=3)
        si.stop()
        await task
        pty.unplug()
        return health

    health = asyncio.run(main())
    assert health.get("imu.port_idle_timeouts") >= 1


def test_write_reaches_the_device_and_is_refused_when_closed(tmp_path):
    async def main():
        pty = Pty(tmp_path / "ttyGNSS")
        si = SerialInput("gnss", pty.link, 460800, lambda d, t: None)
        assert si.write(b"x") is False  # not open yet: refused and counted
        task = asyncio.ensure_future(si.run())
        await asyncio.wait_for(si.opened.wait(), 3)
        assert si.write(b"\xb5\x62hello")
        data = await asyncio.get_running_loop().run_in_executor(None, pty.read)
        si.stop()
        await task
        pty.unplug()
        return data, si

    data, si = asyncio.run(main())
    assert data == b"\xb5\x62hello"
    assert si.health.get("gnss.port_write_dropped") == 1


def test_missing_port_at_start_keeps_waiting_without_raising(tmp_path):
    async def main():
        si = SerialInput("imu", tmp_path / "nothing", 921600, lambda d, t: None, backoff_min_s=0.01, backoff_max_s=0.02)
        task = asyncio.ensure_future(si.run())
        await asyncio.sleep(0.2)
        si.stop()
        await task
        return si

    si = asyncio.run(main())
    assert si.health.get("imu.port_open_failures") >= 3
    assert si.health.get("imu.port_opens") == 0
