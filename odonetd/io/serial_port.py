"""Asynchronous serial input that survives the port disappearing and coming back.

The port is opened with pyserial (which sets the baud rate and raw mode, non-blocking, with an
exclusive lock), and its file descriptor is watched with ``loop.add_reader``: each readable
event reads what is there and hands ``(bytes, t_rx)`` to a callback, ``t_rx`` taken from the
receive clock (``time.monotonic``) right after the read. Nothing blocks the event loop.

A read error (EIO when a USB adapter is unplugged or a pty's other side closes), an EOF, or no
byte at all for ``idle_reopen_s`` closes the port; it is then reopened with exponential backoff
(``backoff_min_s`` doubling up to ``backoff_max_s``) until it opens again. Each loss, open and
failed open is counted; one log line is written per state change (``open``, ``lost``,
``waiting``), not per retry.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import time
from pathlib import Path
from typing import Callable

import serial

from odonetd.health import Health

log = logging.getLogger("odonetd.serial")

OnData = Callable[[bytes, float], None]


class SerialInput:
    """One serial input. ``await run()`` until :meth:`stop`; ``write()`` sends bytes to the device."""

    def __init__(
        self,
        name: str,
        port: str | Path,
        baud: int,
        on_data: OnData,
        *,
        health: Health | None = None,
        on_open: Callable[["SerialInput"], None] | None = None,
        backoff_min_s: float = 0.2,
        backoff_max_s: float = 5.0,
        idle_reopen_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        read_size: int = 4096,
    ) -> None:
        self.name = name
        self.port = str(port)
        self.baud = int(baud)
        self.on_data = on_data
        self.on_open = on_open
        self.health = health if health is not None else Health()
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.idle_reopen_s = idle_reopen_s
        self.clock = clock
        self.read_size = read_size
        self.state = "closed"
        self.opened = asyncio.Event()
        self._ser: serial.Serial | None = None
        self._fd: int | None = None
        self._lost: asyncio.Future[str] | None = None
        self._stop = asyncio.Event()
        self._last_rx = 0.0
        self.bytes_in = 0

    # -- state and counters ----------------------------------------------------------------
    def _set_state(self, state: str, detail: str = "") -> None:
        self.state = state
        level = logging.INFO if state == "open" else logging.WARNING
        self.health.set_state(f"{self.name}.port", state, detail, level=level)

    def _count(self, what: str) -> None:
        self.health.count(f"{self.name}.port_{what}")

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    # -- opening and closing ---------------------------------------------------------------
    def _open(self) -> None:
        ser = serial.Serial()
        ser.port = self.port
        ser.baudrate = self.baud
        ser.timeout = 0
        ser.write_timeout = 0
        ser.exclusive = True
        ser.open()  # raises serial.SerialException / OSError
        self._ser = ser
        self._fd = ser.fileno()

    def _close(self) -> None:
        loop = asyncio.get_running_loop()
        if self._fd is not None:
            try:
                loop.remove_reader(self._fd)
            except (ValueError, OSError):
                pass
        if self._ser is not None:
            try:
                self._ser.close()
            except (OSError, serial.SerialException):
                pass
        self._ser = None
        self._fd = None
        self.opened.clear()

    def _mark_lost(self, reason: str) -> None:
        if self._lost is not None and not self._lost.done():
            self._lost.set_result(reason)

    def _on_readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            data = os.read(fd, self.read_size)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._count("read_errors")
            self._mark_lost(f"read error: {errno.errorcode.get(exc.errno, exc.errno)} {exc.strerror}")
            return
        if not data:
            self._mark_lost("end of file (device gone)")
            return
        t_rx = self.clock()
        self._last_rx = t_rx
        self.bytes_in += len(data)
        self.on_data(data, t_rx)

    async def _watch_idle(self) -> None:
        while True:
            await asyncio.sleep(max(self.idle_reopen_s / 4, 0.05))
            if self.clock() - self._last_rx > self.idle_reopen_s:
                self._count("idle_timeouts")
                self._mark_lost(f"no data for {self.idle_reopen_s:g} s")
                return

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        delay = self.backoff_min_s
        failures = 0
        stop_task = asyncio.ensure_future(self._stop.wait())
        try:
            while not self._stop.is_set():
                try:
                    self._open()
                except (OSError, serial.SerialException, ValueError) as exc:
                    failures += 1
                    self._count("open_failures")
                    if self.state != "waiting":
                        self._set_state("waiting", f"{self.port}: {_short(exc)}; retrying with backoff")
                    await asyncio.wait([stop_task], timeout=delay)
                    delay = min(delay * 2, self.backoff_max_s)
                    continue
                self._count("opens")
                delay = self.backoff_min_s
                self._lost = loop.create_future()
                self._last_rx = self.clock()
                loop.add_reader(self._fd, self._on_readable)
                self._set_state("open", f"{self.port} at {self.baud} Bd")
                self.opened.set()
                if self.on_open is not None:
                    try:
                        self.on_open(self)
                    except Exception as exc:  # a failing start-up hook must not kill the input
                        log.warning("%s: on_open hook failed: %s", self.name, _short(exc))
                idle = asyncio.ensure_future(self._watch_idle()) if self.idle_reopen_s > 0 else None
                done, _ = await asyncio.wait([self._lost, stop_task], return_when=asyncio.FIRST_COMPLETED)
                if idle is not None:
                    idle.cancel()
                self._close()
                if self._lost in done:
                    self._count("losses")
                    self._set_state("lost", f"{self.port}: {self._lost.result()}")
                    await asyncio.wait([stop_task], timeout=self.backoff_min_s)
        finally:
            stop_task.cancel()
            self._close()
            if self.state != "closed":
                self._set_state("closed")

    def stop(self) -> None:
        self._stop.set()

    # -- writing ---------------------------------------------------------------------------
    def write(self, data: bytes) -> bool:
        """Send ``data`` without blocking; False (and counted) when the port is closed or full."""
        fd = self._fd
        if fd is None:
            self._count("write_dropped")
            return False
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self._count("write_errors")
            self._mark_lost(f"write error: {exc.strerror}")
            return False
        if n != len(data):
            self._count("write_dropped")
            return False
        return True


def _short(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:160]
