"""Recorder: an append-only, crash-safe, rotating log of every byte received on each input.

File layout (little-endian), written once here as data and used by writer and reader::

    file   := FILE_MAGIC record*
    record := header payload
    header := magic "ORec" (4s) | source u8 | flags u8 | length u16 | t_rx f64 | crc32 u32
    crc32  := CRC-32 (zlib) of the first 16 header bytes followed by the payload

``source`` is one of :data:`SOURCES` (1 IMU serial bytes, 2 GNSS serial bytes, 0 a JSON note);
``t_rx`` is the receive time in seconds on the daemon's receive clock (CLOCK_MONOTONIC, or the
converter's synthetic clock). Chunks longer than 65535 bytes are split.

Crash safety: records are appended to an in-memory buffer and written + fsync'ed at least once
per ``flush_period_s`` (0.5 s by default), so a power cut loses at most the last second. A torn last record
(power cut mid-write) is detected (short header, short payload or bad CRC at the end of a file)
and skipped on replay; damage in the middle of a file is counted and the reader resynchronises
on the next record magic. A new file's directory entry is made durable (fsync of the folder)
before records go into it, so a power cut cannot lose a file whose records were fsync'ed. Files
rotate at ``rotate_bytes``; before every write the oldest files are deleted while the folder's
recordings and the bytes about to be written exceed ``max_total_bytes`` (the file being written
is never deleted, so a budget smaller than one file is exceeded by that file alone). Names are
``odonetd-NNNNNN.orec`` in order.
"""

from __future__ import annotations

import json
import os
import re
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

FILE_MAGIC = b"ODOREC1\n"
RECORD_MAGIC = b"ORec"
HEADER = struct.Struct("<4sBBHdI")  # magic, source, flags, length, t_rx, crc32
assert HEADER.size == 20
MAX_PAYLOAD = 0xFFFF

SOURCE_NOTE = 0
SOURCE_IMU = 1
SOURCE_GNSS = 2
SOURCES = {SOURCE_NOTE: "note", SOURCE_IMU: "imu", SOURCE_GNSS: "gnss"}
SOURCE_IDS = {v: k for k, v in SOURCES.items()}

FILE_RE = re.compile(r"^odonetd-(\d{6})\.orec$")
SUFFIX = ".orec"


