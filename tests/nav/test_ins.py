"""Strapdown mechanisation (odonetd.nav.ins) against exact references.

- the float helpers equal odonetd.nav.earth;
- at rest (earth rate and gravity only) a perfect IMU keeps the INS still;
- against the simulator's exact trajectory (perfect IMU, turns at up to 0.9 rad/s, climbs): with
  interval-mean samples ("average" convention) the free INS stays within 0.1 m over the 226 s urban
  loop (measured 0.016 m), with instantaneous samples and the trapezoid within 0.5 m (measured 0.18 m);
- the coning correction matters: without it the attitude error under coning motion is larger.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from odonetd.nav import earth, ins
from odonetd.nav.rotation import dcm_to_euler, dcm_to_quat, euler_to_dcm, quat_to_rotvec
from odonetd.sim import GnssConfig, ImuErrors, simulate


@pytest.mark.parametrize("lat_deg,h", [(0.0, 0.0), (40.0, 1600.0), (-67.0, -30.0), (89.0, 9000.0)])
def test_the_earth_model_gives_floats_for_floats_and_arrays_for_arrays(lat_deg, h):
    """One earth model for the per-sample filter (floats, math) and the simulator (arrays, numpy): the
    same figures either way, and the textbook values at the equator and the pole (Groves 2.105-2.106)."""
    lat = math.radians(lat_deg)
    R_M, R_N = earth.radii(lat)
    g = earth.normal_gravity(lat, h)
    assert type(R_M) is float and type(g) is float
    R_M_a, R_N_a = earth.radii(np.array([lat, lat]))
    g_a = earth.normal_gravity(np.array([lat, lat]), np.array([h, h]))
    assert R_M_a.shape == (2,) and R_M_a[0] == pytest.approx(R_M, rel=1e-14) and R_N_a[1] == pytest.approx(R_N, rel=1e-14)
    assert g_a[0] == pytest.approx(g, rel=1e-14)
    assert earth.radii(0.0) == pytest.approx((6335439.327, 6378137.0), abs=1e-3)
    assert earth.normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-10)


def _static_state(lat, C_bn):
    return ins.NavState(0.0, np.array([lat, 0.3, 100.0]), np.zeros(3), dcm_to_quat(C_bn), np.zeros(3), np.zeros(3))


def test_perfect_imu_at_rest_stays_put():
    """Earth rate and normal gravity only: after 10 min at 50 Hz the INS has moved < 1 mm and turned < 1e-6 rad."""
    lat = math.radians(40.0)
    C_bn = euler_to_dcm(np.radians([170.0, 5.0, 40.0]))
    g = earth.normal_gravity(lat, 100.0)
    w_b = C_bn.T @ earth.omega_ie_n(lat)
    f_b = C_bn.T @ np.array([0.0, 0.0, -g])
    st = _static_state(lat, C_bn)
    s0 = ins.ImuSample.of(0.0, w_b, f_b)
    inc = None
    for k in range(1, 30001):
        s1 = ins.ImuSample.of(k * 0.02, w_b, f_b)
        st, inc = ins.propagate(st, s0, s1, inc)
        s0 = s1
    d = earth.llh_to_ned(st.llh, np.array([lat, 0.3, 100.0]))
    assert np.abs(d).max() < 1e-3
    assert np.abs(st.v_n).max() < 1e-5
    assert np.linalg.norm(quat_to_rotvec(dcm_to_quat(st.C_bn @ C_bn.T))) < 1e-6
    assert st.t_s == pytest.approx(600.0)


@pytest.mark.parametrize("convention,bound_m", [("average", 0.1), ("instant", 0.5)])
def test_free_ins_follows_the_simulated_trajectory(convention, bound_m):
    res = simulate("urban_loop", ImuErrors.perfect(), GnssConfig(), mounting=np.radians([180, -5, 95]), rate_hz=50.0, seed=1, convention=convention)
    tr = res.truth
    st = ins.NavState(res.t_s[0], tr.llh[0].copy(), tr.v_n[0].copy(), dcm_to_quat(tr.C_bn[0]), np.zeros(3), np.zeros(3))
    prev = ins.ImuSample.of(res.t_s[0], res.imu.omega_ib_b[0], res.imu.f_ib_b[0])
    inc = None
    worst = 0.0
    for k in range(1, res.t_s.size):
        cur = ins.ImuSample.of(res.t_s[k], res.imu.omega_ib_b[k], res.imu.f_ib_b[k])
        st, inc = ins.propagate(st, prev, cur, inc, average=convention == "average")
        prev = cur
        if k % 500 == 0:
            worst = max(worst, float(np.linalg.norm(earth.llh_to_ned(st.llh, tr.llh[k]))))
    att = np.degrees(np.abs(dcm_to_euler(st.C_bn @ tr.C_bn[-1].T)))
    print(f"\nfree INS, {convention} samples: worst position error {worst:.3f} m, final attitude error {att} deg")
    assert worst < bound_m
    assert att.max() < 0.01


def _coning_attitude_error(coning_correction: bool) -> float:
    """Coning motion: the attitude is C(t) = Exp(alpha (0, cos wt, sin wt)) (a rotation of 1 deg about
    an axis spinning at 2 Hz in the body y-z plane); the body rate is its numerical derivative and
    the angle increments are integrated exactly (Simpson) over each 50 Hz interval."""
    alpha, w, dt, T = math.radians(1.0), 2 * math.pi * 2.0, 0.02, 20.0

    # attitude as a function of time: rotate by alpha about an axis spinning in the y-z plane
    def C_of(t):
        from odonetd.nav.rotation import rotvec_to_dcm

        return rotvec_to_dcm(alpha * np.array([0.0, math.cos(w * t), math.sin(w * t)]))

    # body rate from numerical differentiation of the exact attitude (fine step)
    def omega(t, h=1e-5):
        Cd = (C_of(t + h) - C_of(t - h)) / (2 * h)
        W = C_of(t).T @ Cd
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    # no earth rate: work at the pole with the n-frame rotation removed by feeding it back
    st = ins.NavState(0.0, np.array([0.0, 0.0, 0.0]), np.zeros(3), dcm_to_quat(C_of(0.0)), np.zeros(3), np.zeros(3))
    lat = 0.0
    w_ie_b_n = earth.omega_ie_n(lat)
    n = int(T / dt)
    prev_inc = ins.Increment.zero()
    for k in range(1, n + 1):
        # exact angle increment over the interval (Simpson on the rate), plus the earth rate
        t0, t1 = (k - 1) * dt, k * dt
        C_mid = C_of(0.5 * (t0 + t1))
        d = (omega(t0) + 4 * omega(0.5 * (t0 + t1)) + omega(t1)) * dt / 6.0 + C_mid.T @ w_ie_b_n * dt
        inc = ins.Increment(dt, tuple(d), (0.0, 0.0, 0.0))
        st = ins.mechanise(st, prev_inc if coning_correction else ins.Increment.zero(), inc)
        # keep the position fixed (gravity not fed: only the attitude is of interest)
        st = st.replace(llh=np.array([0.0, 0.0, 0.0]), v_n=np.zeros(3))
        prev_inc = inc
    return float(np.linalg.norm(quat_to_rotvec(dcm_to_quat(st.C_bn @ C_of(n * dt).T))))


def test_coning_correction_reduces_the_coning_error():
    with_c = _coning_attitude_error(True)
    without = _coning_attitude_error(False)
    print(f"\nconing 1 deg at 2 Hz, 50 Hz updates, 20 s: attitude error {math.degrees(with_c):.5f} deg with, {math.degrees(without):.5f} deg without the correction")
    assert with_c < 0.5 * without


def test_increment_conventions():
    a = ins.ImuSample.of(0.0, (0.1, 0.0, 0.0), (1.0, 0.0, 0.0))
    b = ins.ImuSample.of(0.02, (0.3, 0.0, 0.0), (3.0, 0.0, 0.0))
    tr = ins.increment(a, b, np.zeros(3), np.array([0.5, 0.0, 0.0]))
    av = ins.increment(a, b, np.zeros(3), np.zeros(3), average=True)
    assert tr.dtheta[0] == pytest.approx(0.2 * 0.02) and tr.dvel[0] == pytest.approx((2.0 - 0.5) * 0.02)
    assert av.dtheta[0] == pytest.approx(0.3 * 0.02) and av.dvel[0] == pytest.approx(3.0 * 0.02)
    m = a.interpolate(b, 0.005)
    assert m.omega_ib_b[0] == pytest.approx(0.15) and m.t_s == 0.005


def test_the_ned_offset_is_the_ecef_difference_in_the_origins_ned_frame():
    """earth.llh_to_ned (and its one-point float form ned_offset, the GNSS screen's) against the
    ECEF difference rotated by C_ne^T, for points metres to a hundred kilometres apart."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        o = np.array((rng.uniform(-1.4, 1.4), rng.uniform(-3.0, 3.0), rng.uniform(-100.0, 3000.0)))
        p = o + np.array((rng.normal(0.0, 1e-2), rng.normal(0.0, 1e-2), rng.normal(0.0, 100.0))) * rng.choice((1e-4, 1.0))
        want = earth.C_ne(o[0], o[1]).T @ (earth.llh_to_ecef(p) - earth.llh_to_ecef(o))
        assert np.allclose(earth.ned_offset(*p.tolist(), *o.tolist()), want, rtol=1e-12, atol=1e-6)
        assert np.allclose(earth.llh_to_ned(p, o), want, rtol=1e-12, atol=1e-6)
    pts = o + rng.normal(0.0, 1e-4, (4, 3))
    assert earth.llh_to_ned(pts, o).shape == (4, 3)
