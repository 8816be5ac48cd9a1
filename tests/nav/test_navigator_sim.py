"""The Navigator against the simulator (known truth): the issue's Must-show figures.

Every run uses a consumer-MEMS IMU (odonetd.sim ImuErrors.consumer_mems: ARW 0.3 deg/sqrt(h),
VRW 0.05 m/s/sqrt(h), turn-on biases 0.1-0.25 deg/s and 20-50 mg, bias instability 10 deg/h and
0.5 mg), mounted upside down and yawed (C_bv from Euler 180/-5/95 deg), at 50 Hz, with RTK fixes
at 5 Hz (2 cm horizontal, 3 cm vertical) and the simulator's lever arms. Figures measured on this
machine are in the docstrings (``-s`` prints them).

The stationary hour runs with ``ODONETD_SLOW=1`` (about a minute); a 10-minute version always runs.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from odonetd.gnss.fix import GnssFix
from odonetd.nav import ekf
from odonetd.nav.config import NavConfig
from odonetd.nav.navigator import FusionMode, Navigator, PersistedNavState
from odonetd.nav.rotation import quat_to_rotvec, dcm_to_quat
from odonetd.sim import GnssConfig, ImuErrors, simulate, stationary

from nav_simrun import MOUNT, config_for, horizontal, rms, run

DEG = math.pi / 180.0
ERRORS = ImuErrors.consumer_mems()


@pytest.fixture(scope="module")
def urban():
    return simulate("urban_loop", ERRORS, GnssConfig(), mounting=MOUNT, rate_hz=50.0, seed=2, convention="instant")


@pytest.fixture(scope="module")
def urban_run(urban):
    # mounting given with a 2 deg pitch and 2 deg heading error (vehicle axes): refined online
    cfg = config_for(urban, mount_error_rad=(0.0, 2.0 * DEG, -2.0 * DEG), status="coarse")
    return run(urban, cfg)


# ------------------------------------------------------------------------------ stationary


def _stationary_run(duration_s: float):
    res = simulate(
        stationary(duration_s),
        ERRORS,
        GnssConfig(outages=((10.0, 1e9),)),
        mounting=MOUNT,
        rate_hz=50.0,
        seed=3,
        convention="instant",
    )
    cfg = config_for(res)
    nav = Navigator(cfg)
    t, W, A = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    nav.set_stationary(t[0], True)
    gi = 0
    ref = None
    worst = 0.0
    from odonetd.nav import earth

    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        nav.add_imu(t[k], W[k], A[k])
        if k % 500 == 0 and nav.state is not None and t[k] >= 10.0:
            e = earth.llh_to_ned(nav.state.llh, res.truth.llh[k])
            if ref is None:
                ref = e
            worst = max(worst, float(np.hypot(*(e - ref)[:2])))
    return nav, worst


def _zupt_drift_bound(duration_s: float, cfg: NavConfig) -> float:
    """3-sigma horizontal position drift under ZUPT (derivation in the test docstring)."""
    vrw = ERRORS.vrw_mps_per_sqrt_s  # the simulated IMU's white accelerometer noise
    q_f = (cfg.imu.vrw_mps_per_sqrt_h / 60.0) ** 2  # the filter's
    dt, R = cfg.zupt.interval_s, cfg.zupt.zupt_sigma_mps**2
    P = math.sqrt(q_f * dt * R)  # steady-state velocity variance after a ZUPT (P << R)
    tau = dt * R / P  # time constant of the velocity correction
    sigma_v = vrw * math.sqrt(tau / 2.0)  # OU process driven by the true VRW
    return 3.0 * math.sqrt(2.0) * sigma_v * math.sqrt(2.0 * tau * duration_s)


@pytest.mark.parametrize(
    "duration_s",
    [600.0, pytest.param(3600.0, marks=pytest.mark.skipif(not os.environ.get("ODONETD_SLOW"), reason="set ODONETD_SLOW=1"))],
)
def test_stationary_with_zupt_holds_position(duration_s):
    """Parked for ``duration_s`` at 50 Hz, GNSS only for the first 10 s, ZUPT/ZARU from the detector.

    Bound (derived): between ZUPTs (interval dt = 0.1 s, R = (0.1 m/s)^2) the filter's steady-state
    velocity variance is P = sqrt(q dt R) with its q = VRW^2 (0.3 m/s/sqrt(h)), so a velocity error
    is removed with a time constant tau = dt R / P (about 6 s). The true velocity error is then an
    Ornstein-Uhlenbeck process driven by the simulated VRW (0.05 m/s/sqrt(h)):
    sigma_v = VRW sqrt(tau/2), and its integral, the position error, has variance 2 sigma_v^2 tau T
    per axis. 3 sigma horizontal: 0.55 m for 10 min, 1.34 m for the hour. Measured: 0.006 m for
    10 min (the filter also corrects position through the position-velocity correlation).
    """
    nav, worst = _stationary_run(duration_s)
    bound = _zupt_drift_bound(duration_s, nav.cfg)
    print(f"\nstationary {duration_s:.0f} s: horizontal drift {worst:.4f} m, bound {bound:.3f} m")
    assert worst < bound
    h = nav.health
    assert h["zupt"].accepted > 0.9 * duration_s / nav.cfg.zupt.interval_s
    assert nav.mode is FusionMode.ALIGNING  # never moved: the heading stays unknown


# ------------------------------------------------------------------------- GNSS-aided


def test_gnss_aided_position_error_at_gnss_noise_level(urban, urban_run):
    """All RTK fixes used: after the first 20 s aided, the IMU position error per horizontal axis
    has an RMS below the fixes' own noise (2 cm) and never exceeds 5 sigma of it (10 cm).
    Measured: 1.1 cm RMS per axis, 4.4 cm max."""
    r = urban_run
    sel = r.t_s > r.t_s[0] + 20.0
    e = r.err_ned[sel]
    rms_n, rms_e = rms(e[:, 0]), rms(e[:, 1])
    print(f"\nGNSS-aided urban_loop: RMS N {rms_n:.4f} E {rms_e:.4f} D {rms(e[:, 2]):.4f} m, max horiz {horizontal(e).max():.3f} m")
    sigma = urban.gnss_cfg.sigma_h_m
    assert rms_n < sigma and rms_e < sigma
    assert horizontal(e).max() < 5 * sigma
    assert rms(r.speed_err[sel]) < 0.05


def test_planted_biases_estimated(urban, urban_run):
    """Turn-on biases of 0.1-0.25 deg/s and 20-50 mg are planted; after the 226 s urban loop (with
    its stops and turns) every axis is within 0.01 deg/s (36 deg/h) and 0.02 m/s^2 (2 mg) of the
    planted value, and within 4 sigma of the filter's own covariance.
    Measured: below 0.0003 deg/s and 0.0002 m/s^2."""
    nav = urban_run.nav
    st = nav.state
    k = -1
    eg = st.b_g - urban.gyro_bias_b[k]
    ea = st.b_a - urban.accel_bias_b[k]
    sd = np.sqrt(np.diag(nav.covariance))
    print(f"\nbias errors: gyro {np.degrees(eg)} deg/s (sd {np.degrees(sd[9:12])}), accel {ea} m/s^2 (sd {sd[12:15]})")
    assert np.all(np.abs(eg) < 0.01 * DEG)
    assert np.all(np.abs(ea) < 0.02)
    assert np.all(np.abs(eg) < 4 * sd[9:12]) and np.all(np.abs(ea) < 4 * sd[12:15])
    # the planted biases were far outside these bounds: the test measures estimation
    assert np.all(np.abs(urban.gyro_bias_b[k]) > 0.05 * DEG) and np.all(np.abs(urban.accel_bias_b[k]) > 0.1)


def test_mounting_refined_online(urban, urban_run):
    """Given C_bv with 2 deg pitch and 2 deg heading errors (status coarse), the two online states
    bring both within 0.3 deg of the truth (the error rotation's vehicle y and z components) and
    the status to fine. Measured: below 0.02 deg."""
    nav = urban_run.nav
    err = quat_to_rotvec(dcm_to_quat(nav.C_bv @ urban.C_bv.T))
    sol = nav.solution
    print(f"\nmounting error (roll, pitch, yaw) {np.degrees(err)} deg, sd {np.degrees(sol.mounting_sd_rad)}, {sol.mounting_status}")
    assert abs(err[1]) < 0.3 * DEG and abs(err[2]) < 0.3 * DEG
    assert sol.mounting_status == "fine"


def test_health_reports_gating(urban_run):
    """With correct noise models the GNSS gate (5 sigma, NIS 25) refuses almost nothing: the largest
    GNSS NIS stays below the gate; the NHC components, gated at 3.84, are refused now and then; no reset."""
    h = urban_run.nav.health
    g = h["gnss"]
    frac = g.rejected_components / g.components
    print(f"\nGNSS components rejected {frac:.4f}, test ratio max {g.test_ratio_max:.2f}")
    assert frac < 0.005 and g.test_ratio_max < 1.0
    assert h.counters["gnss_resets"] == 0
    assert h["nhc"].accepted > 1000 and h["zupt"].accepted > 100


# ------------------------------------------------------------------------------ outages


def _drift_bound(snap: dict, cfg: NavConfig, T: float, v_mean: float, odometer: bool) -> float:
    """3-sigma horizontal drift over an outage of T seconds from the filter's covariance at its
    start and the IMU noise (derivation in the test docstring)."""
    P = snap["P"]
    sol = snap["sol"]
    C = sol.C_bn
    v = sol.v_n
    u = np.array([v[0], v[1], 0.0]) / max(math.hypot(v[0], v[1]), 1e-3)  # along-track
    # horizontal acceleration error: [f_n x] phi - C_bn db_a (f_n ~ (0, 0, -g))
    g = 9.81
    J = np.zeros((3, ekf.N))
    J[:, 6:9] = np.array([[0, g, 0], [-g, 0, 0], [0, 0, 0]])
    J[:, 12:15] = -C
    Sa = J @ P @ J.T
    sig_a = math.sqrt(max(u @ Sa @ u, 0.0))
    sig_v = math.sqrt(max(u @ P[3:6, 3:6] @ u, 0.0))
    sig_psi = math.sqrt(P[8, 8])
    sig_bgz = math.sqrt(max(C[2] @ P[9:12, 9:12] @ C[2], 0.0))  # vertical gyro bias in n
    arw = ERRORS.arw_rad_per_sqrt_s
    vrw = ERRORS.vrw_mps_per_sqrt_s
    cross = v_mean * (sig_psi * T + 0.5 * sig_bgz * T * T + arw * T**1.5 / math.sqrt(3.0))
    if odometer:
        # white speed noise sigma_o at rate f integrates to a random walk sigma_o sqrt(T / f)
        along = 0.1 * math.sqrt(T * 0.1) + sig_v * 0.0
    else:
        along = sig_v * T + 0.5 * sig_a * T * T + vrw * T**1.5 / math.sqrt(3.0)
    return 3.0 * math.hypot(along, cross)


@pytest.fixture(scope="module")
def outage_runs():
    a, L = 100.0, 60.0
    res = simulate("urban_loop", ERRORS, GnssConfig(outages=((a, a + L),)), mounting=MOUNT, rate_hz=50.0, seed=4, convention="instant")
    cfg = config_for(res)
    nhc = run(res, cfg, snapshot_at=(a,))
    odo = run(res, cfg, speed="wheel", speed_every=5, speed_sigma=0.1, speed_noise=0.1, snapshot_at=(a,))
    return res, cfg, a, L, nhc, odo


def test_outage_nhc_only_and_odometer_drift_within_derived_bounds(outage_runs):
    """60 s without GNSS in the urban loop (from t = 100 s: turns, a climb, stops, 0-13 m/s).

    Bound (derived from the filter's covariance at the outage start, i.e. from the noise model):
    cross-track error = v (sigma_psi T + sigma_bgz T^2 / 2 + ARW T^1.5 / sqrt(3)) from the heading
    error and the vertical gyro bias; along-track, NHC only: sigma_v T + sigma_a T^2 / 2 +
    VRW T^1.5 / sqrt(3) with sigma_a the along-track acceleration error of tilt and accelerometer
    bias ([f_n x] phi - C_bn db_a); with a wheel speed (0.1 m/s white at 10 Hz) the along-track error
    is its integral, 0.1 sqrt(T / 10 Hz). Each bound is 3 sigma of the root sum square.
    Measured here: NHC only 1.65 m against a bound of 44.7 m (the filter's along-track acceleration
    uncertainty dominates it); wheel odometer 0.30 m against 5.6 m.
    """
    res, cfg, a, L, nhc, odo = outage_runs
    spd = res.truth.speed_mps[int(a * 50) : int((a + L) * 50)]
    v_mean = float(np.mean(spd))
    out = []
    for name, r, is_odo in (("NHC only", nhc, False), ("wheel odometer", odo, True)):
        sel = (r.t_s >= a) & (r.t_s < a + L)
        drift = float(horizontal(r.err_ned[sel]).max())
        bound = _drift_bound(r.snapshots[a], cfg, L, v_mean, is_odo)
        out.append(drift)
        print(f"\n60 s outage, {name}: max horizontal error {drift:.2f} m, derived bound {bound:.2f} m")
        assert drift < bound
    assert out[1] < 0.5 * out[0], "the odometer must clearly reduce the outage drift"


def test_outage_pseudo_odometer_scale_is_held_during_outage(outage_runs):
    """Pseudo-odometer with a 5 % scale error and 0.2 m/s offset (0.3 m/s noise at 10 Hz): scale and
    offset are estimated while GNSS is good (within 3 sigma, +-0.01/0.03, before the outage) and held
    (zero gain, no process noise) during the outage."""
    res, cfg, a, L, _, _ = outage_runs
    nav = Navigator(cfg)
    t, W, A = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    spd = res.truth.speed_mps
    gi = 0
    scale_at = {}
    rng = np.random.default_rng(1)
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        nav.set_stationary(t[k], bool(spd[k] < 0.01))
        if k % 5 == 0:
            nav.add_speed(t[k], 1.05 * spd[k] + 0.2 + rng.normal(0, 0.3), None, "pseudo")
        nav.add_imu(t[k], W[k], A[k])
        for mark in (a - 0.02, a + 10.0, a + L - 0.02):
            if abs(t[k] - mark) < 0.011:
                s = nav.solution
                scale_at[mark] = (s.odo_scale, s.odo_offset_mps, s.odo_scale_sd, s.odo_offset_sd_mps)
    s0, s1, s2 = scale_at[a - 0.02], scale_at[a + 10.0], scale_at[a + L - 0.02]
    print(f"\npseudo-odometer before outage: scale {s0[0]:.4f} +- {s0[2]:.4f}, offset {s0[1]:.3f} +- {s0[3]:.3f}")
    assert abs(s0[0] - 0.05) < 3 * s0[2] + 0.01 and abs(s0[1] - 0.2) < 3 * s0[3] + 0.03
    # held from odometer.hold_after_gnss_s (1 s) after the last fix: not touched, no process noise
    assert s2[0] == s1[0] and s2[1] == s1[1]
    assert s2[2] == pytest.approx(s1[2], rel=1e-9) and s2[3] == pytest.approx(s1[3], rel=1e-9)
    assert abs(s1[0] - s0[0]) < 0.01


# ---------------------------------------------------------------------------- initialisation


def test_powered_on_while_driving_converges():
    """The box starts 40 s into the urban loop, moving at speed, with WID-like fixes (no std, no
    velocity: heading from positions 0.4 s apart): in-motion alignment, then the position error is
    below 0.1 m after 20 s of fixes (measured: aligned after 1 s, 0.03 m)."""
    res = simulate("urban_loop", ERRORS, GnssConfig.wid_like(), mounting=MOUNT, rate_hz=50.0, seed=5, convention="instant")
    r = run(res, config_for(res), start_k=int(40.0 * 50))
    assert r.t_s.size and r.t_s[0] < 46.0, "aligned within a few seconds of driving"
    sel = r.t_s > r.t_s[0] + 20.0
    worst = float(horizontal(r.err_ned[sel]).max())
    print(f"\nstarted while driving: aligned at {r.t_s[0]:.1f} s, max horizontal error after 20 s {worst:.3f} m")
    assert worst < 0.1


def test_late_fixes_are_applied_at_their_time_of_validity(urban):
    """Fixes handed over 0.12 s after their time of validity (receiver latency) give the same
    accuracy as fixes on time (they are applied at their own time via the displacement history)."""
    cfg = config_for(urban)
    late = run(urban, cfg, gnss_delay_s=0.12)
    sel = late.t_s > late.t_s[0] + 20.0
    r_late = rms(horizontal(late.err_ned[sel]))
    print(f"\nfixes 0.12 s late: horizontal RMS {r_late:.4f} m")
    assert r_late < 0.03
    assert late.nav.health.counters["gnss_too_late"] == 0


def test_gnss_jump_is_rejected():
    """A 1.2 m jump of the fixes (north and down) lasting 4 s, like the WID RTK's, is rejected:
    the solution stays within 0.15 m of the truth meanwhile (measured 0.06 m)."""
    res = simulate(
        "urban_loop",
        ERRORS,
        GnssConfig(jumps=((120.0, 124.0, (1.0, 0.0, 0.7)),)),
        mounting=MOUNT,
        rate_hz=50.0,
        seed=6,
        convention="instant",
    )
    r = run(res, config_for(res))
    sel = (r.t_s >= 120.0) & (r.t_s < 124.5)
    worst = float(horizontal(r.err_ned[sel]).max())
    print(f"\nduring a 1.2 m GNSS jump: max horizontal error {worst:.3f} m")
    assert worst < 0.15
    assert r.nav.health.counters["gnss_steps"] >= 1


# ------------------------------------------------------------------------------- interfaces


def test_persisted_state_round_trip_and_restore(urban_run):
    nav = urban_run.nav
    p = nav.persisted()
    d = p.to_dict()
    q = PersistedNavState.from_dict(d)
    assert q == p
    fresh = Navigator(nav.cfg, initial=q)
    p2 = fresh.persisted()
    assert np.allclose(p2.gyro_bias_rad_s, p.gyro_bias_rad_s)
    assert np.allclose(fresh.C_bv, nav.C_bv)
    assert p2.odo_scale == p.odo_scale
    bad = dict(d)
    bad["gyro_bias_rad_s"] = [0.0, float("nan"), 0.0]
    with pytest.raises(ValueError, match="gyro_bias_rad_s"):
        PersistedNavState.from_dict(bad)
    with pytest.raises(ValueError, match="version"):
        PersistedNavState.from_dict({**d, "version": 99})


def test_bad_inputs_are_counted_not_crashing():
    nav = Navigator(NavConfig())
    nav.add_imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8))
    nav.add_imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8))  # repeated time
    nav.add_imu(0.01, (float("nan"), 0.0, 0.0), (0.0, 0.0, -9.8))
    nav.add_gnss(GnssFix(0.0, float("nan"), 0.0, 0.0, np.full(3, 0.1), np.full(3, np.nan)))
    nav.add_speed(0.0, 1.0, -1.0, "wheel")
    with pytest.raises(ValueError, match="source"):
        nav.add_speed(0.0, 1.0, 0.1, "radar")  # type: ignore[arg-type]
    c = nav.health.counters
    assert c["imu_out_of_order"] == 1 and c["imu_bad"] == 1 and c["gnss_bad"] == 1 and c["speed_bad"] == 1
    with pytest.raises(ValueError, match="rotation"):
        nav.set_mounting(np.eye(3) * 2.0, "coarse")


def test_config_builds_from_a_mapping_and_refuses_unknown_keys():
    from odonetd.params import ConfigError, build

    cfg = build(NavConfig, {"nhc": {"sigma_mps": 0.2}, "gnss": {"fix_types": ["rtk_fixed"]}}, source="nav.yaml")
    assert cfg.nhc.sigma_mps == 0.2 and cfg.gnss.fix_types == ("rtk_fixed",)
    with pytest.raises(ConfigError, match="nhc.sigmaa"):
        build(NavConfig, {"nhc": {"sigmaa": 0.2}}, source="nav.yaml")
    with pytest.raises(ValueError, match="fix_types"):
        Navigator(build(NavConfig, {"gnss": {"fix_types": ["rtk_fixd"]}}))


@pytest.mark.parametrize("measure", [True, False])
def test_a_stationary_start_measures_the_gyro_bias_over_a_saved_one(measure):
    """A box restarted from a state file whose gyro bias is wrong (the last drive's estimate, and a
    MEMS gyro's bias moves between power-ups), parked: with ``init.measure_over_restored`` the
    levelling window's mean rate replaces it; without, the saved bias is where the filter starts."""
    import dataclasses

    from odonetd.nav.config import InitConfig

    res = simulate(stationary(6.0), ERRORS, GnssConfig(), mounting=MOUNT, rate_hz=50.0, seed=4, convention="instant")
    cfg = dataclasses.replace(config_for(res), init=InitConfig(measure_over_restored=measure))
    wrong = np.radians([0.3, -0.2, 0.25])  # deg/s: far beyond this IMU's planted bias
    saved = dataclasses.replace(Navigator(cfg).persisted(), gyro_bias_rad_s=tuple(wrong), gyro_bias_sd_rad_s=1e-4)
    nav = Navigator(cfg, initial=saved)
    t, W, A = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    nav.set_stationary(t[0], True)
    gi, k0 = 0, None
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        nav.add_imu(t[k], W[k], A[k])
        if nav.state is not None:
            k0 = k
            break
    assert k0 is not None and nav.mode is FusionMode.ALIGNING
    planted = res.imu.gyro_bias_b[k0]
    err_planted, err_saved = np.abs(nav.state.b_g - planted).max(), np.abs(nav.state.b_g - wrong).max()
    sd_bg = np.sqrt(np.diag(nav.covariance)[9:12])
    if measure:  # the mean rate of a 1 s window (ARW and the earth rate's projection): within 0.05 deg/s
        assert err_planted < math.radians(0.05) < err_saved, (np.degrees(planted), np.degrees(nav.state.b_g))
        # with the measurement's own std, not the saved estimate's (2 x 1e-4 rad/s, floored by the GM sigma)
        assert np.all(sd_bg > 3e-4) and np.all(sd_bg <= math.radians(NavConfig().imu.gyro_bias_init_sd_deg_per_s))
    else:
        assert err_saved < 1e-9
        assert np.all(sd_bg < 3e-4)  # the saved estimate and its (restored) confidence


def test_a_configured_mounting_std_replaces_the_status_default():
    from odonetd.params import ConfigError, build

    by_status = Navigator(build(NavConfig, {"mounting": {"status": "coarse"}})).persisted().mounting_sd_rad
    assert np.allclose(np.degrees(by_status), NavConfig().mounting.init_sd_coarse_deg)
    cfg = build(NavConfig, {"mounting": {"status": "coarse", "sd_deg": [0.4, 0.7]}})
    assert np.allclose(np.degrees(Navigator(cfg).persisted().mounting_sd_rad), [0.4, 0.7])
    # a mounting given at construction (an estimator's) brings its own std, not the config's
    assert np.allclose(np.degrees(Navigator(cfg, C_bv=np.eye(3), mounting_status="fine").persisted().mounting_sd_rad),
                       NavConfig().mounting.init_sd_fine_deg)  # fmt: skip
    with pytest.raises(ConfigError, match=r"mounting.sd_deg\[1\]"):
        build(NavConfig, {"mounting": {"sd_deg": [0.4, -1.0]}}, source="nav.yaml")


@pytest.mark.parametrize("at_once", [True, False])
def test_a_wheel_line_speed_far_from_an_overconfident_filter(outage_runs, at_once):
    """In the outage a pseudo-odometer 1 m/s too high (its sigma 0.3 claims better) has pulled the
    filter's speed off; then the wheel line's right speed comes, once. The line is validated before
    it reaches the filter (gating.inflate_at_once_kinds): its first rejection already grows the
    velocity variances and it is taken. Without that it is refused (a lone measurement never makes
    the soft_after run of rejections) and the filter stays off."""
    import dataclasses

    res, cfg, a, L, _, _ = outage_runs
    gating = dataclasses.replace(cfg.gating, inflate_at_once_kinds=("wheel_line",) if at_once else ())
    nav = Navigator(dataclasses.replace(cfg, gating=gating))
    t, W, A = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    spd = res.truth.speed_mps
    t_line = a + 30.0
    gi, err_before, err_after = 0, None, None
    for k in range(t.size):
        if t[k] > t_line + 1.0:
            break
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        nav.set_stationary(t[k], bool(spd[k] < 0.01))
        if k % 5 == 0 and t[k] < t_line:
            nav.add_speed(t[k], spd[k] + (1.0 if t[k] >= a else 0.0), 0.3, "pseudo")
        if abs(t[k] - t_line) < 0.01:
            err_before = nav.solution.speed_mps - spd[k]
            nav.add_speed(t[k], float(spd[k]), 0.15, "wheel_line")
        nav.add_imu(t[k], W[k], A[k])
        if err_before is not None and err_after is None:
            err_after = nav.solution.speed_mps - spd[k]
    h = nav.health
    print(f"\nat once {at_once}: speed error before the line {err_before:+.2f} m/s, after {err_after:+.2f}; "
          f"line accepted {h['wheel_line'].accepted}, inflations {h.counters['gate_inflations']}")
    assert err_before > 0.5  # the pseudo-odometer pulled the filter off
    if at_once:
        assert h.counters["gate_inflations"] == 1 and abs(err_after) < 0.3
    else:
        assert h["wheel_line"].accepted == 0 and err_after > 0.5
