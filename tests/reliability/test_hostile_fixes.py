"""The navigator's forward-axis search (odonetd.nav.mount_search, run while the mounting is not
known) fed one non-finite epoch of the filter's velocity, as a diverged filter gives it.

Found reading the navigator for what hostile inputs could reach (no input of
tests/reliability/test_core_fuzz.py made the filter's velocity non-finite, so the search is fed
here directly): a NaN velocity passes the search's speed test (``nan < min_speed`` is False), its
unit vector of NaN goes into the sums for good, every later epoch then finds no forward sample and
divides by ``sqrt(0)``: ZeroDivisionError at ``spread / math.sqrt(int(fwd.sum()))``, raised from
the navigator's GNSS update on every fix from then on (before the search refused non-finite epochs).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from odonetd.nav.mount_search import ForwardAxisSearch


@pytest.mark.parametrize("bad", [np.array([math.nan, 0.0, 0.0]), np.array([math.inf, 0.0, 0.0])], ids=["nan", "inf"])
def test_a_non_finite_velocity_epoch_is_refused_and_the_search_still_finds_the_axis(bad):
    s = ForwardAxisSearch(min_speed_mps=2.0, max_turn_rad_s=0.2, min_time_s=1.0, max_spread_rad=0.2)
    C_bn = np.eye(3)  # body = NED: the car drives north, its forward axis is the body's x
    found = None
    for k in range(40):
        if k == 3:
            assert s.add(k * 0.2 + 0.1, bad, C_bn, 0.0) is None
        found = s.add(k * 0.2, np.array([10.0, 0.5 * math.sin(k), 0.0]), C_bn, 0.0) or found
    assert found is not None
    assert np.allclose(found.C_bv[0], [1.0, 0.0, 0.0], atol=0.05)