def encode_record(source: int, payload: bytes, t_rx: float, flags: int = 0) -> bytes:
    if source not in SOURCES:
        raise ValueError(f"recorder: unknown source id {source}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"recorder: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = HEADER.pack(RECORD_MAGIC, source, flags, len(payload), float(t_rx), 0)[:16]
    crc = zlib.crc32(payload, zlib.crc32(head))
    return head + struct.pack("<I", crc) + payload


@dataclass(frozen=True)
class Record:
    source: str  # "imu" | "gnss" | "note"
    t_rx: float
    payload: bytes
    file: str = ""


@dataclass
class ReadStats:
    files: int = 0
    records: int = 0
    bytes: int = 0
    torn_tail: int = 0  # files whose last record was cut short (power cut): skipped
    corrupt: int = 0  # damaged records in the middle of a file: skipped after resync
    skipped_bytes: int = 0
    bad_files: list[str] = field(default_factory=list)  # files without the file magic


def recording_files(path: str | Path) -> list[Path]:
    """A recording is one .orec file or a folder of them (read in name order)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix == SUFFIX and p.is_file())
        if not files:
            raise FileNotFoundError(f"{path}: folder holds no {SUFFIX} recording files")
        return files
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such recording")
    return [path]


def _parse_file(data: bytes, name: str, stats: ReadStats) -> Iterator[Record]:
    if not data.startswith(FILE_MAGIC):
        stats.bad_files.append(name)
        return
    pos = len(FILE_MAGIC)
    n = len(data)
    while pos < n:
        if n - pos < HEADER.size:
            stats.torn_tail += 1
            stats.skipped_bytes += n - pos
            return
        magic, source, flags, length, t_rx, crc = HEADER.unpack_from(data, pos)
        ok = magic == RECORD_MAGIC and source in SOURCES
        if ok and pos + HEADER.size + length > n:
            # Runs past the end of the file: a torn last record.
            stats.torn_tail += 1
            stats.skipped_bytes += n - pos
            return
        if ok:
            payload = data[pos + HEADER.size : pos + HEADER.size + length]
            ok = zlib.crc32(payload, zlib.crc32(data[pos : pos + 16])) == crc
        if ok:
            stats.records += 1
            stats.bytes += length
            yield Record(SOURCES[source], t_rx, bytes(payload), name)
            pos += HEADER.size + length
            continue
        # Damaged: resynchronise on the next record magic.
        nxt = data.find(RECORD_MAGIC, pos + 1)
        if nxt < 0:
            stats.torn_tail += 1
            stats.skipped_bytes += n - pos
            return
        stats.corrupt += 1
        stats.skipped_bytes += nxt - pos
        pos = nxt


def read_recording(path: str | Path, stats: ReadStats | None = None) -> Iterator[Record]:
    """Every intact record of a recording (file or folder), in order."""
    stats = stats if stats is not None else ReadStats()
    for f in recording_files(path):
        stats.files += 1
        yield from _parse_file(f.read_bytes(), str(f), stats)


class Recorder:
    """Appends input bytes to rotating recording files in ``folder``.

    :meth:`write` only appends to memory (cheap, safe from the event loop); :meth:`flush`
    writes, fsyncs and rotates (call it at least once a second, from a worker thread if the
    disk is slow). :meth:`maybe_flush` flushes when ``flush_period_s`` has passed.
    """

    def __init__(
        self,
        folder: str | Path,
        *,
        rotate_bytes: int = 16 * 1024 * 1024,
        max_total_bytes: int = 256 * 1024 * 1024,
        flush_period_s: float = 0.5,
        fsync: bool = True,
        clock=time.monotonic,
    ) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rotate_bytes = int(rotate_bytes)
        self.max_total_bytes = int(max_total_bytes)
        self.flush_period_s = float(flush_period_s)
        self.fsync = fsync
        self._clock = clock
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._fh = None
        self._size = 0
        self._last_flush = clock()
        self.current: Path | None = None
        self.records = 0
        self.bytes_written = 0
        self.write_errors = 0
        self.deleted_files = 0
        self.last_error: str | None = None
        self._seq = self._last_seq()

    def _last_seq(self) -> int:
        seqs = [int(m.group(1)) for p in self.folder.iterdir() if (m := FILE_RE.match(p.name))]
        return max(seqs, default=0)

    def write(self, source: str | int, data: bytes, t_rx: float) -> None:
        sid = SOURCE_IDS[source] if isinstance(source, str) else source
        parts = [encode_record(sid, data[i : i + MAX_PAYLOAD], t_rx) for i in range(0, max(len(data), 1), MAX_PAYLOAD)]
        with self._lock:
            for p in parts:
                self._buf += p
            self.records += len(parts)

    def note(self, obj: dict, t_rx: float) -> None:
        """A JSON annotation record (start of a run, a converted drive's metadata...)."""
        self.write(SOURCE_NOTE, json.dumps(obj, sort_keys=True).encode(), t_rx)

    def maybe_flush(self) -> bool:
        if self._clock() - self._last_flush >= self.flush_period_s:
            self.flush()
            return True
        return False

    def _open_next(self) -> None:
        self._close_file()
        self._seq += 1
        self.current = self.folder / f"odonetd-{self._seq:06d}{SUFFIX}"
        self._fh = open(self.current, "ab")
        if self._fh.tell() == 0:
            self._fh.write(FILE_MAGIC)
        self._size = self._fh.tell()
        if self.fsync:
            self._fsync_folder()

    def _fsync_folder(self) -> None:
        """Make the new file's directory entry durable (its data is fsync'ed by :meth:`flush`)."""
        fd = os.open(self.folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _close_file(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            finally:
                self._fh = None

    def _prune(self, incoming: int = 0) -> None:
        """Delete the oldest recordings while they and ``incoming`` more bytes exceed the budget."""
        files = sorted(p for p in self.folder.iterdir() if FILE_RE.match(p.name))
        sizes = {}
        for p in files:
            try:
                sizes[p] = p.stat().st_size
            except FileNotFoundError:  # removed by hand meanwhile
                sizes[p] = 0
        total = sum(sizes.values()) + incoming
        for p in files:
            if total <= self.max_total_bytes or p == self.current:
                break
            total -= sizes[p]
            p.unlink(missing_ok=True)
            self.deleted_files += 1

    def flush(self) -> None:
        """Write the buffered records, fsync, rotate. Errors are counted (the data is dropped)."""
        with self._flush_lock:
            with self._lock:
                data = bytes(self._buf)
                self._buf.clear()
            self._last_flush = self._clock()
            if not data:
                return
            try:
                if self._fh is None or self._size >= self.rotate_bytes:
                    self._open_next()
                self._prune(len(data))
                self._fh.write(data)
                self._fh.flush()
                if self.fsync:
                    os.fsync(self._fh.fileno())
                self._size += len(data)
                self.bytes_written += len(data)
                if self._size >= self.rotate_bytes:
                    self._close_file()
            except OSError as exc:
                self.write_errors += 1
                self.last_error = f"{exc.strerror or exc}"
                self._close_file()

    def close(self) -> None:
        self.flush()
        self._close_file()
