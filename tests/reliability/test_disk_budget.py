"""The box's disk: the recorder and the label store keep their budgets and leave no debris.

- a label-store write that fails (here a real EFBIG: the process's file size limit, RLIMIT_FSIZE,
  below the chunk's size, as a full disk fails a write part-way) leaves no temporary file;
- the temporary files a power cut leaves (``.labels-*.tmp``) count against the budget and are
  removed when the store opens;
- the recorder deletes its oldest files before a write would take the folder over its budget (not
  only when a file rotates), and fsyncs the folder after creating a file, so the new file's
  directory entry is as durable as the records fsync'ed into it (the fsyncs are observed on the
  real calls, by the kind of descriptor they are made on).
"""

from __future__ import annotations

import dataclasses
import os
import resource
import signal
import stat

import numpy as np

from odonetd.recorder import Recorder, read_recording, recording_files
from odonetd.speed.config import LabelStoreConfig
from odonetd.speed.labels import LabelStore, chunk_files, load_store


def _store_cfg(tmp_path, **kw) -> LabelStoreConfig:
    return dataclasses.replace(LabelStoreConfig(), enabled=True, directory=tmp_path / "labels", **kw)


def _feed(store: LabelStore, t0: float, n: int) -> None:
    rng = np.random.default_rng(1)
    for i in range(n):
        store.add(t0 + i * 0.02, rng.normal(size=3) * 0.1, rng.normal(size=3) + [0, 0, -9.8], 5.0, 0.03, True)


def test_a_failed_label_write_leaves_no_temp_file(tmp_path):
    s = LabelStore(_store_cfg(tmp_path, chunk_s=4.0, dtype="float32"))
    _feed(s, 0.0, 150)  # buffered, not yet a full chunk
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of the signal
    try:
        resource.setrlimit(resource.RLIMIT_FSIZE, (2048, hard))
        written = s.flush()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old_handler)
    assert written is None and s.counters.write_errors == 1, s.counters
    assert "File too large" in s.counters.last_error or "EFBIG" in s.counters.last_error, s.counters.last_error
    assert not list(s.dir.glob(".*.tmp")), list(s.dir.iterdir())
    assert chunk_files(s.dir) == []
    _feed(s, 10.0, 60)  # the store goes on once the disk takes writes again
    assert s.flush() is not None and len(load_store(s.dir)) == 60


def test_temp_files_of_a_power_cut_count_against_the_budget_and_are_removed(tmp_path):
    cfg = _store_cfg(tmp_path, chunk_s=1.0, budget_mb=0.5)
    s = LabelStore(cfg)
    _feed(s, 0.0, 200)
    s.close()
    chunks = chunk_files(s.dir)
    assert len(chunks) == 4
    # what a power cut during write_atomic leaves: the temporary file of a chunk never renamed
    torn = s.dir / ".labels-0000000009000.npz.tmp"
    torn.write_bytes(os.urandom(600_000))
    s2 = LabelStore(cfg)
    assert not torn.exists() and s2.counters.temp_removed == 1
    assert chunk_files(s2.dir) == chunks  # the chunks within the budget are kept
    total = sum(p.stat().st_size for p in s2.dir.iterdir())
    assert total <= 0.5 * 2**20


def _folder_bytes(folder) -> int:
    return sum(p.stat().st_size for p in folder.iterdir() if p.suffix == ".orec")


def test_the_recorder_prunes_before_writing_not_only_at_rotation(tmp_path):
    old = Recorder(tmp_path, fsync=False, rotate_bytes=30_000, max_total_bytes=10**9, flush_period_s=0.0)
    for i in range(95):
        old.write("imu", os.urandom(980), float(i))
        old.flush()
    old.close()
    assert 94_000 < _folder_bytes(tmp_path) < 100_000
    rec = Recorder(tmp_path, fsync=False, rotate_bytes=30_000, max_total_bytes=100_000, flush_period_s=0.0)
    worst = 0
    for i in range(40):
        rec.write("gnss", os.urandom(1980), 1000.0 + i)
        rec.flush()
        worst = max(worst, _folder_bytes(tmp_path))
    rec.close()
    assert worst <= 100_000, worst
    assert rec.deleted_files >= 2 and rec.write_errors == 0
    back = [r.t_rx for r in read_recording(tmp_path) if r.source == "gnss"]
    assert back == [1000.0 + i for i in range(40)]  # the new records are all there


def test_the_recorder_fsyncs_the_folder_after_creating_a_file(tmp_path, monkeypatch):
    real = os.fsync
    synced: list[tuple[str, int]] = []  # (kind, inode) of every fsync'ed descriptor

    def observed(fd):
        st = os.fstat(fd)
        synced.append(("dir" if stat.S_ISDIR(st.st_mode) else "file", st.st_ino))
        return real(fd)

    monkeypatch.setattr(os, "fsync", observed)
    rec = Recorder(tmp_path / "rec", rotate_bytes=4000, flush_period_s=0.0)
    folder_ino = os.stat(tmp_path / "rec").st_ino
    for i in range(7):
        rec.write("imu", os.urandom(1500), float(i))
        rec.flush()
    rec.close()
    files = recording_files(tmp_path / "rec")
    assert len(files) == 3
    dir_syncs = [k for k, ino in synced if k == "dir" and ino == folder_ino]
    assert len(dir_syncs) == len(files), synced
    # each file's entry is synced before its first records: the first fsync after the folder's is a file's
    kinds = [k for k, _ in synced]
    assert kinds[0] == "dir" and all(kinds[i + 1] == "file" for i, k in enumerate(kinds[:-1]) if k == "dir")
