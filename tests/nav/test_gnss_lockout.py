"""The GNSS lock-out escape (``gnss`` in ``gating.inflate_kinds``): a filter whose own states went
wrong takes the consistent fixes back; a receiver that jumps further than the filter can drift is
not followed.

The simulated urban loop (consumer MEMS, RTK at 5 Hz, the mounting and lever arms known):

- for 2 s the accelerometer reads 0.5 m/s^2 too much along the car (a shock, a sensor glitch).
  The filter integrates it into a velocity error of about a metre per second, and the 5-sigma
  GNSS gate then refuses the fixes, which are right. With the escape, a run of
  ``gating.soft_after`` rejections grows the refused axis's position variance until the fix fits
  the gate, so the position stays at the fixes (counted ``gate_inflations``) while the velocity
  error decays at the filter's own pace. Without it the position walks away from the fixes until
  the reset to GNSS after ``gating.gnss_reset_after_s``;
- the fixes jump 50 m north for 6 s (as tests/reliability/test_sensor_faults.py): beyond
  ``gating.gnss_escape_max_m``, the jump is not followed;
- the fixes jump 3 m north for 6 s: inside the bound, the escape takes them (as the reset would
  after ``gating.gnss_reset_after_s``): the price of taking back a filter that drifted.
"""

from __future__ import annotations

import numpy as np

from odonetd.nav import earth
from odonetd.nav.config import GatingConfig
from odonetd.nav.navigator import Navigator
from odonetd.sim import GnssConfig, ImuErrors, simulate

from nav_simrun import config_for

ESCAPE = GatingConfig().inflate_kinds  # the default
WITHOUT = tuple(k for k in ESCAPE if k != "gnss")
FAULT_S = (120.0, 122.0)
AFTER_S = 15.0


def _worst_position_error(inflate_kinds: tuple[str, ...], accel_fault: bool, gnss_cfg: GnssConfig) -> tuple[float, dict[str, int]]:
    """(largest horizontal position error in [FAULT_S[0], FAULT_S[1] + AFTER_S), the counters)."""
    res = simulate("urban_loop", ImuErrors.consumer_mems(), gnss_cfg, mounting=np.radians([0.0, 2.0, -3.0]),
                   rate_hz=50.0, seed=5)  # fmt: skip
    nav = Navigator(config_for(res, status="fine", gating=GatingConfig(inflate_kinds=inflate_kinds)))
    t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b.copy(), res.truth.speed_mps
    fault = (t >= FAULT_S[0]) & (t < FAULT_S[1])
    assert v[fault].min() > 1.0  # driving through the fault
    if accel_fault:
        F[fault, 0] += 0.5 * np.sign(res.C_bv[0, 0])  # along the car's forward axis in the body frame
    gi = 0
    worst = 0.0
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        nav.set_stationary(t[k], bool(v[k] < 0.01))
        nav.add_imu(t[k], W[k], F[k])
        if FAULT_S[0] <= t[k] < FAULT_S[1] + AFTER_S:
            e = earth.llh_to_ned(nav.solution.llh, res.truth.llh[k])
            worst = max(worst, float(np.hypot(e[0], e[1])))
        elif t[k] >= FAULT_S[1] + AFTER_S:
            break
    return worst, nav.health.counters


def test_consistent_fixes_keep_the_position_after_the_filter_went_wrong():
    with_escape, c = _worst_position_error(ESCAPE, True, GnssConfig())
    without, c0 = _worst_position_error(WITHOUT, True, GnssConfig())
    print(f"\nlargest position error until {AFTER_S:.0f} s after the accelerometer fault: {with_escape:.2f} m with the "
          f"escape ({c['gate_inflations']} inflations, {c['gnss_resets']} resets), {without:.2f} m without "
          f"({c0['gate_inflations']} inflations, {c0['gnss_resets']} resets)")
    assert "gnss" in ESCAPE  # on by default
    assert c["gate_inflations"] >= 1 and c["gnss_resets"] == 0
    assert c0["gate_inflations"] == 0 and c0["gnss_resets"] >= 1
    assert with_escape <= 1.5
    assert without >= 3.0


def test_a_receiver_that_jumps_is_not_followed_by_the_escape():
    jump = GnssConfig(jumps=((FAULT_S[0], FAULT_S[0] + 6.0, (50.0, 0.0, 0.0)),))
    worst, c = _worst_position_error(ESCAPE, False, jump)
    print(f"\nlargest position error with fixes 50 m off for 6 s, the escape on: {worst:.2f} m "
          f"({c['gate_inflations']} inflations, {c['gnss_steps']} steps)")
    assert GatingConfig().gnss_escape_max_m < 50.0
    assert c["gnss_steps"] >= 1 and c["gate_inflations"] == 0
    assert worst < 1.0


def test_a_jump_inside_the_bound_is_taken_after_the_run():
    jump = GnssConfig(jumps=((FAULT_S[0], FAULT_S[0] + 6.0, (3.0, 0.0, 0.0)),))
    worst, c = _worst_position_error(ESCAPE, False, jump)
    print(f"\nlargest position error with fixes 3 m off for 6 s, the escape on: {worst:.2f} m "
          f"({c['gate_inflations']} inflations, {c['gnss_steps']} steps)")
    assert c["gate_inflations"] >= 1
    assert 2.0 < worst < 4.0
