"""The position error metric of issue 6 on the simulator, where the truth is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odonetlab.evaluation.metrics import (
    MIN_DISTANCE_M,
    comparable,
    antenna_ned,
    distance_travelled,
    horizontal_errors,
    interpolate_track,
    local_ned,
    mode_summary,
    outage_row,
    reduction_pct,
)
from odonetlab.evaluation.schedule import Outage
from odonetd.nav import earth
from odonetd.sim import GnssConfig, ImuErrors, LeverArms, simulate


@pytest.fixture(scope="module")
def sim():
    # a real lever arm (antenna 0.3 m ahead, 0.5 m right, 0.6 m up of the IMU) and a rotated IMU
    return simulate(
        "urban_loop",
        ImuErrors(),
        GnssConfig(sigma_h_m=0.0, sigma_v_m=0.0),
        mounting=np.radians([180.0, 0.0, 90.0]),
        lever_arms=LeverArms((1.2, 0.0, -0.8), (0.3, 0.5, -0.6)),
        t0_s=500.0,
    )


def test_local_ned_agrees_with_the_shared_earth_helper(sim):
    llh = sim.gnss_truth_llh[::50]
    ref = earth.llh_to_ned(llh, llh[0])
    assert np.allclose(local_ned(llh, llh[0]), ref, atol=1e-6)


def test_true_imu_track_through_the_lever_arm_lands_on_the_true_antenna(sim):
    origin = sim.truth.llh[0]
    ned_imu = local_ned(sim.truth.llh, origin)
    ant = antenna_ned(ned_imu, sim.truth.C_bn, sim.C_bv, np.asarray(sim.lever_arms.antenna_from_imu_v))
    t_fix = np.array([f.t_s for f in sim.gnss])
    truth = local_ned(sim.gnss_truth_llh, origin)
    err = horizontal_errors(sim.t_s, ant, t_fix, truth)
    assert np.nanmax(err) < 0.01  # linear interpolation of a 50 Hz track at up to 15 m/s in turns
    # without the lever arm the IMU is off the antenna by the lever's horizontal part (about 0.58 m)
    err_imu = horizontal_errors(sim.t_s, ned_imu, t_fix, truth)
    assert np.nanmedian(err_imu) == pytest.approx(math.hypot(0.3, 0.5), abs=0.05)
    # a per-sample mounting (N, 3, 3) gives the same
    ant2 = antenna_ned(ned_imu, sim.truth.C_bn, np.repeat(sim.C_bv[None], sim.t_s.size, 0), np.asarray(sim.lever_arms.antenna_from_imu_v))
    assert np.allclose(ant, ant2)


def test_known_position_offset_gives_the_known_error(sim):
    origin = sim.gnss_truth_llh[0]
    t_fix = np.array([f.t_s for f in sim.gnss])
    truth = local_ned(sim.gnss_truth_llh, origin)
    # the estimate: truth shifted 3 m north, 4 m east and 7 m down (the height must not count)
    est = truth + np.array([3.0, -4.0, 7.0])
    err = horizontal_errors(t_fix, est, t_fix, truth)
    assert np.allclose(err, 5.0, atol=1e-9)
    # an error growing linearly in an outage: its maximum is at the last fix inside
    out = Outage(1, 0, t_fix[100], t_fix[100] + 60.0)
    drift = np.clip(t_fix - out.start_s, 0.0, None)[:, None] * np.array([0.1, 0.0, 0.0])
    err = horizontal_errors(t_fix, truth + drift, t_fix, truth)
    row = outage_row("sim", out, t_fix, err, sim.t_s, sim.speed_mps, t_fix, np.full(t_fix.size, np.nan))
    last_inside = t_fix[out.contains(t_fix)].max()
    assert row["max_h_err_m"] == pytest.approx(0.1 * (last_inside - out.start_s), abs=1e-9)
    assert row["fixes"] == int(out.contains(t_fix).sum()) == 300


def test_interpolation_does_not_bridge_gaps_or_extrapolate():
    t = np.array([0.0, 1.0, 2.0, 5.0, 6.0])
    p = np.column_stack([t, 2 * t, 0 * t])
    q = interpolate_track(t, p, np.array([-0.5, 0.5, 3.0, 5.5, 6.0, 6.5]), max_gap_s=1.5)
    assert np.isnan(q[0]).all() and np.isnan(q[2]).all() and np.isnan(q[5]).all()
    assert np.allclose(q[1], [0.5, 1.0, 0.0]) and np.allclose(q[3], [5.5, 11.0, 0.0]) and np.allclose(q[4], [6, 12, 0])


def test_distance_bus_speed_and_share_of_distance():
    t_ref = np.arange(0.0, 100.0, 0.1)
    v_ref = np.where(t_ref < 50.0, 0.0, 10.0)
    t_fix = np.arange(0.0, 100.0, 0.2)
    err = np.where(t_fix >= 60.0, 2.0, 0.5)
    t_bus = np.arange(0.0, 100.0, 0.02)
    bus = np.interp(t_bus, t_ref, v_ref) + 0.3  # a constant 0.3 m/s error
    parked = Outage(1, 0, 10.0, 40.0)
    moving = Outage(2, 0, 55.0, 85.0)
    r_p = outage_row("d", parked, t_fix, err, t_ref, v_ref, t_bus, bus)
    r_m = outage_row("d", moving, t_fix, err, t_ref, v_ref, t_bus, bus)
    assert r_p["distance_m"] == pytest.approx(0.0) and r_p["pct_of_distance"] is None
    assert r_m["distance_m"] == pytest.approx(300.0, abs=0.6)
    assert r_m["max_h_err_m"] == 2.0 and r_m["pct_of_distance"] == pytest.approx(100 * 2.0 / r_m["distance_m"])
    assert r_m["bus_speed_rmse"] == pytest.approx(0.3, abs=1e-9) and r_m["bus_speed_samples"] == 1500
    s = mode_summary([r_p, r_m])
    assert set(s) == {"outages", "rms_max_h_err_m", "mean_pct_of_distance", "bus_speed_rmse_in_outages", "outages_used"}
    assert s["rms_max_h_err_m"] == pytest.approx(math.sqrt((0.5**2 + 2.0**2) / 2))
    assert s["mean_pct_of_distance"] == pytest.approx(r_m["pct_of_distance"])  # the parked one is left out
    assert s["bus_speed_rmse_in_outages"] == pytest.approx(0.3, abs=1e-9)
    assert distance_travelled(t_ref, v_ref, 50.0, 50.0 + MIN_DISTANCE_M / 10.0) == pytest.approx(MIN_DISTANCE_M, rel=1e-3)
    # an outage where one mode had no solution is left out of every mode's figures
    none = dict(r_m, max_h_err_m=None)
    use = comparable({"a": [r_p, r_m], "b": [r_p, none]})
    assert use == [True, False]
    s = mode_summary([r_p, r_m], use)
    assert s["rms_max_h_err_m"] == pytest.approx(0.5) and s["outages_used"] == 1 and len(s["outages"]) == 2


def test_reduction_percent():
    assert reduction_pct(12.31, 3.95) == pytest.approx(67.9, abs=0.1)
    assert reduction_pct(None, 1.0) is None and reduction_pct(0.0, 1.0) is None and reduction_pct(2.0, None) is None


def test_checked_truth_leaves_out_gnss_jumps_and_keeps_a_hard_braking():
    """The bus is scored against the reference only where it is a car's speed: a position jump of
    a reference made from RTK positions (a 0.4 s plateau of +4 m/s while parked) is left out with
    the instants beside it, never replaced by an interpolated value; a real braking at 3 m/s^2
    is kept, sample for sample."""
    from odonetlab.evaluation.experiments import checked_truth

    t_ref = np.arange(0.0, 30.0, 0.2)
    # parked, 2 m/s^2 to 12 m/s from 8 s, cruising, braking at 3 m/s^2 from 16 s to a stop at 20 s
    v_ref = np.clip(2.0 * (t_ref - 8.0), 0.0, 12.0) - np.clip(3.0 * (t_ref - 16.0), 0.0, 12.0)
    v_ref[(t_ref >= 4.0) & (t_ref < 4.4)] = 4.0  # one jump while parked
    t_bus = np.arange(0.0, 30.0, 0.02)
    truth = checked_truth(t_ref, v_ref, t_bus)
    as_is = np.interp(t_bus, t_ref, v_ref)
    jump = (t_bus > 3.8) & (t_bus < 4.6)
    assert np.isnan(truth[(t_bus >= 4.0) & (t_bus < 4.4)]).all()
    assert np.isnan(truth[jump]).mean() > 0.7
    kept = ~jump & (t_bus < 29.8)
    assert np.isfinite(truth[kept]).all() and np.array_equal(truth[kept], as_is[kept])
