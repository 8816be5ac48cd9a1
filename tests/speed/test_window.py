"""The ring window: O(1) push, time-ordered contiguous float32 view, no allocation per sample."""

from __future__ import annotations

import tracemalloc

import numpy as np

from odonetd.speed.window import RingWindow


def test_view_is_the_last_samples_in_time_order():
    w = RingWindow(50, 6)
    rows = np.arange(130 * 6, dtype=np.float32).reshape(130, 6)
    for i, r in enumerate(rows):
        w.push(r)
        assert w.full == (i >= 49)
        if i >= 49:
            v = w.view()
            assert v.shape == (1, 50, 6) and v.dtype == np.float32 and v.flags["C_CONTIGUOUS"]
            assert np.array_equal(v[0], rows[i - 49 : i + 1])


def test_push_parts_equals_push():
    a, b = RingWindow(5, 6), RingWindow(5, 6)
    rng = np.random.default_rng(0)
    for _ in range(12):
        s = rng.normal(size=6).astype(np.float32)
        a.push(s)
        b.push_parts(s[:3], s[3:])
    assert np.array_equal(a.view(), b.view())


def test_reset_and_length():
    w = RingWindow(3, 2)
    for k in range(5):
        w.push(np.full(2, k))
    assert len(w) == 3 and w.full
    w.reset()
    assert len(w) == 0 and not w.full
    for k in range(3):
        w.push(np.full(2, 10 + k))
    assert np.array_equal(w.view()[0, :, 0], [10, 11, 12])


def test_no_allocation_per_sample():
    w = RingWindow(50, 6)
    s = np.ones(6, dtype=np.float32)
    for _ in range(60):
        w.push(s)
        w.view()
    views = {id(w.view())}
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(2000):
        w.push(s)
        views.add(id(w.view()))
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(st.size_diff for st in after.compare_to(before, "filename") if st.size_diff > 0 and str(st.traceback).endswith("odonetd/speed/window.py:0") or "odonetd/speed/window.py" in str(st.traceback))
    assert grown < 1024, f"window.py allocated {grown} bytes over 2000 pushes"
    assert len(views) <= 50  # the views are the precomputed ones
    assert all(np.shares_memory(w.view(), w._buf) for _ in range(3))
