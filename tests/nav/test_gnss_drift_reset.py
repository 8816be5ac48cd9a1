"""The fixes come back to a filter whose velocity is metres per second off: reset at once.

The simulated urban loop (consumer MEMS, RTK at 5 Hz, the mounting and lever arms known), fed to
the Navigator sample by sample, with a pseudo-odometer reading the true speed. Both inputs stop (a
box whose cables were pulled while the car drove at 8-9 m/s); the IMU comes back, the GNSS 1.5 s later, and
the pseudo-odometer now reads half the speed (a network out of its depth on the restarted window,
sigma 3 m/s as the fault tests' stand-in model). Until the fixes return it drags the bridged,
uncertain velocity to its wrong speed. The
fixes then step away from the prediction by the same velocity error at every fix: three such
steps in a row (``gating.gnss_drift_steps``) reset position and velocity to GNSS, and the speed
is right within 2 s of the first fix. Without the rule (0) the steps are taken as a receiver's
glitch, the fixes left out and gated, and the filter waits for the reset after
``gating.gnss_reset_after_s``.
"""

from __future__ import annotations

import numpy as np

from odonetd.nav.config import GatingConfig
from odonetd.nav.navigator import Navigator
from odonetd.sim import GnssConfig, ImuErrors, simulate

from nav_simrun import config_for

IMU_OFF_S = 3.0
GNSS_LATER_S = 1.5


def _gap_start(res) -> float:
    """The first instant after 60 s where the car, above 8 m/s, speeds up by >= 1 m/s while both
    inputs are off."""
    t, v = res.t_s, res.truth.speed_mps
    n = int(round(IMU_OFF_S * 50))
    k = np.flatnonzero((t[:-n] > 60.0) & (v[n:] - v[:-n] >= 1.0) & (v[:-n] > 8.0))
    assert k.size, "the urban loop has no such speed-up within the gap's length"
    return float(t[k[0]])


def _run(res, drift_steps: int) -> tuple[float, dict]:
    """(worst speed error from 2 s after the first fix back to 6 s after it, the counters)."""
    nav = Navigator(config_for(res, status="fine", gating=GatingConfig(gnss_drift_steps=drift_steps)))
    t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
    t0 = _gap_start(res)
    imu_back, gnss_back = t0 + IMU_OFF_S, t0 + IMU_OFF_S + GNSS_LATER_S
    gi = 0
    worst = 0.0
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            if not t0 <= res.gnss[gi].t_s < gnss_back:
                nav.add_gnss(res.gnss[gi])
            gi += 1
        if t0 <= t[k] < imu_back:
            continue
        nav.set_stationary(t[k], bool(v[k] < 0.01))
        nav.add_imu(t[k], W[k], F[k])
        nav.add_speed(t[k], float(v[k]) * (0.5 if t[k] >= imu_back else 1.0), 3.0, "pseudo")
        if gnss_back + 2.0 <= t[k] < gnss_back + 6.0:
            worst = max(worst, abs(nav.speed_solution.speed_mps - float(v[k])))
        elif t[k] >= gnss_back + 6.0:
            break
    return worst, nav.health.counters


def test_fixes_back_to_a_filter_whose_velocity_is_off_reset_it_at_once():
    res = simulate("urban_loop", ImuErrors.consumer_mems(), GnssConfig(), mounting=np.radians([0.0, 2.0, -3.0]),
                   rate_hz=50.0, seed=5)  # fmt: skip
    assert GatingConfig().gnss_drift_steps == 3
    worst, c = _run(res, 3)
    worst0, c0 = _run(res, 0)
    print(f"\nIMU off {IMU_OFF_S} s, GNSS {GNSS_LATER_S} s longer: worst speed error 2-6 s after the first fix "
          f"{worst:.2f} m/s ({c['gnss_drift_resets']} drift resets), without the rule {worst0:.2f} m/s "
          f"({c0['gnss_steps']} steps, {c0['gnss_resets']} resets)")
    assert c["gnss_drift_resets"] >= 1 and worst < 0.3
    assert c0["gnss_drift_resets"] == 0 and worst0 > 1.0
