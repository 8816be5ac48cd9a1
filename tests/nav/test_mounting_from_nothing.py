"""A new box from nothing: the IMU mounted in any orientation, nothing configured, nothing saved.

The navigator must level, head, find the mounting while driving (odonetd.nav.mount_search) and
then use the good fixes: the simulated urban loop (4 min, consumer MEMS, RTK at 5 Hz) with the IMU
upside down and turned as on the gnssimu car, and in two random orientations (seeded). What a user
needs is checked, not what the code happens to reach:

- the mounting found within 1 deg in pitch and heading (the axes the speed and NHC depend on) and
  within 5 deg in roll: roll is taken from the levelled attitude (roads assumed level on average)
  and not refined online, and a consumer MEMS turn-on accelerometer bias of 50 mg alone tilts the
  levelling by 2.9 deg;
- at least 95 % of the fixes taken by the filter (a consistent filter passes nearly all of them);
- the forward speed after the first minute within 0.1 m/s RMS of the truth;
- the mounting status fine within 3 minutes of driving.

On the code before the search existed, the default (identity) mounting of an upside-down IMU
refuses most fixes and gives the speed with the wrong sign: these tests fail there.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from odonetd.nav.config import LeverArmConfig, NavConfig
from odonetlab.nav.mounting import rotation_error
from odonetd.sim import GnssConfig, ImuErrors, simulate

from nav_simrun import rms, run

DEG = math.pi / 180.0


def _random_rotation(seed: int) -> np.ndarray:
    """A rotation drawn uniformly over all orientations (a normalised Gaussian quaternion)."""
    from odonetd.nav.rotation import quat_normalize, quat_to_dcm

    return quat_to_dcm(quat_normalize(np.random.default_rng(seed).normal(size=4)))


ORIENTATIONS = {
    "gnssimu-like, upside down": np.radians([180.0, -6.8, -174.6]),
    "random seed 11": _random_rotation(11),
    "random seed 12": _random_rotation(12),
}


@pytest.mark.parametrize("name", list(ORIENTATIONS))
def test_mounting_found_from_nothing_and_good_fixes_used(name):
    res = simulate("urban_loop", ImuErrors.consumer_mems(), GnssConfig(), mounting=ORIENTATIONS[name], rate_hz=50.0,
                   seed=21, convention="instant")  # fmt: skip
    la = res.lever_arms
    # the installer measured the lever arms; the mounting is left at its default (status none)
    cfg = NavConfig(lever_arms=LeverArmConfig(gnss_antenna_v_m=la.antenna_from_imu_v,
                                              wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))))  # fmt: skip
    r = run(res, cfg)
    nav = r.nav
    err = np.degrees(rotation_error(nav.C_bv, res.C_bv))
    h = nav.health
    status = nav.solution.mounting_status
    used = h["gnss"].accepted / len(res.gnss)
    late = r.t_s > r.t_s[0] + 60.0
    speed_rms = rms(r.speed_err[late])
    print(f"\n{name}: mounting error roll/pitch/yaw {np.round(err, 2)} deg, status {status}, "
          f"fixes used {100 * used:.1f} %, speed rms after 60 s {speed_rms:.3f} m/s")  # fmt: skip
    assert abs(err[1]) < 1.0 and abs(err[2]) < 1.0, f"pitch/yaw mounting error {err[1:]} deg"
    assert abs(err[0]) < 5.0, f"roll mounting error {err[0]} deg"
    assert status in ("coarse", "fine")
    assert used >= 0.95
    assert speed_rms < 0.1
    assert h.counters["mounting_found"] == 1
    ms = nav.milestones
    print(f"milestones (s): {ms}")
    assert ms["mounting_fine"] - ms["heading"] < 180.0, "mounting fine within 3 minutes of driving"


def test_axes_in_words_give_the_rotation():
    from odonetd.nav.mount_search import axes_to_dcm
    from odonetd.nav.rotation import euler_to_dcm

    np.testing.assert_allclose(axes_to_dcm("x forward, z down"), np.eye(3), atol=1e-12)
    # upside down and turned round (gnssimu's nominal 180/0/180)
    np.testing.assert_allclose(axes_to_dcm("x backward, z up"), euler_to_dcm(np.radians([180.0, 0.0, 180.0])), atol=1e-12)
    np.testing.assert_allclose(axes_to_dcm("y forward, z down"), euler_to_dcm(np.radians([0.0, 0.0, -90.0])), atol=1e-12)
    for bad in ("x forward", "x forward, x down", "x forward, y backward", "x ahead, z up"):
        with pytest.raises(ValueError, match="nav.mounting.axes"):
            axes_to_dcm(bad)


def test_axes_in_the_config_are_checked_by_the_loader():
    from odonetd.config import config_from_mapping
    from odonetd.params import ConfigError

    cfg = config_from_mapping({"nav": {"mounting": {"axes": "x backward, z up"}}}, source="box.yaml")
    assert cfg.nav.mounting.axes == "x backward, z up"
    with pytest.raises(ConfigError, match="box.yaml.*axes"):
        config_from_mapping({"nav": {"mounting": {"axes": "x up, z up"}}}, source="box.yaml")


def test_an_outage_that_begins_during_the_search_is_driven_with_the_mounting():
    """The fixes stop 1.5 s before the search would have concluded (5 s of straight driving), for
    60 s. Without NHC and odometers (they wait for the mounting) the consumer MEMS drifts hundreds
    of metres; with the search concluded on what it had when the fixes stopped
    (mounting.search_min_time_at_loss_s), the outage is driven with NHC and a pseudo-odometer.
    Measured: 4.1 m with the rule, 260 m without (the mounting found only 74 s after the loss).
    The simulated network is known to be right (no bias), so it is used although the outage
    begins before its error could be measured (odometer.outage_refuse_unverified off; with it on,
    as shipped, the outage is driven on NHC alone: 46 m)."""
    import dataclasses

    from odonetd.nav.config import MountingConfig, OdometerConfig
    from nav_simrun import horizontal

    res = simulate("urban_loop", ImuErrors.consumer_mems(), GnssConfig(), mounting=ORIENTATIONS["gnssimu-like, upside down"],
                   rate_hz=50.0, seed=21, convention="instant")  # fmt: skip
    la = res.lever_arms

    def cfg(at_loss_s: float) -> NavConfig:
        return NavConfig(lever_arms=LeverArmConfig(gnss_antenna_v_m=la.antenna_from_imu_v,
                                                   wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))),
                         mounting=MountingConfig(search_min_time_at_loss_s=at_loss_s),
                         odometer=OdometerConfig(outage_refuse_unverified=False))  # fmt: skip

    t_coarse = run(res, cfg(2.5)).nav.milestones["mounting_coarse"]  # all fixes: the search concludes by itself
    a, b = t_coarse - 1.5, t_coarse + 58.5
    cut = dataclasses.replace(res, gnss=[f for f in res.gnss if not a <= f.t_s < b])
    out = {}
    for at_loss_s in (2.5, 0.0):
        r = run(cut, cfg(at_loss_s), speed="pseudo", speed_sigma=0.3, speed_noise=0.3)
        inside = (r.t_s >= a) & (r.t_s < b)
        out[at_loss_s] = (r.nav, float(horizontal(r.err_ned[inside]).max()))
    nav, err_m = out[2.5]
    nav0, err0_m = out[0.0]
    print(f"\nmax horizontal error in the outage: {err_m:.2f} m with the rule, {err0_m:.2f} m without")
    assert nav.health.counters["mounting_found_at_gnss_loss"] == 1
    assert nav.milestones["mounting_coarse"] - a < 2.5  # at the GNSS timeout (2 s), not after the outage
    err = np.degrees(rotation_error(nav.C_bv, res.C_bv))
    assert abs(err[1]) < 1.0 and abs(err[2]) < 1.0, err
    assert err_m < 10.0
    assert nav0.health.counters["mounting_found_at_gnss_loss"] == 0 and nav0.milestones["mounting_coarse"] > b
    assert err0_m > 5.0 * err_m
