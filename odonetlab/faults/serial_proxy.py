"""A serial fault proxy between two pty pairs: drop, duplicate, bit-flip and delay bytes, close and
reopen the port, flood at a multiple of the rate.

    writer -> [pty pair A] -> proxy (faults) -> [pty pair B] -> the daemon, on ``link`` (a symlink)

Pair A's slave is where the source writes (:attr:`SerialFaultProxy.upstream_path`, or the
:meth:`~SerialFaultProxy.send` shortcut from the same process); the daemon opens ``link``, a
symlink to pair B's slave, as a udev rule names a USB serial adapter. :meth:`unplug` closes pair
B (the daemon's read fails with EIO, like an adapter pulled out) and removes the link;
:meth:`replug` makes a new pair B and points the link at it (the adapter is back, under
another /dev/pts number, as a USB device may be). Both ends are raw (no line discipline).

Faults (:class:`FaultSpec`, changeable at run time with :meth:`set_faults`), applied to every
chunk read from pair A, in this order:

- ``drop``: each byte is lost with this probability;
- ``dup``: each byte is sent twice with this probability;
- ``flip``: each byte has one random bit flipped with this probability;
- ``delay``: with this probability per chunk, the line stalls for ``delay_s`` (bytes queue up
  in order and come out in a burst, as a USB adapter's latency spike or a busy UART); the first
  chunk after :meth:`set_faults` turns a delay on always stalls, so that a short fault window
  sees at least one stall whatever the chunking of the writer;
- ``flood``: each chunk is sent ``flood`` times (``flood_kind="repeat"``: a babbling source
  repeating its frames) or followed by ``flood - 1`` times its length of random bytes
  (``"noise"``), i.e. the byte rate times ``flood``.

Counts of what was done are in :attr:`SerialFaultProxy.stats`. Standalone, for bench use with
a real device upstream: ``python -m odonetlab.faults.serial_proxy --upstream /dev/ttyUSB0 --link
/tmp/ttyIMU --drop 0.001 --flip 0.001``.
"""

from __future__ import annotations

import argparse
import errno
import os
import random
import select
import threading
import time
import tty
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class FaultSpec:
    drop: float = 0.0
    dup: float = 0.0
    flip: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.3
    flood: int = 1
    flood_kind: str = "repeat"  # "repeat" | "noise"

    def __post_init__(self) -> None:
        for name in ("drop", "dup", "flip", "delay"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"FaultSpec.{name} = {v!r}: a probability in [0, 1]")
        if self.flood < 1 or self.flood_kind not in ("repeat", "noise") or self.delay_s < 0:
            raise ValueError(f"FaultSpec: flood {self.flood!r} >= 1, kind repeat|noise, delay_s >= 0")

    @property
    def clean(self) -> bool:
        return self == FaultSpec(delay_s=self.delay_s, flood_kind=self.flood_kind)


@dataclass
class ProxyStats:
    bytes_in: int = 0
    bytes_out: int = 0
    dropped: int = 0
    duplicated: int = 0
    flipped: int = 0
    delayed_chunks: int = 0
    flood_bytes: int = 0
    unplugs: int = 0
    lost_unplugged: int = 0  # bytes that arrived while the port was unplugged
    lost_overflow: int = 0  # bytes the daemon's side did not take (pty buffer full)

    def as_dict(self) -> dict:
        return asdict(self)


def open_pty() -> tuple[int, int, str]:
    """(master fd, slave fd, slave path) of a new raw pty pair."""
    m, s = os.openpty()
    tty.setraw(s)
    tty.setraw(m)
    return m, s, os.ttyname(s)


