"""The network's standstill flag is not used where the network itself is refused (a GNSS outage
with its mean error above ``nav.odometer.outage_refuse_above_mps``)."""

from __future__ import annotations

import numpy as np


def test_a_refused_networks_standstill_flag_is_not_used_in_the_outage():
    """A network 2.5 m/s low (refused in the outage, odometer.outage_refuse_above_mps) that also
    flags standstill for 10 s while the car drives through the outage: its flag is not used there
    (counted once, no ZUPT tried); the same false flag from a detector the navigator has no reason
    to doubt is tried at every ZUPT interval."""
    from odonetd.nav.config import LeverArmConfig, MountingConfig, NavConfig, OdometerConfig
    from odonetd.nav.navigator import Navigator
    from odonetd.nav.rotation import dcm_to_euler
    from odonetd.sim import GnssConfig, ImuErrors, Scenario, accelerate, cruise, simulate, stop, turn

    a, length = 50.0, 30.0
    res = simulate(Scenario("refused", (stop(5.0), accelerate(8.0, 2.0), cruise(20.0), turn(90, radius_m=30.0),
                                        cruise(60.0))),
                   ImuErrors.consumer_mems(), GnssConfig(outages=((a, a + length),)), mounting=np.radians([0.0, 2.0, -3.0]),
                   rate_hz=50.0, seed=7)  # fmt: skip
    la = res.lever_arms
    counters, tried = {}, {}
    for source in ("pseudo", "detector"):
        cfg = NavConfig(
            lever_arms=LeverArmConfig(gnss_antenna_v_m=la.antenna_from_imu_v, wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))),
            mounting=MountingConfig(euler_deg=tuple(np.degrees(dcm_to_euler(res.C_bv))), status="coarse"),
            odometer=OdometerConfig(pseudo_calibration_in_outages="never", calibration_check_lag_s=10.0,
                                    calibration_check_min_s=10.0, outage_error_tau_s=5.0),
        )  # fmt: skip
        nav = Navigator(cfg)
        t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
        gi = 0
        for k in range(t.size):
            while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
                nav.add_gnss(res.gnss[gi])
                gi += 1
            false_still = a + 10.0 <= t[k] < a + 20.0  # driving at 8 m/s, flagged still
            nav.set_stationary(t[k], bool(v[k] < 0.01) or false_still, source)
            if v[k] > 0.01:
                nav.add_speed(t[k], v[k] - 2.5, 1.0, "pseudo")
            nav.add_imu(t[k], W[k], F[k])
        h = nav.health
        counters[source] = h.counters
        tried[source] = h["zupt"].components // 3  # ZUPT updates tried (3 components each)
    c = counters["pseudo"]
    print(f"\nZUPT updates tried: network's flag {tried['pseudo']}, detector's flag {tried['detector']}")
    assert c["pseudo_odo_refused_in_outage"] == 1 and c["zupt_refused_in_outage"] == 1
    assert counters["detector"]["zupt_refused_in_outage"] == 0
    assert tried["detector"] - tried["pseudo"] >= 50  # of the 100 ZUPT intervals of the false 10 s


def test_the_boxs_own_standstill_flags_are_not_used_while_gnss_sees_the_car_moving():
    """A network (or the box's IMU detector, source "imu") that flags standstill for 10 s while the
    car drives at 8 m/s with RTK fixes arriving: its flag is not used (counted once, no ZUPT tried,
    zupt.gnss_moving_speed_mps) and every fix of those 10 s is taken whole; the same false flag
    from an outside detector the navigator has no reason to doubt is tried at every ZUPT interval."""
    from odonetd.nav.config import LeverArmConfig, MountingConfig, NavConfig
    from odonetd.nav.navigator import Navigator
    from odonetd.nav.rotation import dcm_to_euler
    from odonetd.sim import GnssConfig, ImuErrors, Scenario, accelerate, cruise, simulate, stop, turn

    a = 50.0
    res = simulate(Scenario("moving", (stop(5.0), accelerate(8.0, 2.0), cruise(20.0), turn(90, radius_m=30.0), cruise(40.0))),
                   ImuErrors.consumer_mems(), GnssConfig(), mounting=np.radians([0.0, 2.0, -3.0]), rate_hz=50.0, seed=7)  # fmt: skip
    la = res.lever_arms
    counters, tried, whole = {}, {}, {}
    for source in ("pseudo", "imu", "detector"):
        cfg = NavConfig(
            lever_arms=LeverArmConfig(gnss_antenna_v_m=la.antenna_from_imu_v, wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))),
            mounting=MountingConfig(euler_deg=tuple(np.degrees(dcm_to_euler(res.C_bv))), status="coarse"),
        )  # fmt: skip
        nav = Navigator(cfg)
        t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
        gi = 0
        marks = []  # the GNSS update health at the start and at the end of the false standstill
        for k in range(t.size):
            while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
                nav.add_gnss(res.gnss[gi])
                gi += 1
            if len(marks) < 2 and t[k] >= a + 10.0 * len(marks):
                marks.append(nav.health["gnss"])
            false_still = a <= t[k] < a + 10.0
            assert not false_still or v[k] > 7.0
            nav.set_stationary(t[k], bool(v[k] < 0.01) or false_still, source)
            nav.add_imu(t[k], W[k], F[k])
        counters[source] = nav.health.counters
        tried[source] = nav.health["zupt"].components // 3
        whole[source] = ((marks[1].components - marks[0].components) // 3,
                         marks[1].rejected_components - marks[0].rejected_components)
    print(f"\nZUPT updates tried: network's flag {tried['pseudo']}, detector's {tried['detector']}; "
          f"fixes of the false 10 s (fixes, components rejected): {whole['pseudo']} / {whole['detector']}")
    assert counters["pseudo"]["zupt_refused_gnss_moving"] == 1 == counters["imu"]["zupt_refused_gnss_moving"]
    assert tried["imu"] == tried["pseudo"] and whole["imu"] == whole["pseudo"]
    assert counters["detector"]["zupt_refused_gnss_moving"] == 0
    assert tried["detector"] - tried["pseudo"] >= 50  # of the 100 ZUPT intervals of the false 10 s
    assert whole["pseudo"][0] >= 45 and whole["pseudo"][1] == 0  # 5 Hz fixes, every one taken whole
