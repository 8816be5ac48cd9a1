"""The recorder: byte-for-byte read-back, torn last records, damage, rotation, SIGKILL."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from odonetd.recorder import FILE_MAGIC, HEADER, ReadStats, Recorder, read_recording, recording_files


def _chunks(n: int, seed: int = 1) -> list[tuple[str, bytes, float]]:
    rng = random.Random(seed)
    out = []
    t = 100.0
    for _ in range(n):
        t += rng.random() * 0.02
        out.append((rng.choice(["imu", "gnss"]), rng.randbytes(rng.randint(0, 300)), t))
    return out


def _record(folder: Path, chunks, **kw) -> Recorder:
    rec = Recorder(folder, fsync=False, **kw)
    for src, data, t in chunks:
        rec.write(src, data, t)
    rec.close()
    return rec


def test_read_back_is_byte_for_byte(tmp_path):
    chunks = _chunks(500)
    _record(tmp_path, chunks)
    stats = ReadStats()
    back = [(r.source, r.payload, r.t_rx) for r in read_recording(tmp_path, stats)]
    assert back == chunks
    assert stats.torn_tail == 0 and stats.corrupt == 0
    for src in ("imu", "gnss"):
        assert b"".join(d for s, d, _ in back if s == src) == b"".join(d for s, d, _ in chunks if s == src)


def test_large_chunk_is_split_and_rejoined(tmp_path):
    big = os.urandom(200_000)
    _record(tmp_path, [("imu", big, 1.0)])
    recs = list(read_recording(tmp_path))
    assert len(recs) == 4 and b"".join(r.payload for r in recs) == big


def test_torn_last_record_is_skipped_at_every_cut(tmp_path):
    chunks = _chunks(20, seed=3)
    _record(tmp_path / "full", chunks)
    (f,) = recording_files(tmp_path / "full")
    data = f.read_bytes()
    last_len = HEADER.size + len(chunks[-1][1])
    start = len(data) - last_len
    for cut in range(start + 1, len(data)):
        torn = tmp_path / "torn.orec"
        torn.write_bytes(data[:cut])
        stats = ReadStats()
        back = [(r.source, r.payload, r.t_rx) for r in read_recording(torn, stats)]
        assert back == chunks[:-1], cut
        assert stats.torn_tail == 1 and stats.corrupt == 0


def test_damaged_record_in_the_middle_is_counted_and_skipped(tmp_path):
    chunks = [("imu", bytes([i]) * 40, float(i)) for i in range(10)]
    _record(tmp_path, chunks)
    (f,) = recording_files(tmp_path)
    data = bytearray(f.read_bytes())
    rec_len = HEADER.size + 40
    data[len(FILE_MAGIC) + 4 * rec_len + HEADER.size + 7] ^= 0x10  # a payload bit of record 4
    f.write_bytes(bytes(data))
    stats = ReadStats()
    back = [r.t_rx for r in read_recording(tmp_path, stats)]
    assert back == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    assert stats.corrupt == 1


def test_rotation_and_total_size_limit(tmp_path):
    chunks = [("gnss", os.urandom(1000), float(i)) for i in range(400)]
    rec = Recorder(tmp_path, fsync=False, rotate_bytes=20_000, max_total_bytes=100_000, flush_period_s=0.0)
    for src, d, t in chunks:
        rec.write(src, d, t)
        rec.maybe_flush()
    rec.close()
    files = recording_files(tmp_path)
    total = sum(p.stat().st_size for p in files)
    assert total <= 100_000 + 21_100
    assert rec.deleted_files > 0
    back = [r.t_rx for r in read_recording(tmp_path)]
    # the newest records survive, in order, without holes
    assert back == [float(i) for i in range(400 - len(back), 400)]
    # a new recorder continues the numbering after the existing files
    rec2 = Recorder(tmp_path, fsync=False)
    rec2.write("imu", b"x", 1e6)
    rec2.close()
    assert recording_files(tmp_path)[-1] == rec2.current


def test_flush_period(tmp_path):
    now = [0.0]
    rec = Recorder(tmp_path, fsync=False, flush_period_s=1.0, clock=lambda: now[0])
    rec.write("imu", b"abc", 0.0)
    assert not rec.maybe_flush() and rec.bytes_written == 0
    now[0] = 1.0
    assert rec.maybe_flush() and rec.bytes_written > 0
    rec.close()


def test_a_folder_without_recordings_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError):
        list(read_recording(tmp_path))


WRITER = r"""
import sys, time
from odonetd.recorder import Recorder
rec = Recorder(sys.argv[1], flush_period_s=0.2)
i = 0
while True:
    rec.write("imu", i.to_bytes(4, "little") * 10, time.monotonic())
    rec.maybe_flush()
    i += 1
    if i % 100 == 0:
        print(i, flush=True)
    time.sleep(0.0005)
"""


def test_sigkill_loses_at_most_the_last_flush_period(tmp_path):
    rng = random.Random(7)
    for k in range(3):
        folder = tmp_path / f"run{k}"
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(folder)], stdout=subprocess.PIPE, text=True)
        try:
            p.stdout.readline()
            time.sleep(0.3 + rng.random() * 0.5)
            killed_at = time.monotonic()
            os.kill(p.pid, signal.SIGKILL)
        finally:
            p.wait()
        stats = ReadStats()
        recs = list(read_recording(folder, stats))
        assert recs, "nothing survived"
        idx = [int.from_bytes(r.payload[:4], "little") for r in recs]
        assert idx == list(range(len(idx)))  # no hole, in order
        assert killed_at - recs[-1].t_rx < 0.2 + 0.15  # at most one flush period (+ scheduling) lost
        assert stats.corrupt == 0
