"""The error-state filter: every Jacobian against finite differences of the nominal model, and the
update's algebra (gating, Joseph form, held states, covariance conditioning)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from odonetd.nav import ekf, ins, updates
from odonetd.nav.earth import omega_ie_n
from odonetd.nav.rotation import euler_to_dcm, euler_to_quat, rotvec_to_dcm

# a nominal state far from any special case: moving, climbing, rolled and pitched, biased
HAT = ins.NavState(
    0.0,
    np.array([math.radians(40.0), math.radians(-105.0), 1600.0]),
    np.array([10.0, -5.0, 0.5]),
    euler_to_quat(np.radians([5.0, -3.0, 120.0])),
    np.array([1e-3, -2e-3, 5e-4]),
    np.array([0.05, -0.02, 0.03]),
)
OMEGA_M = np.array([0.05, -0.03, 0.2])  # raw gyro, rad/s
F_M = np.array([0.8, 0.4, -9.7])  # raw accel, m/s^2
C_BV = euler_to_dcm(np.radians([178.0, -6.8, 175.0]))
LEVER = np.array([-1.2, 0.3, 1.1])
# perturbation per error state (position 10 m: the position couplings are ~1e-6/s)
EPS = np.array([10, 10, 10, 0.1, 0.1, 0.1, 1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4, 1e-2, 1e-2, 1e-2, 1e-3, 1e-2, 1e-3, 1e-3])


def _true(dx: np.ndarray):
    """The true state, mounting, odometer scale and offset whose errors from HAT/C_BV/(s, o) are dx."""
    st = ekf.perturb(HAT, dx)
    C_bv = rotvec_to_dcm(np.array([0.0, dx[17], dx[18]])) @ C_BV
    return st, C_bv, 0.02 - dx[15], 0.1 - dx[16]


def _numeric_H(h) -> np.ndarray:
    """Central differences of h(state, C_bv, s, o) over all 19 error states: H = dh/d(dx)."""
    cols = []
    for j in range(ekf.N):
        dx = np.zeros(ekf.N)
        dx[j] = EPS[j]
        hp = h(*_true(dx))
        hm = h(*_true(-dx))
        # h(hat) - h(true) = H dx, so the true state at +dx lies at h(hat) - H dx
        cols.append((hm - hp) / (2 * EPS[j]))
    return np.column_stack(cols)


def test_perturb_and_error_are_inverse():
    dx = EPS[:15] * np.linspace(-1, 1, 15)
    assert np.allclose(ekf.error(HAT, ekf.perturb(HAT, np.concatenate([dx, np.zeros(4)]))), dx, rtol=1e-6, atol=1e-9)


def test_dynamics_matrix_matches_one_mechanisation_step():
    """Phi from finite differences of ins.propagate equals expm(F dt) (rows of the nav states)."""
    dt = 0.01
    imu0 = ins.ImuSample.of(0.0, OMEGA_M, F_M)
    imu1 = ins.ImuSample.of(dt, OMEGA_M, F_M)
    hat1, _ = ins.propagate(HAT, imu0, imu1)
    Phi = np.zeros((15, 15))
    for j in range(15):
        dx = np.zeros(ekf.N)
        dx[j] = EPS[j]
        e = []
        for sgn in (1, -1):
            tr1, _ = ins.propagate(ekf.perturb(HAT, sgn * dx), imu0, imu1)
            e.append(ekf.error(hat1, tr1))
        Phi[:, j] = (e[0] - e[1]) / (2 * EPS[j])
    F = ekf.dynamics_matrix(HAT.llh[0], HAT.llh[2], HAT.v_n, HAT.C_bn, F_M - HAT.b_a, 3600.0, 3600.0)
    E = scipy.linalg.expm(F * dt)[:15, :15]
    num = (Phi - np.eye(15))[:9] / dt
    ana = (E - np.eye(15))[:9] / dt
    # higher-order terms (F^2 dt / 2, F^3 dt^2 / 6) depend on how the step is discretised: allow them
    second = (np.abs(F @ F) * dt + np.abs(F @ F @ F) * dt * dt)[:9, :15]
    # compare block by block, relative to the block's size (a wrong sign or entry shows as O(1))
    for r in (0, 3, 6):
        for c in (0, 3, 6, 9, 12):
            a, b = num[r : r + 3, c : c + 3], ana[r : r + 3, c : c + 3]
            scale = max(np.abs(b).max(), np.abs(a).max())
            tol2 = second[r : r + 3, c : c + 3].max()
            if scale < 1e-7:  # structurally zero or a gravity-gradient-size term
                assert np.abs(a - b).max() < 2e-8 + tol2, (r, c, a, b)
                continue
            # tolerance: the F(v,r) gravity term lacks dg/dlat (8e-9 /s^2 per m), like KF-GINS
            assert np.abs(a - b).max() <= 2e-3 * scale + 2e-8 + tol2, (r, c, a, b)
            assert np.abs(F[r : r + 3, c : c + 3] - b).max() <= 0.02 * scale + 2e-8 + tol2


def _check(H_num, H_ana, rows=None, atol=1e-7):
    rows = range(H_ana.shape[0]) if rows is None else rows
    for i in rows:
        scale = max(np.abs(H_num[i]).max(), 1.0)
        assert np.allclose(H_num[i], H_ana[i], rtol=0, atol=1e-4 * scale + atol), (i, H_num[i] - H_ana[i])


def test_gnss_position_jacobian():
    llh_meas = HAT.llh + np.array([1e-6, -2e-6, 0.5])
    sd = np.array([0.02, 0.02, 0.04])

    def h(st, C_bv, s, o):
        return updates.gnss_position(st.llh, st.C_bn, C_bv, LEVER, llh_meas, sd)[0]

    y, H, r = updates.gnss_position(HAT.llh, HAT.C_bn, C_BV, LEVER, llh_meas, sd)
    assert np.allclose(r, sd**2)
    _check(_numeric_H(h), H, atol=1e-6)


@pytest.mark.parametrize("lever", [np.zeros(3), LEVER])
def test_gnss_velocity_jacobian(lever):
    v_meas = HAT.v_n + np.array([0.3, -0.2, 0.1])
    sd = np.full(3, 0.05)

    def h(st, C_bv, s, o):
        return updates.gnss_velocity(st.v_n, st.C_bn, C_bv, OMEGA_M - st.b_g, lever, v_meas, sd)[0]

    y, H, r = updates.gnss_velocity(HAT.v_n, HAT.C_bn, C_BV, OMEGA_M - HAT.b_g, lever, v_meas, sd)
    # value: the antenna's velocity v_n + C_bn (omega x l_b) less the measured one
    expect = HAT.v_n + HAT.C_bn @ np.cross(OMEGA_M - HAT.b_g, C_BV.T @ lever) - v_meas
    assert np.allclose(y, expect, atol=1e-12) and np.allclose(r, sd**2)
    _check(_numeric_H(h), H)


@pytest.mark.parametrize("lever", [np.zeros(3), LEVER])
def test_wheel_velocity_jacobian(lever):
    def h(st, C_bv, s, o):
        return updates.wheel_velocity_v(st.v_n, st.C_bn, C_bv, OMEGA_M - st.b_g, lever)[0]

    v_v, H = updates.wheel_velocity_v(HAT.v_n, HAT.C_bn, C_BV, OMEGA_M - HAT.b_g, lever)
    # value: C_bv (C_nb v + omega x l_b) computed directly
    l_b = C_BV.T @ lever
    expect = C_BV @ (HAT.C_bn.T @ HAT.v_n + np.cross(OMEGA_M - HAT.b_g, l_b))
    assert np.allclose(v_v, expect, atol=1e-12)
    _check(_numeric_H(h), H)


def test_pseudo_odometer_and_nhc_jacobians():
    s_hat, o_hat = 0.02, 0.1

    def v(st, C_bv):
        return updates.wheel_velocity_v(st.v_n, st.C_bn, C_bv, OMEGA_M - st.b_g, LEVER)

    def h_pseudo(st, C_bv, s, o):
        v_v, Hv = v(st, C_bv)
        return updates.pseudo_odometer(v_v, Hv, s, o, 0.0, 0.3)[0]

    v_v, Hv = v(HAT, C_BV)
    y, H, r = updates.pseudo_odometer(v_v, Hv, s_hat, o_hat, 7.0, 0.3)
    assert y[0] == pytest.approx((1 + s_hat) * v_v[0] + o_hat - 7.0)
    assert r[0] == pytest.approx(0.09)
    _check(_numeric_H(h_pseudo), H)

    y, H, r = updates.nhc(v_v, Hv, 0.1)
    assert np.allclose(y, v_v[1:3]) and np.allclose(r, 0.01)
    assert np.allclose(H, Hv[1:3])

    y, H, r = updates.wheel_odometer(v_v, Hv, 7.0, 0.1)
    assert y[0] == pytest.approx(v_v[0] - 7.0) and np.allclose(H, Hv[0:1])


def test_zupt_and_zaru_jacobians():
    w_ie = omega_ie_n(HAT.llh[0])

    def h_zaru(st, C_bv, s, o):
        return updates.zaru(OMEGA_M - st.b_g, st.C_bn, w_ie, 1e-3)[0]

    def h_zupt(st, C_bv, s, o):
        return updates.zupt(st.v_n, 0.1)[0]

    _check(_numeric_H(h_zaru), updates.zaru(OMEGA_M - HAT.b_g, HAT.C_bn, w_ie, 1e-3)[1], atol=1e-9)
    _check(_numeric_H(h_zupt), updates.zupt(HAT.v_n, 0.1)[1])


def _random_spd(n, rng):
    A = rng.normal(size=(n, n))
    return A @ A.T / n + np.eye(n) * 1e-3


def test_update_matches_textbook_kalman_and_stays_symmetric_pd():
    rng = np.random.default_rng(3)
    P0 = _random_spd(ekf.N, rng)
    f = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    H = rng.normal(size=(3, ekf.N))
    r = np.array([0.1, 0.2, 0.3])
    y = np.array([0.1, -0.2, 0.05])
    dx, nis, acc = f.update(y, H, r, gate=1e9)
    S = H @ P0 @ H.T + np.diag(r)
    K = P0 @ H.T @ np.linalg.inv(S)
    assert np.allclose(dx, K @ y)
    assert np.allclose(f.P, P0 - K @ S @ K.T, atol=1e-10)
    assert np.allclose(f.P, f.P.T)
    np.linalg.cholesky(f.P)
    assert np.allclose(nis, y**2 / np.diag(S))


def test_gate_rejects_only_the_outlying_component():
    P0 = np.eye(ekf.N) * 0.01
    f = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    y, H, r = updates.zupt(np.array([0.05, 3.0, -0.02]), 0.1)  # east velocity 3 m/s: an outlier
    dx, nis, acc = f.update(y, H, r, gate=3.84)
    assert acc.tolist() == [True, False, True]
    assert nis[1] == pytest.approx(9.0 / 0.02)
    assert dx[4] == 0.0 and dx[3] != 0.0 and dx[5] != 0.0
    assert f.P[4, 4] == pytest.approx(0.01)  # the rejected component left its state alone
    # all rejected: no correction and P unchanged
    f2 = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    dx, nis, acc = f2.update(np.array([5.0]), H[1:2], np.array([0.01]), gate=3.84)
    assert dx is None and not acc.any() and np.array_equal(f2.P, P0)


def test_held_states_keep_their_estimate_and_covariance():
    rng = np.random.default_rng(4)
    P0 = _random_spd(ekf.N, rng)
    f = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    held = np.zeros(ekf.N, dtype=bool)
    held[15:19] = True
    H = rng.normal(size=(2, ekf.N))
    dx, _, _ = f.update(np.array([0.3, -0.1]), H, np.array([0.05, 0.05]), gate=1e9, held=held)
    assert np.all(dx[15:19] == 0.0)
    assert np.allclose(f.P[15:19, 15:19], P0[15:19, 15:19])
    np.linalg.cholesky(f.P)
    # a consider update still shrinks the other states' uncertainty, but less than a full update
    g = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    g.update(np.array([0.3, -0.1]), H, np.array([0.05, 0.05]), gate=1e9)
    assert np.trace(g.P[:15, :15]) <= np.trace(f.P[:15, :15]) <= np.trace(P0[:15, :15])


@pytest.mark.parametrize("m", [1, 2, 3])
def test_update_equals_the_joseph_product_form_with_held_states(m):
    """The update's expanded Joseph form is A P A^T + K R K^T (A = I - K H) for the gain with
    the held rows zeroed, to rounding, and symmetric to the bit."""
    rng = np.random.default_rng(10 + m)
    P0 = _random_spd(ekf.N, rng)
    held = np.zeros(ekf.N, dtype=bool)
    held[15:19] = True
    H = rng.normal(size=(m, ekf.N))
    r = rng.uniform(0.05, 0.5, m)
    y = rng.normal(size=m) * 0.1
    f = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    dx, _, _ = f.update(y, H, r, gate=1e9, held=held)
    S = H @ P0 @ H.T + np.diag(r)
    K = P0 @ H.T @ np.linalg.inv(S)
    K[held] = 0.0
    A = np.eye(ekf.N) - K @ H
    assert np.allclose(dx, K @ y, rtol=1e-12, atol=1e-15)
    assert np.allclose(f.P, A @ P0 @ A.T + (K * r) @ K.T, rtol=1e-12, atol=1e-14)
    assert np.array_equal(f.P, f.P.T)


def test_predict_is_phi_p_phi_t_plus_q():
    rng = np.random.default_rng(5)
    P0 = _random_spd(ekf.N, rng)
    q = np.linspace(1e-6, 1e-5, ekf.N)
    f = ekf.Ekf(P0, q, 3600, 3600)
    dt = 0.02
    f.predict(HAT.llh[0], HAT.llh[2], HAT.v_n, HAT.C_bn, F_M, dt)
    F = ekf.dynamics_matrix(HAT.llh[0], HAT.llh[2], HAT.v_n, HAT.C_bn, F_M, 3600, 3600)
    Phi = np.eye(ekf.N) + F * dt + (F * dt) @ (F * dt) / 2
    assert np.allclose(f.P, Phi @ P0 @ Phi.T + np.diag(q * dt), rtol=1e-12, atol=1e-14)
    assert f.propagations == 1


def test_a_lazy_propagation_is_one_step_over_the_pending_interval_with_the_mean_specific_force():
    """Five 20 ms samples with propagate_interval_s = 0.1: nothing is propagated until the fifth (P_lagged still
    P0), or until something reads P; then one step of 0.1 s with the mean specific force."""
    rng = np.random.default_rng(6)
    P0 = _random_spd(ekf.N, rng)
    q = np.linspace(1e-6, 1e-5, ekf.N)
    f_b = [np.asarray(F_M) + rng.normal(size=3) * 0.5 for _ in range(5)]
    args = (HAT.llh[0], HAT.llh[2], HAT.v_n, HAT.C_bn)
    lazy = ekf.Ekf(P0, q, 3600, 3600, propagate_interval_s=0.1)
    for k in range(4):
        lazy.predict(*args, f_b[k], 0.02, q)
    assert lazy.propagations == 0 and np.array_equal(lazy.P_lagged, 0.5 * (P0 + P0.T))
    lazy.predict(*args, f_b[4], 0.02, q)
    assert lazy.propagations == 1
    once = ekf.Ekf(P0, q, 3600, 3600)
    once.predict(*args, np.mean(f_b, axis=0), 0.1, q)
    assert np.allclose(lazy.P_lagged, once.P, rtol=1e-12, atol=1e-15)
    # reading P propagates what is pending; a change of the noise densities propagates the old first
    lazy.predict(*args, f_b[0], 0.02, q)
    P_read = lazy.P
    assert lazy.propagations == 2 and P_read is lazy.P_lagged
    q2 = q * 2.0
    lazy.predict(*args, f_b[0], 0.02, q)
    lazy.predict(*args, f_b[0], 0.02, q2)
    assert lazy.propagations == 3  # the first with q, the second pending with q2


def test_condition_repairs_an_indefinite_covariance():
    P = np.eye(ekf.N)
    P[0, 1] = P[1, 0] = 2.0  # not positive definite
    P[5, 5] = -1e-3  # negative variance
    f = ekf.Ekf(P, np.zeros(ekf.N), 3600, 3600, min_variance=1e-12)
    assert f.condition(full_check=True)
    np.linalg.cholesky(f.P)
    assert f.repairs == 1
    assert np.all(np.diag(f.P) >= 1e-12)
    g = ekf.Ekf(np.eye(ekf.N), np.zeros(ekf.N), 3600, 3600)
    g.P[3, 3] = np.nan
    with pytest.raises(FloatingPointError):
        g.condition(full_check=False)


def test_a_measurement_standing_for_n_is_n_of_the_same_value_gated_as_one():
    """``r / n`` with ``r_gate = r`` (a network speed every n-th sample, Navigator.add_speed) is the
    same value applied n times with ``r``, each innovation after the last correction; its NIS is one
    measurement's, so an innovation one speed's error explains passes though ``r / n`` alone would
    refuse it."""
    rng = np.random.default_rng(7)
    P0 = _random_spd(ekf.N, rng) * 0.01
    h = rng.normal(size=ekf.N)
    r, n, y = 0.5, 5, 0.3
    one = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    dx1, nis1, acc1 = one.update(np.array([y]), h[None], np.array([r / n]), gate=1e9, r_gate=np.array([r]))
    seq = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600)
    total, y_k = np.zeros(ekf.N), y
    for _ in range(n):
        dx, _, _ = seq.update(np.array([y_k]), h[None], np.array([r]), gate=1e9)
        total += dx
        y_k -= h @ dx  # the innovation after the closed-loop correction
    assert np.allclose(one.P, seq.P, rtol=1e-10, atol=1e-14) and np.allclose(dx1, total, rtol=1e-10, atol=1e-14)
    hph = h @ P0 @ h
    assert nis1[0] == pytest.approx(y * y / (hph + r))
    gate = 3.84
    y_edge = 0.95 * np.sqrt(gate * (hph + r))
    assert (hph + r) / (hph + r / n) > 1.2  # r dominates: r / n alone would refuse y_edge
    _, _, as_one = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600).update(np.array([y_edge]), h[None], np.array([r / n]), gate,
                                                                  r_gate=np.array([r]))
    _, _, alone = ekf.Ekf(P0, np.zeros(ekf.N), 3600, 3600).update(np.array([y_edge]), h[None], np.array([r / n]), gate)
    assert as_one.tolist() == [True] and alone.tolist() == [False]


def test_add_speed_refuses_a_count_of_samples_that_is_not_a_positive_integer():
    from odonetd.nav.navigator import Navigator

    nav = Navigator()
    for bad in (0, -1, 2.5, "5"):
        with pytest.raises(ValueError, match=f"add_speed: samples {bad!r} is not an integer >= 1"):
            nav.add_speed(1.0, 3.0, 0.5, "pseudo", bad)
    nav.add_speed(1.0, 3.0, 0.5, "pseudo", 5)  # queued