class SerialFaultProxy:
    def __init__(self, link: str | Path, *, upstream: str | Path | None = None, seed: int = 0,
                 faults: FaultSpec | None = None, name: str = "serial") -> None:
        self.name = name
        self.link = Path(link)
        self.rng = random.Random(seed)
        self.faults = faults or FaultSpec()
        self.stats = ProxyStats()
        self._lock = threading.Lock()
        if upstream is None:
            self._up_m, self._up_s, self.upstream_path = open_pty()
        else:
            self._up_s = -1
            self._up_m = os.open(str(upstream), os.O_RDWR | os.O_NOCTTY)
            tty.setraw(self._up_m)
            self.upstream_path = str(upstream)
        os.set_blocking(self._up_m, False)
        self._down_m: int | None = None
        self._down_s: int | None = None
        self._queue: deque[tuple[float, bytes]] = deque()  # (due time, bytes), in order
        self._stall_until = 0.0
        self._stall_next = False  # the next chunk stalls (set when a delay fault is switched on)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.replug(count=False)

    # -- the daemon's side ----------------------------------------------------------------------
    def replug(self, count: bool = True) -> None:
        """A new pair B, the link pointed at its slave (atomically)."""
        with self._lock:
            m, s, path = open_pty()
            os.set_blocking(m, False)
            self._down_m, self._down_s = m, s
            tmp = self.link.with_name(self.link.name + ".new")
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
            os.symlink(path, tmp)
            os.replace(tmp, self.link)
            self._queue.clear()

    def unplug(self) -> None:
        """Close pair B (the reader gets EIO) and remove the link (reopening fails: ENOENT)."""
        with self._lock:
            try:
                self.link.unlink()
            except FileNotFoundError:
                pass
            for fd in (self._down_m, self._down_s):
                if fd is not None:
                    os.close(fd)
            self._down_m = self._down_s = None
            self._queue.clear()
            self.stats.unplugs += 1

    @property
    def plugged(self) -> bool:
        return self._down_m is not None

    def set_faults(self, spec: FaultSpec) -> None:
        with self._lock:
            self._stall_next = bool(spec.delay) and not self.faults.delay
            self.faults = spec

    # -- the source's side -----------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        """Write ``data`` into pair A (as the source would)."""
        if self._up_s < 0:
            raise RuntimeError("send(): the upstream is an external device")
        view = memoryview(data)
        while view:
            n = os.write(self._up_s, view)
            view = view[n:]

    # -- the proxy -----------------------------------------------------------------------------
    def _mangle(self, data: bytes) -> bytes:
        f, r, st = self.faults, self.rng, self.stats
        if f.drop or f.dup or f.flip:
            out = bytearray()
            for b in data:
                if f.drop and r.random() < f.drop:
                    st.dropped += 1
                    continue
                if f.flip and r.random() < f.flip:
                    b ^= 1 << r.randrange(8)
                    st.flipped += 1
                out.append(b)
                if f.dup and r.random() < f.dup:
                    out.append(b)
                    st.duplicated += 1
            data = bytes(out)
        if f.flood > 1 and data:
            if f.flood_kind == "repeat":
                extra = data * (f.flood - 1)
            else:
                extra = r.randbytes(len(data) * (f.flood - 1))
            st.flood_bytes += len(extra)
            data = data + extra
        return data

    def _pump_in(self, now: float) -> None:
        try:
            data = os.read(self._up_m, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # upstream writer closed
                return
            raise
        if not data:
            return
        with self._lock:
            self.stats.bytes_in += len(data)
            if not self.plugged:
                self.stats.lost_unplugged += len(data)
                return
            data = self._mangle(data)
            f = self.faults
            if f.delay and (self._stall_next or self.rng.random() < f.delay):
                self._stall_next = False
                self.stats.delayed_chunks += 1
                self._stall_until = max(self._stall_until, now + f.delay_s)
            self._queue.append((max(now, self._stall_until), data))

    def _pump_out(self, now: float) -> None:
        with self._lock:
            while self._queue and self._queue[0][0] <= now and self._down_m is not None:
                due, data = self._queue[0]
                try:
                    n = os.write(self._down_m, data)
                except BlockingIOError:
                    n = 0
                except OSError:
                    n = len(data)
                    self.stats.lost_overflow += len(data)
                self.stats.bytes_out += n
                if n < len(data):
                    # the other side is not reading (reopening): a real UART would overrun
                    self.stats.lost_overflow += len(data) - n
                self._queue.popleft()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - now))
            try:
                r, _, _ = select.select([self._up_m], [], [], timeout)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if r:
                self._pump_in(now)
            self._pump_out(now)

    def start(self) -> "SerialFaultProxy":
        self._thread = threading.Thread(target=self._run, name=f"proxy-{self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self.plugged:
            self.unplug()
            self.stats.unplugs -= 1
        for fd in (self._up_m, self._up_s):
            if fd is not None and fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> "SerialFaultProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--upstream", help="device to read from (default: a new pty whose path is printed)")
    ap.add_argument("--link", required=True, help="symlink the consumer opens")
    for k in ("drop", "dup", "flip", "delay"):
        ap.add_argument(f"--{k}", type=float, default=0.0, help=f"{k} probability")
    ap.add_argument("--delay-s", type=float, default=0.3)
    ap.add_argument("--flood", type=int, default=1)
    ap.add_argument("--flood-kind", choices=["repeat", "noise"], default="repeat")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    spec = FaultSpec(a.drop, a.dup, a.flip, a.delay, a.delay_s, a.flood, a.flood_kind)
    with SerialFaultProxy(a.link, upstream=a.upstream, seed=a.seed, faults=spec) as p:
        print(f"upstream {p.upstream_path} -> {a.link}", flush=True)
        try:
            while True:
                time.sleep(5)
                print(p.stats.as_dict(), flush=True)
        except KeyboardInterrupt:
            pass
    return 0


__all__ = ["FaultSpec", "ProxyStats", "SerialFaultProxy", "open_pty"]

if __name__ == "__main__":
    raise SystemExit(main())
