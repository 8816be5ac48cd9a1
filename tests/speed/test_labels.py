"""The on-box label store: good-fix filtering, chunked atomic files, the disk budget, reading back."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from odonetd.speed.config import LabelStoreConfig
from odonetd.speed.labels import LabelStore, chunk_files, load_store


def _cfg(tmp_path: Path, **kw) -> LabelStoreConfig:
    return dataclasses.replace(LabelStoreConfig(), enabled=True, directory=tmp_path / "labels", **kw)


def _feed(store: LabelStore, t0: float, n: int, good=lambda i: True, seed: int = 0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        w = rng.normal(size=3) * 0.1
        f = rng.normal(size=3) + [0, 0, -9.8]
        store.add(t0 + i * 0.02, w, f, 5.0 + 0.01 * i, 0.03, good(i))


def test_only_good_fix_samples_are_kept_and_read_back(tmp_path):
    s = LabelStore(_cfg(tmp_path, chunk_s=2.0, dtype="float32"))
    _feed(s, 100.0, 300, good=lambda i: not (120 <= i < 170))
    s.add(200.0, [np.nan, 0, 0], [0, 0, -9.8], 1.0, 0.01, True)  # non-finite: skipped
    s.add(201.0, [0, 0, 0], [0, 0, -9.8], 1.0, 0.5, True)  # label std above the limit: skipped
    s.close()
    c = s.counters
    assert c.kept == 250 and c.skipped_fix == 51 and c.skipped_bad == 1
    files = chunk_files(s.dir)
    assert len(files) == c.chunks_written >= 2
    assert not list(s.dir.glob(".*.tmp"))  # no temp file left behind
    data = load_store(s.dir)
    assert len(data) == 250 and np.all(np.diff(data.t_s) > 0)
    assert data.x.dtype == np.float32 and data.x.shape == (250, 6)
    assert data.label_mps[0] == pytest.approx(5.0)
    # windows never span the bad-fix gap
    ends = data.window_ends(50)
    assert len(ends) == (120 - 49) + (130 - 49)
    for e in ends:
        assert data.t_s[e] - data.t_s[e - 49] == pytest.approx(49 * 0.02)


def test_float16_storage_is_close(tmp_path):
    s = LabelStore(_cfg(tmp_path, chunk_s=10.0))
    rng = np.random.default_rng(3)
    w = rng.normal(size=(100, 3)) * 0.1
    f = rng.normal(size=(100, 3)) + [0, 0, -9.8]
    for i in range(100):
        s.add(i * 0.02, w[i], f[i], 3.0, 0.02, True)
    s.close()
    d = load_store(s.dir)
    assert np.max(np.abs(d.x[:, :3] - w)) < 1e-3 and np.max(np.abs(d.x[:, 3:] - f)) < 1e-2


def test_budget_deletes_the_oldest_chunks(tmp_path):
    s = LabelStore(_cfg(tmp_path, chunk_s=1.0, budget_mb=0.004))  # ~4 kB: a few 50-sample chunks
    _feed(s, 0.0, 50 * 12)
    s.close()
    files = chunk_files(s.dir)
    total = sum(p.stat().st_size for p in files)
    assert s.counters.chunks_deleted > 0
    assert total <= 0.004 * 1024 * 1024
    assert len(files) + s.counters.chunks_deleted == s.counters.chunks_written
    d = load_store(s.dir)
    assert d.t_s[-1] == pytest.approx(50 * 12 * 0.02 - 0.02)  # the newest data survive


def test_torn_and_foreign_files_are_skipped(tmp_path):
    s = LabelStore(_cfg(tmp_path, chunk_s=1.0))
    _feed(s, 0.0, 150)
    s.close()
    files = chunk_files(s.dir)
    raw = files[1].read_bytes()
    files[1].write_bytes(raw[: len(raw) // 2])  # torn write (no atomic rename)
    (s.dir / "labels-9999999999999.npz").write_bytes(b"not a zip")
    (s.dir / "notes.txt").write_text("ignored")
    d = load_store(s.dir)
    assert len(d) == 100
    assert len(d.skipped_files) == 2 and any(files[1].name in m for m in d.skipped_files)
