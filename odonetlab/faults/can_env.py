"""A CAN environment for the daemon's output code: a bus that fills up, goes down, goes away,
and goes bus-off, behaving as SocketCAN does.

    env = CanEnvironment("rel-can")                     # frames that get out land on this virtual channel
    backend = PythonCanBackend("faulty", "rel-can", factory=env.open_bus)
    env.set_mode("full")                                # ... "up", "down", "gone", "bus-off"

:meth:`CanEnvironment.open_bus` is the factory the daemon's :class:`PythonCanBackend` calls to
open the interface; it returns a :class:`FaultyBus` (a python-can ``BusABC``). The model:

- a transmit queue of ``txqueuelen`` frames (SocketCAN's default is 10) drained onto the wire
  (python-can's ``virtual`` bus, where a listener receives the frames) at ``wire_fps`` frames
  per second by :meth:`CanEnvironment.pump` (call it often, or :meth:`start` a thread);
- ``up``: sends are queued and drained;
- ``full``: the wire is taken by other nodes: nothing drains, and once the queue is full a send
  raises ``CanOperationError("Transmit buffer full", error_code=ENOBUFS)`` as python-can's
  socketcan does (the refusal the field notes describe);
- ``down``: ``ip link set can0 down``: sends raise ENETDOWN;
- ``gone``: the USB adapter is unplugged: sends on the open bus raise ENODEV and opening a new
  bus raises ``OSError(ENODEV)`` (a plain OSError, not a CanError, as socketcan does);
- ``bus-off``: the controller went bus-off: error frames with CAN_ERR_BUSOFF are received,
  nothing drains (the queue fills: ENOBUFS); leaving it sends a CAN_ERR_RESTARTED error frame.

Counts: :attr:`CanEnvironment.stats` (sent to the wire, refused by reason, error frames).
"""

from __future__ import annotations

import errno
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass

import can

CAN_ERR_FLAG = 0x20000000
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100

MODES = ("up", "full", "down", "gone", "bus-off")


@dataclass
class EnvStats:
    opened: int = 0
    open_refused: int = 0
    queued: int = 0
    on_wire: int = 0
    refused_enobufs: int = 0
    refused_enetdown: int = 0
    refused_enodev: int = 0
    error_frames: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


class FaultyBus(can.BusABC):
    """One opened handle on the environment's interface."""

    def __init__(self, env: "CanEnvironment", channel: str = "faulty", **kwargs) -> None:
        self.env = env
        self.channel_info = f"faulty CAN environment {env.channel}"
        self._rx: deque[can.Message] = deque(maxlen=256)
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.env._send(self, msg)

    def _recv_internal(self, timeout: float | None):
        if self._rx:
            return self._rx.popleft(), False
        if timeout:
            time.sleep(min(timeout, 0.001))
        return None, False

    def shutdown(self) -> None:
        self.env._closed(self)
        super().shutdown()


class CanEnvironment:
    def __init__(self, channel: str, *, txqueuelen: int = 10, wire_fps: float = 2000.0) -> None:
        self.channel = channel
        self.txqueuelen = txqueuelen
        self.wire_fps = wire_fps
        self.mode = "up"
        self.stats = EnvStats()
        self._lock = threading.Lock()
        self._txq: deque[can.Message] = deque()
        self._buses: list[FaultyBus] = []
        self._wire = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self._last_pump = time.monotonic()
        self._credit = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the daemon's side ------------------------------------------------------------------
    def open_bus(self) -> FaultyBus:
        with self._lock:
            if self.mode == "gone":
                self.stats.open_refused += 1
                raise OSError(errno.ENODEV, "No such device")
            self.stats.opened += 1
            bus = FaultyBus(self)
            self._buses.append(bus)
            return bus

    def _closed(self, bus: FaultyBus) -> None:
        with self._lock:
            if bus in self._buses:
                self._buses.remove(bus)

    def _send(self, bus: FaultyBus, msg: can.Message) -> None:
        with self._lock:
            mode = self.mode
            if mode == "gone" or bus not in self._buses:
                self.stats.refused_enodev += 1
                raise can.CanOperationError("Failed to transmit: No such device or address", error_code=errno.ENODEV)
            if mode == "down":
                self.stats.refused_enetdown += 1
                raise can.CanOperationError("Failed to transmit: Network is down", error_code=errno.ENETDOWN)
            if len(self._txq) >= self.txqueuelen:
                self.stats.refused_enobufs += 1
                raise can.CanOperationError("Transmit buffer full", error_code=errno.ENOBUFS)
            self._txq.append(msg)
            self.stats.queued += 1

    # -- the world ----------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"CanEnvironment mode {mode!r}: one of {MODES}")
        with self._lock:
            old, self.mode = self.mode, mode
            if mode == "bus-off" and old != "bus-off":
                self._error_frame(CAN_ERR_BUSOFF | CAN_ERR_CRTL)
            if old == "bus-off" and mode == "up":
                self._error_frame(CAN_ERR_RESTARTED)
            if mode == "gone":
                self._txq.clear()  # the adapter took its queue with it

    def _error_frame(self, cls_bits: int) -> None:
        for b in self._buses:
            b._rx.append(can.Message(arbitration_id=cls_bits, is_error_frame=True, is_extended_id=True,
                                     dlc=8, data=bytes(8), timestamp=time.time()))
            self.stats.error_frames += 1

    def pump(self) -> int:
        """Move frames from the transmit queue to the wire at ``wire_fps`` (while ``up``)."""
        now = time.monotonic()
        out = []
        with self._lock:
            self._credit = min(self._credit + (now - self._last_pump) * self.wire_fps, float(self.txqueuelen))
            self._last_pump = now
            if self.mode == "up":
                while self._txq and self._credit >= 1.0:
                    out.append(self._txq.popleft())
                    self._credit -= 1.0
        for m in out:
            self._wire.send(m)
        self.stats.on_wire += len(out)
        return len(out)

    @property
    def queue_len(self) -> int:
        return len(self._txq)

    def _run(self) -> None:
        while not self._stop.wait(0.001):
            self.pump()

    def start(self) -> "CanEnvironment":
        self._thread = threading.Thread(target=self._run, daemon=True, name="can-env")
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self._wire.shutdown()


__all__ = ["CanEnvironment", "EnvStats", "FaultyBus", "MODES", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED"]
