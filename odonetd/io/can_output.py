"""CAN output: one small interface, backends for a python-can bus and for a candump ``.log`` file.

:class:`CanOutput` takes :class:`OutFrame`s from the processing core and sends them without
ever blocking for long (python-can ``send(timeout=0)``), through a bounded queue:

- bus down (``ENETDOWN``: ``ip link set can0 down``), transmit queue full (``ENOBUFS`` or
  python-can's ``CanOperationError("Transmit buffer full")``): the frame stays queued and is
  retried at the next :meth:`poll` (every tick of the daemon), at most ``retry_period_s`` apart
  while the bus is down; the queue keeps at most ``queue_max`` frames (the oldest is dropped
  and counted), and a frame older than ``max_age_s`` is dropped as stale (a speed is only worth
  sending while it is fresh);
- the interface gone (``ENODEV``/``ENXIO``, a USB CAN adapter unplugged), or it could not be
  opened at all (no such interface; on a kernel without CAN, ``socket(AF_CAN)`` raises a plain
  ``OSError`` that is not a ``can.CanError``): the bus is closed and reopened every
  ``reopen_period_s``;
- bus-off shows only as error frames on SocketCAN (``BusABC.state`` stays ACTIVE): they are
  read at each poll (python-can enables them), counted, and the state goes ``bus-off`` until a
  ``restarted`` error frame or a successful send.

Every class of failure is a counter in :class:`odonetd.health.Health` (``can.*``) and each state
change (``up``, ``down``, ``full``, ``bus-off``, ``gone``) is one log line.
"""

from __future__ import annotations

import errno
import logging
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Callable, Protocol

import can

from odonetd.health import Health

log = logging.getLogger("odonetd.can")

# Linux CAN error-frame classes (linux/can/error.h), carried in the arbitration id.
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CRTL = 0x00000004

_FULL_ERRNOS = {errno.ENOBUFS, errno.EAGAIN}
_DOWN_ERRNOS = {errno.ENETDOWN, errno.ENETUNREACH}


@dataclass(frozen=True)
class OutFrame:
    """One CAN frame as the core emits it, stamped on the navigation time base."""

    t_s: float
    can_id: int
    data: bytes
    extended: bool = False
    name: str = ""  # "speed", "status", "ccvs1": for counters and logs

    def to_message(self, channel: str | None = None) -> can.Message:
        return can.Message(
            timestamp=self.t_s,
            arbitration_id=self.can_id,
            data=self.data,
            is_extended_id=self.extended,
            channel=channel,
            is_rx=False,
        )


class SendFull(Exception):
    """The transmit queue of the interface is full: try again soon."""


class BusDown(Exception):
    """The interface is down: keep the bus, try again after ``retry_period_s``."""


class BusGone(Exception):
    """The interface could not be used at all: close it and reopen later."""


class CanBackend(Protocol):
    name: str

    def open(self) -> None: ...
    def send(self, frame: OutFrame) -> None: ...  # raises SendFull / BusDown / BusGone
    def poll_errors(self) -> list[int]: ...  # error-frame class bits seen since last poll
    def close(self) -> None: ...


def _classify(exc: BaseException) -> Exception:
    code = getattr(exc, "error_code", None)
    if code is None and isinstance(exc, OSError):
        code = exc.errno
    text = str(exc)
    if code in _FULL_ERRNOS or "buffer full" in text.lower():
        return SendFull(text)
    if code in _DOWN_ERRNOS:
        return BusDown(text)
    if isinstance(exc, can.CanError) and code is None:
        return SendFull(text)  # a refusal without errno: treat as transient
    return BusGone(text)


