"""The on-box label store: compensated samples with the filter's GNSS-aided forward speed as label.

A box learns its vehicle from its own drives (tools/odonet_finetune.py). While the fix is good,
the daemon calls :meth:`LabelStore.add` for every compensated 50 Hz sample with the navigation
filter's forward speed and its std. The store keeps the samples (not the overlapping windows:
a window is any ``window`` consecutive stored samples, so this takes 1/50 of the disk and loses nothing)
in chunk files ``labels-<start ms>.npz`` of ``chunk_s`` seconds, each written atomically (temp
file, fsync, rename, fsync of the folder; the temp file removed when the write fails), and deletes
the oldest chunks once the folder exceeds ``budget_mb``; the temp files a crash or a power cut left
(``.labels-*.tmp``) count against the budget and are removed at start and before every deletion
pass. A torn or foreign file in the folder is skipped on reading (counted), never fatal.

Per stored sample: ``t_s`` (float64), ``x`` (6 channels, float16 or float32, CHANNELS order,
vehicle FRD), ``label_mps`` and ``label_sd_mps`` (float32). About 24 bytes per sample in float16:
4.3 MB per hour of good-fix driving, so the default 200 MB budget holds about 46 hours.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odonetd.speed.cleaning import CHANNELS, SAMPLE_RATE_HZ, UNITS, WINDOW_SAMPLES
from odonetd.speed.config import LabelStoreConfig

STORE_FORMAT = "odonet-labels/1"
_CHUNK_RE = re.compile(r"^labels-(\d{13,})(?:-(\d+))?\.npz$")


@dataclass
class LabelStoreCounters:
    offered: int = 0
    kept: int = 0
    skipped_fix: int = 0  # not a good fix, or the label's std too large
    skipped_bad: int = 0  # non-finite values
    chunks_written: int = 0
    chunks_deleted: int = 0
    temp_removed: int = 0  # temporary files of writes cut short (a crash, a power cut) removed
    write_errors: int = 0
    last_error: str = ""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a power cut leaves either the old file or the whole new one.
    On an error (a full disk, a file size limit) the temporary file is removed before it is raised."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


TEMP_GLOB = ".labels-*.tmp"  # write_atomic's temporary files: only a power cut or a crash leaves one


class LabelStore:
    """Append samples with labels; chunks rotate within the disk budget (see module docstring)."""

    def __init__(self, cfg: LabelStoreConfig, rate_hz: float = SAMPLE_RATE_HZ, *, background: bool = False) -> None:
        """``background``: a full chunk is queued, not written, by :meth:`add`; the owner calls
        :meth:`write_pending` (from any one thread) and :meth:`flush` at the end."""
        self.cfg = cfg
        self.background = background
        self.dir = Path(cfg.directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.rate_hz = rate_hz
        self.dtype = np.float16 if cfg.dtype == "float16" else np.float32
        self.counters = LabelStoreCounters()
        self._cap = max(1, int(round(cfg.chunk_s * rate_hz)))
        self._t = np.empty(self._cap)
        self._x = np.empty((self._cap, len(CHANNELS)), dtype=np.float32)
        self._y = np.empty(self._cap, dtype=np.float32)
        self._sd = np.empty(self._cap, dtype=np.float32)
        self._n = 0
        # full chunks waiting for :meth:`write_pending` (the daemon writes them in a worker thread,
        # so the fsync never stalls the processing loop); deque append/popleft are thread-safe
        self._pending: deque[dict[str, np.ndarray]] = deque()
        self.enforce_budget()  # a store left over its budget, or with a torn write's temp file

    def add(self, t_s: float, omega_v, f_v, label_mps: float, label_sd_mps: float, good_fix: bool) -> None:
        """Offer one compensated sample; it is kept only with a good fix and a label std within the limit."""
        c = self.counters
        c.offered += 1
        if not good_fix or not (label_sd_mps <= self.cfg.max_label_sd_mps):
            c.skipped_fix += 1
            return
        if not (math.isfinite(t_s) and math.isfinite(label_mps) and np.all(np.isfinite(omega_v)) and np.all(np.isfinite(f_v))):
            c.skipped_bad += 1
            return
        if self._n and t_s <= self._t[self._n - 1]:
            c.skipped_bad += 1
            return
        i = self._n
        self._t[i] = t_s
        self._x[i, :3] = omega_v
        self._x[i, 3:] = f_v
        self._y[i] = label_mps
        self._sd[i] = label_sd_mps
        self._n = i + 1
        c.kept += 1
        if self._n >= self._cap:
            if self.background:
                self._pending.append(self._take())
            else:
                self.flush()

    def _take(self) -> dict[str, np.ndarray]:
        """The buffered samples as one chunk's arrays (copies); the buffer is empty afterwards."""
        n = self._n
        self._n = 0
        return {"t_s": self._t[:n].copy(), "x": self._x[:n].astype(self.dtype), "label_mps": self._y[:n].copy(),
                "label_sd_mps": self._sd[:n].copy()}

    def write_pending(self) -> list[Path]:
        """Write the chunks queued by :meth:`add` in background mode (the daemon's worker thread)."""
        written = []
        while self._pending:
            path = self._write(self._pending.popleft())
            if path is not None:
                written.append(path)
        return written

    def flush(self) -> Path | None:
        """Write what is queued and the buffered samples as one chunk (then enforce the budget).
        Returns the last chunk written; None when empty or on a write error."""
        last = (self.write_pending() or [None])[-1]
        if self._n == 0:
            return last
        return self._write(self._take())

    def _write(self, arrays: dict[str, np.ndarray]) -> Path | None:
        meta = {
            "format": STORE_FORMAT,
            "channels": list(CHANNELS),
            "units": list(UNITS),
            "frame": "vehicle_frd",
            "rate_hz": self.rate_hz,
            "label": "navigation filter forward speed (GNSS-aided), m/s",
        }
        buf = io.BytesIO()
        np.savez(buf, **arrays, meta=np.array(json.dumps(meta)))
        ms = int(round(float(arrays["t_s"][0]) * 1000.0))
        path = self.dir / f"labels-{ms:013d}.npz"
        k = 1
        while path.exists():
            path = self.dir / f"labels-{ms:013d}-{k}.npz"
            k += 1
        try:
            write_atomic(path, buf.getvalue())
        except OSError as exc:
            self.counters.write_errors += 1
            self.counters.last_error = f"{path}: {exc}"
            return None
        self.counters.chunks_written += 1
        self.enforce_budget()
        return path

    def close(self) -> None:
        self.flush()

    def chunks(self) -> list[Path]:
        return chunk_files(self.dir)

    def enforce_budget(self) -> None:
        """Delete the oldest chunks while the folder's chunks and temporary files exceed the budget.
        The store has one writer and no write is in progress when this runs, so a temporary file
        is what a crash or a power cut left: it counts against the budget and is removed first."""
        budget = self.cfg.budget_mb * 1024 * 1024
        for tmp in sorted(self.dir.glob(TEMP_GLOB)):
            try:
                tmp.unlink()
                self.counters.temp_removed += 1
            except FileNotFoundError:
                pass
            except OSError as exc:
                self.counters.last_error = f"{tmp}: {exc}"
        files = self.chunks()
        sizes = []
        for p in files:
            try:
                sizes.append(p.stat().st_size)
            except FileNotFoundError:  # removed by hand meanwhile
                sizes.append(0)
        total = sum(sizes) + sum(_size(t) for t in self.dir.glob(TEMP_GLOB))  # temp files it could not remove
        i = 0
        while total > budget and i < len(files) - 1:  # never delete the newest chunk
            try:
                files[i].unlink()
                self.counters.chunks_deleted += 1
            except OSError as exc:
                self.counters.last_error = f"{files[i]}: {exc}"
            total -= sizes[i]
            i += 1


