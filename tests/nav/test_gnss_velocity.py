"""A bridged IMU gap that the fixes recover from, with and without the receiver's velocity as a measurement.

The simulated urban loop (consumer MEMS, RTK at 5 Hz with velocity, the mounting and lever arms
known), fed to the Navigator sample by sample:

- the IMU falls silent for 1.6 s while the car changes speed (a logger's gap, as on the KITTI
  drives): the bridge holds the velocity, so it is off by what the car did meanwhile. The fixes
  after the gap must be taken again at once (not left out as a GNSS glitch for seconds) and the
  speed be right within a second with the bridge's velocity variance (``imu.gap_accel_mps2`` 2 m/s^2),
  with and without the velocity update (``gnss.velocity``, off by default; docs/results.md says
  why), and with either that variance or the reset that follows fixes stepping along one line
  (``gating.gnss_drift_steps``: the filter's velocity off) alone. Without both (the code before)
  the fixes are refused or the speed is wrong.
"""

from __future__ import annotations

import numpy as np

from odonetd.nav.config import GatingConfig, GnssUpdateConfig, ImuNoiseConfig
from odonetd.nav.navigator import Navigator
from odonetd.sim import GnssConfig, ImuErrors, simulate

from nav_simrun import config_for

GAP_S = 1.6


def _sim():
    return simulate("urban_loop", ImuErrors.consumer_mems(), GnssConfig(), mounting=np.radians([0.0, 2.0, -3.0]),
                    rate_hz=50.0, seed=5)  # fmt: skip


def _gap_start(res) -> float:
    """The first instant after 60 s where the speed changes by >= 2 m/s over the gap, while driving."""
    t, v = res.t_s, res.truth.speed_mps
    n = int(round(GAP_S * 50))
    dv = np.abs(v[n:] - v[:-n])
    k = np.flatnonzero((t[:-n] > 60.0) & (dv >= 2.0) & (v[:-n] > 2.0))
    assert k.size, "the urban loop has no speed change of 2 m/s within the gap's length"
    return float(t[k[0]])


def _run(res, velocity: bool, gap_accel: float, gap: tuple[float, float] | None, drift_steps: int = 3):
    """(navigator, times, forward speed error per sample, GNSS fixes taken so far), GNSS fed at
    its time of validity."""
    imu = ImuNoiseConfig(gap_accel_mps2=gap_accel)
    nav = Navigator(config_for(res, status="fine", gnss=GnssUpdateConfig(velocity=velocity), imu=imu,
                               gating=GatingConfig(gnss_drift_steps=drift_steps)))
    t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
    gi = 0
    ts, err, accepted = [], [], []
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        if gap is not None and gap[0] <= t[k] < gap[1]:
            continue  # the IMU is silent (the fixes are queued until it is back)
        nav.set_stationary(t[k], bool(v[k] < 0.01))
        nav.add_imu(t[k], W[k], F[k])
        s = nav.speed_solution
        if s is not None and s.initialised:
            ts.append(t[k])
            err.append(s.speed_mps - v[k])
            accepted.append(nav.health.updates["gnss"].accepted)
    return nav, np.array(ts), np.array(err), np.array(accepted)


def test_the_fixes_after_a_bridged_imu_gap_are_taken_at_once():
    res = _sim()
    t_gap = _gap_start(res)
    gap = (t_gap, t_gap + GAP_S)
    figures = {}
    assert ImuNoiseConfig().gap_accel_mps2 == 2.0 and not GnssUpdateConfig().velocity  # as shipped
    assert GatingConfig().gnss_drift_steps == 3
    variants = (("now", False, 2.0, 3), ("with the velocity", True, 2.0, 3), ("the variance alone", False, 2.0, 0),
                ("the drift reset alone", False, 0.0, 3), ("before", False, 0.0, 0))
    for label, velocity, accel, drift in variants:
        nav, t, err, acc = _run(res, velocity, accel, gap, drift)
        after = (t >= gap[1]) & (t < gap[1] + 3.0)
        taken = int(acc[after][-1] - acc[after][0])  # fixes taken in the 3 s after the gap (15 sent)
        settled = (t >= gap[1] + 1.0) & (t < gap[1] + 3.0)
        worst = float(np.max(np.abs(err[settled])))
        figures[label] = (taken, worst, nav.health.counters["gnss_steps"])
    print(f"\nIMU gap of {GAP_S} s at {t_gap:.1f} s: fixes taken in the 3 s after it, worst speed error 1-3 s "
          f"after it, GNSS steps: {figures}")
    for label in ("now", "with the velocity", "the variance alone", "the drift reset alone"):
        taken, worst, _ = figures[label]
        assert taken >= 13 and worst < 0.3, (label, figures[label])
    taken0, worst0, _ = figures["before"]
    assert taken0 < 13 or worst0 >= 0.3  # the code before: a lock-out or a wrong speed after the gap
