"""Short IMU gaps in turns: the bridge holds the attitude, so its std must grow with what the car
may have turned meanwhile (``imu.gap_rate_deg_per_s``).

The simulated urban loop (consumer MEMS, RTK at 5 Hz, the mounting and lever arms known), fed to
the Navigator sample by sample, with the IMU silent for 0.25 s every 2 s over 100 s of driving with four turns
(the KITTI logger drops frames so: kitti_0926_0061 has 75 gaps, up to 0.26 s). Each gap longer than
``imu.max_gap_s`` is bridged with the attitude held; in a turn the heading is then off by the turn
rate times the gap. With the attitude's std grown by the default rates the fixes after each gap are
taken; with it held at its value before the gap (rates 0, the code before) the filter, sure of a
wrong heading, refuses more of them.
"""

from __future__ import annotations

import numpy as np

from odonetd.nav.config import ImuNoiseConfig
from odonetd.nav.navigator import Navigator
from odonetd.sim import GnssConfig, ImuErrors, simulate

from nav_simrun import config_for

GAP_S = 0.25
EVERY_S = 2.0
SPAN_S = (40.0, 140.0)


def _run(res, gap_rate: tuple[float, float]) -> tuple[int, int, float]:
    """(fixes taken, fixes sent, worst horizontal speed error) over SPAN_S."""
    nav = Navigator(config_for(res, status="fine", imu=ImuNoiseConfig(gap_rate_deg_per_s=gap_rate)))
    t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
    gi = 0
    worst = 0.0
    taken0 = None
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        in_span = SPAN_S[0] <= t[k] < SPAN_S[1]
        if in_span and (t[k] - SPAN_S[0]) % EVERY_S < GAP_S:
            continue  # the IMU is silent
        if t[k] >= SPAN_S[1]:
            break
        nav.set_stationary(t[k], bool(v[k] < 0.01))
        nav.add_imu(t[k], W[k], F[k])
        if in_span:
            if taken0 is None:
                taken0, g0 = nav.health.updates["gnss"].accepted, gi
            s = nav.speed_solution
            worst = max(worst, abs(s.speed_mps - v[k]))
    return nav.health.updates["gnss"].accepted - taken0, gi - g0, worst


def test_fixes_after_short_gaps_in_turns_are_taken():
    res = simulate("urban_loop", ImuErrors.consumer_mems(), GnssConfig(), mounting=np.radians([0.0, 2.0, -3.0]),
                   rate_hz=50.0, seed=5)  # fmt: skip
    rate = np.degrees(np.linalg.norm(res.imu.omega_ib_b, axis=1))
    span = (res.t_s >= SPAN_S[0]) & (res.t_s < SPAN_S[1])
    assert np.quantile(rate[span], 0.9) > 10.0  # the span turns
    assert ImuNoiseConfig().max_gap_s < GAP_S  # the gaps are bridged, not integrated
    grown = _run(res, ImuNoiseConfig().gap_rate_deg_per_s)
    held = _run(res, (0.0, 0.0))
    print(f"\n{GAP_S} s IMU gaps every {EVERY_S} s in {SPAN_S} s: fixes taken of sent, worst speed error: "
          f"attitude std grown {grown[0]}/{grown[1]}, {grown[2]:.2f} m/s; held {held[0]}/{held[1]}, {held[2]:.2f} m/s")
    assert grown[0] >= 0.85 * grown[1] and grown[2] < held[2]
    assert held[0] < grown[0] - 10