def _size(p: Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return 0


def chunk_files(directory: Path) -> list[Path]:
    """The store's chunk files in time order."""
    found = []
    for p in Path(directory).glob("labels-*.npz"):
        m = _CHUNK_RE.match(p.name)
        if m:
            found.append((int(m.group(1)), int(m.group(2) or 0), p))
    return [p for *_, p in sorted(found)]


@dataclass
class StoreData:
    t_s: np.ndarray
    x: np.ndarray  # (N, 6) float32
    label_mps: np.ndarray
    label_sd_mps: np.ndarray
    files: list[Path] = field(default_factory=list)
    skipped_files: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t_s)

    def window_ends(self, length: int = WINDOW_SAMPLES, stride: int = 1, rate_hz: float = SAMPLE_RATE_HZ) -> np.ndarray:
        """Indices ``i`` where samples ``i-length+1 .. i`` are consecutive (no gap) and the label finite."""
        if len(self.t_s) < length:
            return np.zeros(0, dtype=int)
        gap = np.diff(self.t_s) > 1.5 / rate_hz
        brk = np.concatenate([[0], np.cumsum(gap)])  # segment id of each sample
        ends = np.arange(length - 1, len(self.t_s))
        ok = brk[ends] == brk[ends - length + 1]
        ok &= np.isfinite(self.label_mps[ends])
        return ends[ok][::stride]


def load_store(directory: Path) -> StoreData:
    """Every readable chunk of the store, concatenated in time order (unreadable ones listed, skipped)."""
    ts, xs, ys, sds, used, skipped = [], [], [], [], [], []
    for p in chunk_files(directory):
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") != STORE_FORMAT or meta.get("channels") != list(CHANNELS):
                    raise ValueError(f"format {meta.get('format')!r}, channels {meta.get('channels')!r}")
                t, x, y, sd = z["t_s"], z["x"].astype(np.float32), z["label_mps"], z["label_sd_mps"]
            if not (len(t) == len(x) == len(y) == len(sd)) or x.shape[1:] != (len(CHANNELS),):
                raise ValueError("array lengths differ")
        except Exception as exc:  # a torn or foreign file: skip it, keep the rest
            skipped.append(f"{p.name}: {exc}")
            continue
        if ts and len(t) and t[0] <= ts[-1][-1]:
            skipped.append(f"{p.name}: starts before the previous chunk ends")
            continue
        ts.append(t)
        xs.append(x)
        ys.append(y)
        sds.append(sd)
        used.append(p)
    if not ts:
        return StoreData(np.zeros(0), np.zeros((0, len(CHANNELS)), np.float32), np.zeros(0), np.zeros(0), used, skipped)
    return StoreData(np.concatenate(ts), np.concatenate(xs), np.concatenate(ys), np.concatenate(sds), used, skipped)
