"""Consistency of the vehicle and sensor simulator (odonetd.sim) with known truth.

The checks use only the simulator's own outputs and the earth model, except the last ones,
which feed noise-free samples to the strapdown INS (odonetd.nav.ins) and require it to follow
the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from odonetd.data.drive import load_drive
from odonetd.gnss.fix import FixType
from odonetd.nav import earth
from odonetd.nav.rotation import dcm_to_quat, euler_to_dcm, quat_to_rotvec
from odonetd.sim import (
    GnssConfig,
    ImuErrors,
    ImuFault,
    Scenario,
    accelerate,
    brake,
    cruise,
    highway,
    hills,
    random_drive,
    simulate,
    stationary,
    stop,
    to_drive_folder,
    turn,
    urban_loop,
)
from odonetd.sim.imu import DEG_PER_SQRT_H, MPS_PER_SQRT_H
from odonetd.sim.trajectory import kinematics

MOUNTINGS_DEG = [(0, 0, 0), (180, 0, 0), (180, 0, 180), (0, 0, 90), (180, 0, 90), (12, -7, 33), (90, 20, -120)]


@pytest.fixture(scope="module")
def urban():
    return simulate(urban_loop(), mounting=np.radians([180, 2, 90]), rate_hz=100, seed=1)


def _llh_integral(t, llh0, v_n):
    """Trapezoid integral of the geodetic rates (lat, lon, h) of a velocity series."""
    lat, h = llh0[0], llh0[2]
    out = [np.asarray(llh0, dtype=float)]
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        v = 0.5 * (v_n[k] + v_n[k - 1])
        R_M, R_N = earth.radii(lat)
        lat_new = out[-1][0] + v[0] / (R_M + h) * dt
        lat_mid = 0.5 * (lat + lat_new)
        R_M, R_N = earth.radii(lat_mid)
        d = np.array([v[0] / (R_M + h), v[1] / ((R_N + h) * np.cos(lat_mid)), -v[2]]) * dt
        out.append(out[-1] + d)
        lat, h = out[-1][0], out[-1][2]
    return np.array(out)


def _metres(llh_a, llh_b):
    """NED offset (m) of ``llh_a`` from nearby ``llh_b`` (rows)."""
    R_M, R_N = earth.radii(llh_b[:, 0])
    h = llh_b[:, 2]
    return np.column_stack(
        [(llh_a[:, 0] - llh_b[:, 0]) * (R_M + h), (llh_a[:, 1] - llh_b[:, 1]) * (R_N + h) * np.cos(llh_b[:, 0]), llh_b[:, 2] - llh_a[:, 2]]
    )


def test_positions_are_the_integral_of_the_velocities(urban):
    tr = urban.truth
    for llh, v in ((tr.llh_axle, tr.v_n_axle), (tr.llh, tr.v_n)):
        integ = _llh_integral(urban.t_s, llh[0], v)
        err = np.linalg.norm(_metres(integ, llh), axis=1)
        assert err.max() < 5e-3, f"position differs from the integrated velocity by {err.max():.4f} m"


def test_velocity_of_the_imu_point_is_the_derivative_of_its_position(urban):
    """The IMU point's position comes from the axle plus the rotated lever arm, its velocity
    from the angular-rate formula: they must agree (central differences, 100 Hz)."""
    tr = urban.truth
    dt = urban.t_s[1] - urban.t_s[0]
    d = _metres(tr.llh[2:], tr.llh[:-2]) / (2 * dt)
    err = np.linalg.norm(d - tr.v_n[1:-1], axis=1)
    assert err.max() < 2e-3, f"IMU-point velocity off its position derivative by {err.max():.4f} m/s"


def test_forward_speed_without_lateral_or_vertical_velocity(urban):
    tr = urban.truth
    kin = kinematics(urban.trajectory, urban.t_s[::10] - urban.t_s[0])  # attitude in the axle's NED
    v_v = np.einsum("nji,nj->ni", kin.C_vn, tr.v_n_axle[::10])
    assert np.abs(v_v[:, 1:]).max() < 1e-9
    np.testing.assert_allclose(v_v[:, 0], tr.speed_mps[::10], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(tr.v_n_axle, axis=1), tr.speed_mps, atol=1e-9)
    assert tr.speed_mps.min() >= 0.0 and 14.9 < tr.speed_mps.max() <= 15.0 + 1e-9
    # the IMU point, ahead of the axle, does slip sideways in turns
    v_imu_v = np.einsum("nji,nj->ni", tr.C_vn, tr.v_n)
    assert np.abs(v_imu_v[:, 1]).max() > 0.1


@pytest.mark.parametrize("mount_deg", MOUNTINGS_DEG)
def test_stationary_specific_force_is_minus_gravity_in_body_axes(mount_deg):
    res = simulate(stationary(20.0, heading_deg=-40.0), mounting=np.radians(mount_deg), rate_hz=50)
    lat, _, h = res.truth.llh[0]
    g = earth.normal_gravity(lat, h)
    C_bv = euler_to_dcm(np.radians(mount_deg))
    C_bn = euler_to_dcm(res.truth.euler_vn[0]) @ C_bv
    np.testing.assert_allclose(res.C_bv, C_bv, atol=1e-12)
    f_expect = C_bn.T @ np.array([0.0, 0.0, -g])
    w_expect = C_bn.T @ earth.omega_ie_n(lat)
    assert np.abs(res.imu.f_ib_b - f_expect).max() < 1e-5
    assert np.abs(res.imu.omega_ib_b - w_expect).max() < 1e-10
    assert abs(np.linalg.norm(res.imu.f_ib_b[0]) - g) < 1e-9
    if mount_deg[0] == 180 and mount_deg[1] == 0:  # upside down: z up sees +g
        assert res.imu.f_ib_b[0, 2] > 9.7


def test_noise_statistics_match_the_configured_densities():
    arw, vrw = 0.5 * DEG_PER_SQRT_H, 0.1 * MPS_PER_SQRT_H
    bg, ba = (0.01, -0.02, 0.005), (0.05, 0.0, -0.1)
    res = simulate(stationary(400.0), ImuErrors(arw_rad_per_sqrt_s=arw, vrw_mps_per_sqrt_s=vrw, gyro_bias_rad_s=bg, accel_bias_mps2=ba), rate_hz=100, seed=5)
    dw = res.imu.omega_ib_b - res.imu.omega_ib_b_true - np.asarray(bg)
    df = res.imu.f_ib_b - res.imu.f_ib_b_true - np.asarray(ba)
    sw, sf = arw / np.sqrt(0.01), vrw / np.sqrt(0.01)
    np.testing.assert_allclose(dw.std(axis=0), sw, rtol=0.03)
    np.testing.assert_allclose(df.std(axis=0), sf, rtol=0.03)
    n = dw.shape[0]
    assert np.all(np.abs(dw.mean(axis=0)) < 4 * sw / np.sqrt(n))
    assert np.all(np.abs(df.mean(axis=0)) < 4 * sf / np.sqrt(n))
    # white: neighbouring samples uncorrelated
    assert abs(np.corrcoef(dw[1:, 0], dw[:-1, 0])[0, 1]) < 0.03
    np.testing.assert_allclose(res.gyro_bias_b, np.tile(bg, (n, 1)))


def test_gauss_markov_bias_has_the_configured_sigma_and_correlation_time():
    sigma, tau = 0.01, 5.0
    res = simulate(stationary(2000.0), ImuErrors(gyro_gm_sigma_rad_s=sigma, gyro_gm_tau_s=tau), rate_hz=20, seed=9)
    b = res.gyro_bias_b
    assert 0.85 * sigma < b.std() < 1.15 * sigma
    lag = int(tau * 20)
    rho = np.mean([np.corrcoef(b[lag:, k], b[:-lag, k])[0, 1] for k in range(3)])
    assert abs(rho - np.exp(-1.0)) < 0.1
    np.testing.assert_allclose(res.imu.omega_ib_b - res.imu.omega_ib_b_true, b, atol=1e-15)


def test_wheel_line_is_a_line_at_k_v_and_2_k_v_on_every_axis():
    """A steady 10 m/s: the measured minus the true samples carry sinusoids at k v and 2 k v with
    the amplitudes of ``with_wheel_line`` (second harmonic 0.7 of the first); nothing at rest."""
    from odonetd.sim.imu import apply_errors

    rate, k = 50.0, 0.55
    t = np.arange(1000) / rate  # 20 s: 5.5 Hz and 11 Hz fall on FFT bins
    err = ImuErrors().with_wheel_line(k)
    zeros = np.zeros((t.size, 3))
    omega, f, _, _ = apply_errors(t, zeros, zeros, err, np.random.default_rng(1), speed_mps=np.full(t.size, 10.0))
    freq = np.fft.rfftfreq(t.size, 1.0 / rate)
    for x, amp in ((f, err.wheel_line_accel_mps2), (omega, err.wheel_line_gyro_rad_s)):
        a = 2.0 * np.abs(np.fft.rfft(x, axis=0)) / t.size  # sinusoid amplitude per bin
        for h, rel in ((1, 1.0), (2, err.wheel_line_second_harmonic)):
            j = int(np.argmin(np.abs(freq - h * k * 10.0)))
            np.testing.assert_allclose(a[j], rel * np.asarray(amp), rtol=1e-6)
        assert a.sum(axis=0).max() < 1.0001 * (1.0 + err.wheel_line_second_harmonic) * max(amp)  # nothing else
    omega0, f0, _, _ = apply_errors(t, zeros, zeros, err, np.random.default_rng(1), speed_mps=np.zeros(t.size))
    assert not omega0.any() and not f0.any()
    with pytest.raises(ValueError, match="wheel_line_accel_mps2"):
        ImuErrors(wheel_line_accel_mps2=(0.1, -0.1, 0.0))


def test_high_passed_vibration_keeps_its_level_and_loses_its_velocity_random_walk():
    """The road vibration as generated (Gauss-Markov, tau 0.05 s) integrates to a velocity random
    walk of sigma sqrt(2 tau) per sqrt(s); through the 1 Hz high-pass the velocity it leaves over
    30 s is a few cm/s, while the rms above the corner stays."""
    from odonetd.sim.imu import apply_errors

    rate, sigma, tau = 50.0, 0.15, 0.05
    t = np.arange(0.0, 3000.0, 1.0 / rate)
    zeros = np.zeros((t.size, 3))
    v10 = np.full(t.size, 10.0)
    out = {}
    for hp in (0.0, 1.0):
        err = ImuErrors(vibration_accel_rms_mps2=sigma, vibration_tau_s=tau, vibration_highpass_hz=hp)
        _, f, _, _ = apply_errors(t, zeros, zeros, err, np.random.default_rng(4), speed_mps=v10)
        dv = np.add.reduceat(f, np.arange(0, t.size, int(30 * rate)), axis=0) / rate  # velocity change per 30 s
        out[hp] = (f.std(), dv.std())
    (rms0, dv0), (rms1, dv1) = out[0.0], out[1.0]
    assert 0.85 * sigma < rms0 < 1.15 * sigma
    assert abs(dv0 - sigma * np.sqrt(2 * tau * 30.0)) < 0.2 * sigma * np.sqrt(2 * tau * 30.0)  # 0.26 m/s
    assert rms1 > 0.7 * rms0 and dv1 < 0.1 * dv0 and dv1 < 0.03, (rms1, dv1)  # 0.133 and 0.013 m/s
    with pytest.raises(ValueError, match="Nyquist"):
        apply_errors(t[:100], zeros[:100], zeros[:100], ImuErrors(vibration_accel_rms_mps2=0.1, vibration_highpass_hz=30.0),
                     np.random.default_rng(0), speed_mps=v10[:100])


def test_faults_scale_quantisation_and_saturation():
    err = ImuErrors(
        gyro_scale=(0.01, 0.0, 0.0),
        accel_lsb_mps2=0.01,
        gyro_range_rad_s=0.2,
        faults=(ImuFault("stuck", "accel", 0, 20.0, 40.0), ImuFault("bias_step", "gyro", 2, 50.0, value=0.05)),
    )
    res = simulate(urban_loop(), err, rate_hz=50, seed=0)
    t, w, f = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    stuck = (t >= 20.0) & (t < 40.0)
    assert np.ptp(f[stuck, 0]) == 0.0 and np.ptp(res.imu.f_ib_b_true[stuck, 0]) > 1.0
    np.testing.assert_allclose(f / 0.01, np.round(f / 0.01), atol=1e-9)
    assert np.abs(w).max() <= 0.2 and np.abs(res.imu.omega_ib_b_true).max() > 0.2
    quiet = (t > 50.0) & (np.abs(res.imu.omega_ib_b_true[:, 2]) < 0.1)
    np.testing.assert_allclose(w[quiet, 2] - res.imu.omega_ib_b_true[quiet, 2], 0.05, atol=1e-12)
    early = (t < 50.0) & (np.abs(res.imu.omega_ib_b_true[:, 0]) < 0.15)
    np.testing.assert_allclose(w[early, 0], 1.01 * res.imu.omega_ib_b_true[early, 0], atol=1e-12)


def test_gnss_outages_noise_and_fix_types():
    cfg = GnssConfig(
        outages=((30.0, 90.0), (150.0, 160.0)),
        fix_segments=((100.0, 120.0, FixType.RTK_FLOAT), (120.0, 130.0, FixType.SINGLE)),
    )
    res = simulate(urban_loop(), gnss_cfg=cfg, rate_hz=50, seed=4)
    t = np.array([fx.t_s for fx in res.gnss])
    assert not np.any((t >= 30.0) & (t < 90.0)) and not np.any((t >= 150.0) & (t < 160.0))
    assert np.allclose(np.diff(t)[np.diff(t) < 1.0], 0.2)
    assert t.size == int(res.t_s[-1] / 0.2) + 1 - 300 - 50
    types = np.array([fx.fix_type for fx in res.gnss])
    assert set(types[(t >= 100) & (t < 120)]) == {FixType.RTK_FLOAT}
    assert set(types[(t >= 120) & (t < 130)]) == {FixType.SINGLE}
    fixed = types == FixType.RTK_FIXED
    e = res.gnss_error_ned_m[fixed]
    assert 0.017 < e[:, :2].std() < 0.023 and 0.025 < e[:, 2].std() < 0.035
    # the planted errors are what separates the fixes from the true antenna positions
    llh = np.array([fx.llh for fx in res.gnss])
    np.testing.assert_allclose(_metres(llh, res.gnss_truth_llh), res.gnss_error_ned_m, atol=1e-4)
    assert all(np.allclose(fx.sd_ned_m, (0.02, 0.02, 0.03)) for fx in np.array(res.gnss)[fixed])
    v = np.array([fx.v_n for fx in res.gnss])
    assert 0.015 < (v - res.gnss_truth_v_n).std() < 0.025


def test_gnss_like_wid_has_no_sd_and_no_velocity_and_jumps_are_planted():
    cfg = GnssConfig.wid_like(jumps=((40.0, 41.0, (1.0, 0.0, 0.5)),))
    res = simulate(urban_loop(), gnss_cfg=cfg, rate_hz=50, seed=4)
    assert all(not fx.has_sd and not fx.has_velocity for fx in res.gnss)
    t = np.array([fx.t_s for fx in res.gnss])
    jump = (t >= 40.0) & (t < 41.0)
    assert np.all(res.gnss_error_ned_m[jump, 0] > 0.9)


def test_antenna_truth_is_the_imu_position_plus_the_lever_arm(urban):
    la = urban.lever_arms
    t = np.array([fx.t_s for fx in urban.gnss])
    k = np.round(t * 100.0).astype(int)  # 5 Hz fixes fall on 100 Hz samples
    assert np.allclose(urban.t_s[k], t)
    off = np.einsum("nij,j->ni", urban.truth.C_vn[k], np.asarray(la.antenna_from_imu_v))
    np.testing.assert_allclose(_metres(urban.gnss_truth_llh, urban.truth.llh[k]), off, atol=1e-6)
    np.testing.assert_allclose(urban.lever_gnss_b, urban.C_bv.T @ np.asarray(la.antenna_from_imu_v))


def test_determinism_with_a_seed():
    err = ImuErrors.consumer_mems()
    a = simulate(hills(), err, GnssConfig(outlier_prob=0.05), seed=11)
    b = simulate(hills(), err, GnssConfig(outlier_prob=0.05), seed=11)
    c = simulate(hills(), err, GnssConfig(outlier_prob=0.05), seed=12)
    np.testing.assert_array_equal(a.imu.f_ib_b, b.imu.f_ib_b)
    np.testing.assert_array_equal(a.imu.omega_ib_b, b.imu.omega_ib_b)
    assert [fx.llh.tolist() for fx in a.gnss] == [fx.llh.tolist() for fx in b.gnss]
    assert not np.array_equal(a.imu.f_ib_b, c.imu.f_ib_b)
    np.testing.assert_array_equal(a.truth.llh, c.truth.llh)  # the truth does not depend on the seed
    d1, d2 = random_drive(3, 300.0), random_drive(3, 300.0)
    assert d1 == d2 and d1 != random_drive(4, 300.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_drives_are_plausible(seed):
    res = simulate(random_drive(seed, 300.0), rate_hz=20, seed=seed)
    tr = res.truth
    assert res.t_s[-1] >= 300.0
    assert tr.speed_mps.max() <= 25.0 + 1e-9 and tr.speed_mps.min() >= 0.0
    assert tr.speed_mps[-1] == 0.0 and tr.speed_mps[0] == 0.0
    f_v = np.einsum("nji,nj->ni", tr.C_vn, np.einsum("nij,nj->ni", tr.C_bn, res.imu.f_ib_b))
    horiz = np.hypot(f_v[:, 0], f_v[:, 1])
    assert horiz.max() < 9.8 * np.sin(np.radians(8.0)) + 6.0  # grade plus at most ~6 m/s^2 dynamics
    assert np.abs(np.degrees(tr.euler_vn[:, 0])).max() < 5.0  # small body roll
    assert np.abs(np.degrees(tr.euler_vn[:, 1])).max() <= 7.0 + 1e-6


def test_scenario_errors_name_the_segment():
    with pytest.raises(ValueError, match="segment 1.*brake first"):
        simulate(Scenario("bad", (accelerate(5.0), stop(3.0))))
    with pytest.raises(ValueError, match="turn needs a speed"):
        simulate(Scenario("bad", (turn(90, radius_m=10.0),)))
    with pytest.raises(ValueError, match="unknown scenario"):
        simulate("nowhere")
    with pytest.raises(ValueError, match="not a rotation"):
        simulate(stationary(5.0), mounting=np.eye(3) * 2)


def test_drive_folder_round_trip(tmp_path, urban):
    path = to_drive_folder(urban, tmp_path / "sim_drive")
    d = load_drive(path)
    np.testing.assert_allclose(d.imu.f_ib_b, urban.imu.f_ib_b, atol=1e-8)
    np.testing.assert_allclose(d.imu.t_s, urban.t_s, atol=1e-6)
    assert d.gnss.t_s.size == len(urban.gnss)
    np.testing.assert_allclose(d.gnss.llh_rad[:, :2], np.array([fx.llh for fx in urban.gnss])[:, :2], atol=1e-11)
    assert np.all(d.gnss.fix == 1)
    np.testing.assert_allclose(d.speed_ref.at(urban.t_s[::37]), urban.truth.speed_mps[::37], atol=0.05)
    np.testing.assert_allclose(np.array(d.meta["sim"]["C_bv"]), urban.C_bv, atol=1e-12)
    assert d.meta["imu_rate_hz"] == 100.0


# ----------------------------------------------------------------------------------------------
# a perfect INS fed perfect samples follows the truth
# ----------------------------------------------------------------------------------------------
def _run_ins(res, average):
    ins = pytest.importorskip("odonetd.nav.ins")
    tr = res.truth
    st = ins.NavState(res.t_s[0], tr.llh[0].copy(), tr.v_n[0].copy(), dcm_to_quat(tr.C_bn[0]), np.zeros(3), np.zeros(3))
    prev = ins.ImuSample.of(res.t_s[0], res.imu.omega_ib_b[0], res.imu.f_ib_b[0])
    inc = None
    pos, vel, att = [], [], []
    step = int(res.rate_hz)
    for k in range(1, res.t_s.size):
        cur = ins.ImuSample.of(res.t_s[k], res.imu.omega_ib_b[k], res.imu.f_ib_b[k])
        st, inc = ins.propagate(st, prev, cur, inc, average=average)
        prev = cur
        if k % step == 0:
            pos.append(_metres(st.llh[None, :], tr.llh[k][None, :])[0])
            vel.append(st.v_n - tr.v_n[k])
            att.append(quat_to_rotvec(dcm_to_quat(st.C_bn @ tr.C_bn[k].T)))
    return np.array(pos), np.array(vel), np.array(att)


@pytest.mark.parametrize(
    "scenario, convention, h_max, v_max, att_max",
    [
        # bounds about twice what was measured over 226-245 s (highway 3.6 mm and 8.7 cm,
        # urban_loop 1.6 cm and 0.20 m, "average" and "instant")
        (highway, "average", 0.01, 1e-4, 1e-6),
        (urban_loop, "average", 0.04, 5e-4, 1e-6),
        (highway, "instant", 0.2, 3e-3, 3e-5),
        (urban_loop, "instant", 0.4, 8e-3, 3e-5),
    ],
)
def test_ins_fed_noise_free_samples_follows_the_truth(scenario, convention, h_max, v_max, att_max):
    res = simulate(scenario(), mounting=np.radians([180, 3, -100]), rate_hz=50, convention=convention)
    pos, vel, att = _run_ins(res, convention == "average")
    horiz = np.hypot(pos[:, 0], pos[:, 1])
    assert res.t_s[-1] > 200.0
    assert horiz.max() < h_max, f"{res.scenario}/{convention}: horizontal error {horiz.max():.4f} m"
    assert np.abs(pos[:, 2]).max() < 0.02
    assert np.linalg.norm(vel, axis=1).max() < v_max
    assert np.linalg.norm(att, axis=1).max() < att_max


def test_ins_error_with_averaged_samples_falls_as_dt_squared():
    """The residual with exact increments is the INS's algorithm error: quadrupling the rate
    divides it by about 16 (a simulator inconsistency would not shrink)."""
    sc = Scenario("turns", (accelerate(8.0, 2.0), turn(90, radius_m=10.0), turn(-90, radius_m=10.0), cruise(5.0), brake(0.0)))
    errs = []
    for rate in (25, 100):
        res = simulate(sc, mounting=np.radians([0, 0, 45]), rate_hz=rate, convention="average")
        pos, _, _ = _run_ins(res, True)
        errs.append(np.hypot(pos[:, 0], pos[:, 1]).max())
    assert errs[1] < errs[0] / 8.0, errs


def test_average_samples_are_interval_means_of_the_instant_values():
    sc = Scenario("short", (accelerate(10.0, 2.5), turn(-60, radius_m=20.0), brake(3.0, 2.0)))
    coarse = simulate(sc, mounting=np.radians([180, 5, 60]), rate_hz=50, convention="average")
    fine = simulate(sc, mounting=np.radians([180, 5, 60]), rate_hz=1000, convention="instant")
    n = coarse.t_s.size - 1
    for a, b in ((coarse.imu.omega_ib_b, fine.imu.omega_ib_b), (coarse.imu.f_ib_b, fine.imu.f_ib_b)):
        seg = b[: 20 * n + 1]
        # trapezoid over each 20 ms interval of the 1 kHz instantaneous values
        trap = (seg[:-1] + seg[1:]).reshape(n, 20, 3).sum(axis=1) / 40.0
        assert np.abs(a[1:] - trap).max() < 1e-5  # the 1 kHz trapezoid itself errs by ~1e-6
    assert np.abs(coarse.imu.f_ib_b[1:] - fine.imu.f_ib_b[20::20][:n]).max() > 1e-3  # they do differ