class PythonCanBackend:
    """A python-can bus (``socketcan``, ``virtual``, or any bus a factory builds)."""

    def __init__(
        self,
        interface: str = "socketcan",
        channel: str = "can0",
        *,
        factory: Callable[[], can.BusABC] | None = None,
        max_error_frames_per_poll: int = 64,
    ) -> None:
        self.interface = interface
        self.channel = channel
        self.name = f"{interface}:{channel}"
        self._factory = factory or self._default_factory
        self.bus: can.BusABC | None = None
        self.max_error_frames_per_poll = max_error_frames_per_poll

    def _default_factory(self) -> can.BusABC:
        kwargs = {}
        if self.interface == "virtual":
            kwargs["receive_own_messages"] = False
        # Receive nothing but error frames: an acceptance filter no real frame matches.
        filters = [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}]
        return can.Bus(interface=self.interface, channel=self.channel, can_filters=filters, **kwargs)

    def open(self) -> None:
        try:
            self.bus = self._factory()
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            self.bus = None
            raise BusGone(str(exc).strip() or type(exc).__name__) from None

    def send(self, frame: OutFrame) -> None:
        if self.bus is None:
            raise BusGone("not open")
        try:
            self.bus.send(frame.to_message(), timeout=0)
        except (can.CanError, OSError) as exc:
            raise _classify(exc) from None

    def poll_errors(self) -> list[int]:
        out: list[int] = []
        if self.bus is None or self.interface == "virtual":
            return out
        for _ in range(self.max_error_frames_per_poll):
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError):
                break
            if msg is None:
                break
            if msg.is_error_frame:
                out.append(msg.arbitration_id)
        return out

    def close(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except (can.CanError, OSError):
                pass
            self.bus = None


class CandumpLogBackend:
    """Writes frames to a candump ``.log`` file (``(t) channel ID#DATA``), as ``candump -l`` does.

    Timestamps are the frames' navigation times, so a replay writes the same file every time.
    ``append``: a restarted daemon continues the file instead of truncating it. ``rotate_bytes``
    (0: never): beyond that size the file is renamed ``NAME_<time>_#NNN.log`` beside it and a new
    one started (python-can's :class:`can.SizedRotatingLogger`), and of the renamed files the
    newest ``keep`` are kept (0: all).
    """

    def __init__(self, path: str | Path, channel: str = "can0", *, append: bool = False, rotate_bytes: int = 0,
                 keep: int = 0) -> None:
        self.path = Path(path)
        self.channel = channel
        self.append = append
        self.rotate_bytes = int(rotate_bytes)
        self.keep = int(keep)
        self.name = f"candump:{self.path}"
        self._writer: can.io.CanutilsLogWriter | can.SizedRotatingLogger | None = None
        self._last_flush = time.monotonic()
        self.flush_period_s = 1.0  # written through to the file at least this often
        self.rotations = 0

    def open(self) -> None:
        try:
            if self.rotate_bytes > 0:
                # the rotating logger always appends: the size it compares starts at the file's
                w = can.SizedRotatingLogger(str(self.path), max_bytes=self.rotate_bytes, channel=self.channel,
                                            append=True)
                w.rotator = self._rotate
                self._writer = w
            else:
                self._writer = can.io.CanutilsLogWriter(str(self.path), channel=self.channel, append=self.append)
        except OSError as exc:
            raise BusGone(f"{self.path}: {exc.strerror}") from None

    def _file(self) -> IO[str]:
        w = self._writer
        return w.writer.file if isinstance(w, can.SizedRotatingLogger) else w.file

    def _rotate(self, source: str, dest: str) -> None:
        if os.path.exists(source):
            os.rename(source, dest)
        self.rotations += 1
        log.info("candump log %s rotated to %s", source, dest)
        if self.keep > 0:
            for old in self.rotated_files()[: -self.keep]:
                try:
                    old.unlink()
                except FileNotFoundError:
                    pass

    def rotated_files(self) -> list[Path]:
        """The renamed files of this log, oldest first (the name's time stamp and counter sort)."""
        stem = self.path.name.split(".")[0]
        suffix = "".join(self.path.suffixes[-2:])
        return sorted(self.path.parent.glob(f"{stem}_*_#*{suffix}"))

    def send(self, frame: OutFrame) -> None:
        if self._writer is None:
            raise BusGone("not open")
        try:
            self._writer.on_message_received(frame.to_message(self.channel))
            now = time.monotonic()
            if now - self._last_flush >= self.flush_period_s:
                self._file().flush()
                self._last_flush = now
        except OSError as exc:
            raise BusGone(f"{self.path}: {exc.strerror}") from None

    def poll_errors(self) -> list[int]:
        return []

    def flush(self) -> None:
        if self._writer is not None:
            self._file().flush()

    def close(self) -> None:
        if self._writer is not None:
            try:
                self._writer.stop()
            except OSError:
                pass
            self._writer = None


class CanOutput:
    """A bounded, non-blocking sender over one backend."""

    def __init__(
        self,
        backend: CanBackend,
        *,
        health: Health | None = None,
        queue_max: int = 64,
        max_age_s: float = 0.5,
        retry_period_s: float = 0.1,
        reopen_period_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.backend = backend
        self.health = health if health is not None else Health()
        self.queue: deque[tuple[float, OutFrame]] = deque()
        self.queue_max = queue_max
        self.max_age_s = max_age_s
        self.retry_period_s = retry_period_s
        self.reopen_period_s = reopen_period_s
        self.clock = clock
        self.state = "closed"
        self.sent = 0
        self._next_try = 0.0
        self._is_open = False

    # -- state -----------------------------------------------------------------------------
    def _set_state(self, state: str, detail: str = "") -> None:
        if state != self.state:
            self.state = state
            level = logging.INFO if state in ("up", "closed") else logging.WARNING
            self.health.set_state("can.bus", state, f"{self.backend.name}: {detail}" if detail else self.backend.name, level=level)

    def _count(self, what: str, n: int = 1) -> None:
        self.health.count(f"can.{what}", n)

    def open(self) -> bool:
        """Try to open the backend now; False (counted, retried by :meth:`poll`) when it fails."""
        try:
            self.backend.open()
        except BusGone as exc:
            self._is_open = False
            self._count("open_failures")
            self._set_state("gone", str(exc))
            self._next_try = self.clock() + self.reopen_period_s
            return False
        self._is_open = True
        self._set_state("up")
        self._next_try = 0.0
        return True

    # -- sending ---------------------------------------------------------------------------
    def submit(self, frame: OutFrame) -> None:
        now = self.clock()
        if len(self.queue) >= self.queue_max:
            self.queue.popleft()
            self._count("dropped_queue_full")
        self.queue.append((now, frame))
        self.poll(now)

    def poll(self, now: float | None = None) -> None:
        """Reopen, read error frames, drop stale frames and send what can be sent. Never blocks."""
        now = self.clock() if now is None else now
        if not self._is_open:
            if now < self._next_try:
                self._drop_stale(now)
                return
            if not self.open():
                self._drop_stale(now)
                return
        self._check_error_frames()
        self._drop_stale(now)
        if now < self._next_try:
            return
        while self.queue:
            _, frame = self.queue[0]
            try:
                self.backend.send(frame)
            except SendFull as exc:
                self._count("tx_full")
                self._set_state("full", str(exc))
                self._next_try = now + min(self.retry_period_s, 0.02)
                return
            except BusDown as exc:
                self._count("bus_down")
                self._set_state("down", str(exc))
                self._next_try = now + self.retry_period_s
                return
            except BusGone as exc:
                self._count("send_failed")
                self._set_state("gone", str(exc))
                self.backend.close()
                self._is_open = False
                self._next_try = now + self.reopen_period_s
                return
            self.queue.popleft()
            self.sent += 1
            self._set_state("up")

    def _drop_stale(self, now: float) -> None:
        while self.queue and now - self.queue[0][0] > self.max_age_s:
            self.queue.popleft()
            self._count("dropped_stale")

    def _check_error_frames(self) -> None:
        for err_id in self.backend.poll_errors():
            self._count("error_frames")
            if err_id & CAN_ERR_BUSOFF:
                self._count("bus_off")
                self._set_state("bus-off", "error frame: controller bus-off")
            elif err_id & CAN_ERR_RESTARTED:
                self._set_state("up", "controller restarted")

    def flush(self, timeout_s: float = 1.0) -> None:
        """Try to send everything still queued (on stop), for at most ``timeout_s``."""
        end = self.clock() + timeout_s
        while self.queue and self.clock() < end:
            self._next_try = 0.0
            before = len(self.queue)
            self.poll()
            if len(self.queue) == before:
                time.sleep(0.01)
        f = getattr(self.backend, "flush", None)
        if f is not None:
            f()

    def close(self) -> None:
        self.backend.close()
        self._is_open = False
        self._set_state("closed")
