"""Offline estimation of the IMU mounting (IMU body b to vehicle v = forward-right-down).

The full rotation ``C_bv`` (``x_v = C_bv @ x_b``) is found from a recorded drive, whatever the
sensor's orientation (upside down, on its side, turned), by matching window-averaged IMU
vectors to what the vehicle must have felt:

1. The IMU is boxcar-averaged over a window ``T`` (1 s) centred on a uniform epoch grid (every
   0.2 s). The gyro is corrected by its median over the stationary samples (IMU detector
   :func:`stationary_mask` and GNSS speed < 0.3 m/s; this also removes the earth rate).
2. From the GNSS velocity (receiver velocity, or :func:`gnss_velocity` from positions): the
   speed ``V`` and its rate over the same window, and the road grade ``theta`` (velocity
   averaged over 3 s). The course is NOT used: its noise and the antenna's side slip in turns
   would turn the heading.
3. Model (vehicle frame, rigid body, non-holonomic at the rear axle, Groves 5.54):
   ``f_v = [dV/dt + g sin(theta) - (r^2 + q^2) l, V r + r_dot l, -g cos(theta) - V q]`` rotated
   by a body roll ``phi = -k V r`` (leaning out of turns), and
   ``omega_v = [-psi_dot sin(theta), theta_dot, r]`` (psi_dot = r / cos(theta)), where the yaw
   and pitch rates ``r, q`` are the gyro's, taken about the current estimate of the vehicle
   axes, and ``l`` is the IMU's distance ahead of the rear axle.
4. Robust Gauss-Newton (residuals above 4 sigma dropped, sigmas re-estimated) for the rotation,
   an accelerometer bias (prior 0.3 m/s^2), ``k`` (prior 0.005 +- 0.003 rad per m/s^2) and
   ``l`` (prior 1 +- 2 m), over the epochs faster than 2 m/s. The gyro's turn axis fixes the
   down axis (gravity alone cannot tell tilt from an accelerometer bias).
5. The heading about the down axis is then re-estimated from the **high-passed** horizontal
   specific force (model and measurement minus their 20 s moving means; closed-form 2-D
   Procrustes), because slowly varying road camber against road grade mimics a heading error
   (2 deg of camber on a 4 deg grade look like 30 deg), and the tilt refitted with it held;
   twice. What is left is braking, accelerating and turning (``V r``), which also fixes the
   sign of the forward axis: the vehicle is assumed to drive forwards most of the time
   (reversing epochs are rejected as outliers).

Assumptions and limits: roads level in roll on average (a mean camber or a persistent lean
shows as mounting roll; roll is the weakest angle, fixed by the gyro's turn axis, which needs
left and right turns); mostly forward driving; GNSS and IMU clocks aligned to a few
hundredths of a second; a drive with few turns and accelerations gives a large heading sigma
(reported). ``sigma_rad`` is statistical (white residuals, inflated for the window overlap).

:func:`stationary_mask` is the IMU-only zero-velocity detector used here and by the
evaluation's NHC mode.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from odonetd.nav import earth, standstill_detector
from odonetd.nav.rotation import dcm_to_euler, dcm_to_quat, euler_to_dcm, quat_to_rotvec, rotvec_to_dcm, wahba

Array = np.ndarray

# Stationary detector defaults, chosen on the real drives (figures in tests/nav/test_mounting.py):
# engine vibration (WID: 0.5 m/s^2 rms at idle, more than while driving) is removed by a 0.25 s
# boxcar; what is left at a standstill is about 0.02 m/s^2 and 0.0007 rad/s rms over 1 s, while
# driving gives at least 0.06 m/s^2 and 0.003 rad/s almost always.
# the daemon's detector's values (its streaming form, odonetd/nav/standstill_detector.py)
STATIONARY_LOWPASS_S = standstill_detector.LOWPASS_S
STATIONARY_WINDOW_S = standstill_detector.WINDOW_S
STATIONARY_ACCEL_STD_MPS2 = standstill_detector.ACCEL_STD_MAX_MPS2
STATIONARY_GYRO_STD_RAD_S = standstill_detector.GYRO_STD_MAX_RAD_S

# Body roll of a car per m/s^2 of lateral acceleration: typically 3-7 deg/g (0.005-0.012 rad per
# m/s^2). Prior mean of the estimator's body-roll coefficient; its sigma is an argument.
BODY_ROLL_PRIOR = 0.005


# --------------------------------------------------------------------------------------------
# zero-velocity detection
# --------------------------------------------------------------------------------------------
def _moving_mean(x: Array, t: Array, half_s: float) -> Array:
    """Mean of ``x`` over the samples within ``half_s`` of each sample (centred window)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    lo = np.searchsorted(t, t - half_s, side="left")
    hi = np.searchsorted(t, t + half_s, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def _moving_std3(x: Array, t: Array, half_s: float) -> Array:
    """sqrt(trace of the covariance) of the (N, 3) rows within ``half_s`` of each sample."""
    var = np.zeros(t.size)
    for k in range(3):
        m = _moving_mean(x[:, k], t, half_s)
        var += _moving_mean(x[:, k] * x[:, k], t, half_s) - m * m
    return np.sqrt(np.maximum(var, 0.0))


def stationary_mask(
    t_s: Array,
    omega_ib_b: Array,
    f_ib_b: Array,
    window_s: float = STATIONARY_WINDOW_S,
    accel_std_max_mps2: float = STATIONARY_ACCEL_STD_MPS2,
    gyro_std_max_rad_s: float = STATIONARY_GYRO_STD_RAD_S,
    lowpass_s: float = STATIONARY_LOWPASS_S,
) -> Array:
    """IMU-only zero-velocity detector: True where the vehicle is judged stationary.

    The specific force and the angular rate are low-passed by a centred boxcar of ``lowpass_s``
    (this removes engine vibration and sensor white noise, which at idle can exceed what is
    seen while driving); a sample is stationary when, over a centred window of ``window_s``, the
    rms deviation (square root of the trace of the covariance) of the low-passed specific force
    is below ``accel_std_max_mps2`` and that of the low-passed angular rate is below
    ``gyro_std_max_rad_s``. Uses no GNSS and no model. Works in any sensor orientation.
    Limits: a very slow creep (< 0.3 m/s) on a smooth road can pass as stationary.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega_ib_b, dtype=float)
    f = np.asarray(f_ib_b, dtype=float)
    if not (t.ndim == 1 and w.shape == (t.size, 3) and f.shape == (t.size, 3)):
        raise ValueError(f"stationary_mask: shapes t {t.shape}, omega {w.shape}, f {f.shape} do not match (N,), (N,3), (N,3)")
    if t.size == 0:
        return np.zeros(0, dtype=bool)
    lp = 0.5 * lowpass_s
    f_lp = np.column_stack([_moving_mean(f[:, k], t, lp) for k in range(3)])
    w_lp = np.column_stack([_moving_mean(w[:, k], t, lp) for k in range(3)])
    half = 0.5 * window_s
    return (_moving_std3(f_lp, t, half) < accel_std_max_mps2) & (_moving_std3(w_lp, t, half) < gyro_std_max_rad_s)


# --------------------------------------------------------------------------------------------
# GNSS velocity
# --------------------------------------------------------------------------------------------
def _llh_to_ned_many(llh: Array, llh0: Array) -> Array:
    lat, lon, h = llh[:, 0], llh[:, 1], llh[:, 2]
    _, R_N = earth.radii(lat)
    r = np.column_stack(
        [(R_N + h) * np.cos(lat) * np.cos(lon), (R_N + h) * np.cos(lat) * np.sin(lon), (R_N * (1 - earth.E2) + h) * np.sin(lat)]
    )
    r0 = earth.llh_to_ecef(np.asarray(llh0, dtype=float))
    return (r - r0) @ earth.C_ne(llh0[0], llh0[1])


def gnss_velocity(
    t_s: Array,
    llh: Array,
    v_n: Array | None = None,
    max_accel_mps2: float = 8.0,
    half_span_s: float = 0.4,
    max_gap_s: float = 1.5,
    invalidate_near_rejected: bool = False,
) -> tuple[Array, Array]:
    """NED velocity at the fix times ``t_s`` and a validity mask.

    Where the receiver's velocity ``v_n`` is finite it is used as is. Elsewhere it comes from
    the positions. Position jumps are removed first: fixes are
    dropped, worst first, while some fix implies an acceleration (from the differences to its
    neighbours) above ``max_accel_mps2``. The velocity is then the slope at ``t`` of a quadratic
    fitted to the kept fixes within ``t +- half_span_s`` (exact for a constant acceleration),
    refitted once without the fixes more than max(3 sigma, 5 cm) off the curve. Invalid where
    the kept fixes leave a gap longer than ``max_gap_s`` in the span, and, with
    ``invalidate_near_rejected``, within ``half_span_s`` of a rejected fix (safer at the edges of
    a position offset lasting seconds, but it discards much of the noisier WID drives).
    """
    t = np.asarray(t_s, dtype=float)
    llh = np.asarray(llh, dtype=float)
    n = t.size
    if llh.shape != (n, 3):
        raise ValueError(f"gnss_velocity: llh shape {llh.shape} does not match {n} times")
    out = np.full((n, 3), np.nan)
    have = np.zeros(n, dtype=bool)
    if v_n is not None:
        v_n = np.asarray(v_n, dtype=float)
        if v_n.shape != (n, 3):
            raise ValueError(f"gnss_velocity: v_n shape {v_n.shape} does not match {n} times")
        have = np.all(np.isfinite(v_n), axis=1)
        out[have] = v_n[have]
    if have.all() or n < 3:
        return out, have
    finite = np.all(np.isfinite(llh), axis=1)
    p = np.full((n, 3), np.nan)
    p[finite] = _llh_to_ned_many(llh[finite], llh[np.flatnonzero(finite)[0]])
    keep = finite.copy()
    # iterative rejection of fixes that imply impossible accelerations (jumps)
    for _ in range(n):
        idx = np.flatnonzero(keep)
        if idx.size < 3:
            break
        tk, pk = t[idx], p[idx]
        dt = np.diff(tk)
        vm = np.diff(pk, axis=0) / dt[:, None]
        tm = 0.5 * (tk[1:] + tk[:-1])
        # acceleration at the interior fixes (use at least 0.2 s spacing so irregular stamps are not noise)
        acc = np.linalg.norm(np.diff(vm, axis=0), axis=1) / np.maximum(np.diff(tm), 0.2)
        # a position noise of ~1 cm at 0.2 s gives ~0.5 m/s^2: the bound is well above it
        worst = int(np.argmax(acc))
        if acc[worst] <= max_accel_mps2:
            break
        # of the fix and its two neighbours, drop the one farthest from the line through the others
        cands = [c for c in (worst, worst + 1, worst + 2) if 0 < c < idx.size - 1]
        dev = []
        for c in cands:
            a, b = idx[c - 1], idx[c + 1]
            s = (t[idx[c]] - t[a]) / (t[b] - t[a])
            dev.append(np.linalg.norm(p[idx[c]] - (p[a] + s * (p[b] - p[a]))))
        keep[idx[cands[int(np.argmax(dev))]]] = False
    # local quadratic regression (linear with fewer than 5 fixes) over t +- half_span_s of the
    # kept fixes; the slope at t is the velocity. A second pass drops fixes more than
    # max(3 sigma, 5 cm) off the curve.
    idx = np.flatnonzero(keep)
    tk, pk = t[idx], p[idx]
    rejected_t = t[finite & ~keep]
    lo = np.searchsorted(tk, t - half_span_s, side="left")
    hi = np.searchsorted(tk, t + half_span_s, side="right")
    v = np.full((n, 3), np.nan)
    ok = np.zeros(n, dtype=bool)
    for j in np.flatnonzero(~have):
        a, b = lo[j], hi[j]
        if b - a < 3:
            continue
        if invalidate_near_rejected and rejected_t.size and np.min(np.abs(rejected_t - t[j])) <= half_span_s:
            continue
        tt = tk[a:b] - t[j]
        pp = pk[a:b]
        if tt[-1] - tt[0] < half_span_s or np.max(np.diff(np.concatenate([[-half_span_s], tt, [half_span_s]]))) > max_gap_s:
            continue
        sel = np.ones(tt.size, dtype=bool)
        coef = np.zeros((3, 3))
        for _ in range(2):
            deg = 2 if sel.sum() >= 5 else 1
            A = np.vander(tt, deg + 1, increasing=True)
            coef[: deg + 1], *_ = np.linalg.lstsq(A[sel], pp[sel], rcond=None)
            coef[deg + 1 :] = 0.0
            res = np.linalg.norm(pp - np.vander(tt, 3, increasing=True) @ coef, axis=1)
            sig = 1.4826 * np.median(res[sel])
            new_sel = res < max(3.0 * sig, 0.05)
            if new_sel.sum() < 3 or np.array_equal(new_sel, sel):
                break
            sel = new_sel
        v[j] = coef[1]
        ok[j] = True
    fill = ~have
    out[fill] = v[fill]
    valid = have | (fill & ok)
    out[~valid] = np.nan
    return out, valid


# --------------------------------------------------------------------------------------------
# mounting
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MountingEstimate:
    C_bv: Array  # (3, 3) x_v = C_bv x_b
    euler_bv: Array  # (3,) roll, pitch, yaw of the IMU in the vehicle frame (rad), C_bv = euler_to_dcm(euler_bv)
    sigma_rad: Array  # (3,) 1-sigma of the rotation error about the vehicle x (roll), y (pitch), z (yaw) axes
    residual_rms_mps2: float  # rms specific-force residual |f_v - C f_b| of the used epochs
    n_used: int  # epochs used (specific-force observations)
    method: str
    lever_x_m: float  # IMU's forward distance from the non-holonomic (rear-axle) point, estimated or given
    gyro_bias_b: Array  # (3,) gyro mean over the stationary periods (nan when none)
    n_stationary: int  # IMU samples judged stationary
    accel_bias_b: Array  # (3,) accelerometer bias estimated with the rotation (zeros when not estimated)
    body_roll_rad_per_mps2: float  # estimated lean of the body per m/s^2 of lateral acceleration

    @property
    def euler_bv_deg(self) -> Array:
        return np.degrees(self.euler_bv)


def rotation_error(C_est: Array, C_true: Array) -> Array:
    """Small rotation ``d`` (rad, vehicle axes) with ``C_est = exp([d x]) C_true``: components
    are the roll, pitch and yaw mounting errors."""
    return quat_to_rotvec(dcm_to_quat(np.asarray(C_est) @ np.asarray(C_true).T))


def _cum_integral(t: Array, x: Array) -> Array:
    """Cumulative trapezoid integral of (N, k) samples."""
    inc = 0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None]
    return np.vstack([np.zeros((1, x.shape[1])), np.cumsum(inc, axis=0)])


def _window_mean(t: Array, cum: Array, tc: Array, half: float) -> Array:
    lo = np.column_stack([np.interp(tc - half, t, cum[:, k]) for k in range(cum.shape[1])])
    hi = np.column_stack([np.interp(tc + half, t, cum[:, k]) for k in range(cum.shape[1])])
    return (hi - lo) / (2.0 * half)


@dataclass(frozen=True)
class _Epochs:
    """Window-averaged observations at the used epochs."""

    t: Array  # (N,) epoch times
    f_b: Array  # (N, 3) mean specific force, IMU axes
    w_b: Array  # (N, 3) mean angular rate (stationary gyro mean removed)
    w_b_dot: Array  # (N, 3) angular acceleration (difference of window means at t +- T/2)
    speed: Array  # (N,) GNSS ground speed (3-D) at the centre
    speed_dot: Array  # (N,) its rate over the window
    theta: Array  # (N,) road grade from the GNSS velocity (smoothed)
    theta_dot: Array  # (N,)
    g: float


def _model(ep: _Epochs, C: Array, lever_x: float, k_roll: float) -> tuple[Array, Array]:
    """Vehicle-frame specific force and angular rate predicted for the epochs.

    The yaw and pitch rates ``r``, ``q`` about the vehicle's down and right axes come from the
    gyro through the current ``C`` (so GNSS course noise does not enter), the speed and its rate
    from GNSS. At a point ``lever_x`` ahead of the non-holonomic rear axle (rigid body,
    ``a = dv/dt + omega x v`` in the vehicle frame): ``f = [dV/dt - (r^2 + q^2) lever_x +
    g sin(theta), V r + r_dot lever_x, -g cos(theta) - V q - q_dot lever_x]`` rotated
    by the body roll ``phi = -k_roll * V r`` (leaning out of turns); the angular rate is
    ``[-psi_dot sin(theta), theta_dot cos(phi) + psi_dot sin(phi) cos(theta), ...]`` with
    ``psi_dot = r / cos(theta)``: only its components off the down axis constrain ``C``.
    """
    wv = ep.w_b @ C.T
    wv_dot = ep.w_b_dot @ C.T
    ct, st = np.cos(ep.theta), np.sin(ep.theta)
    q = wv[:, 1]
    r = wv[:, 2]
    q_dot = wv_dot[:, 1]
    r_dot = wv_dot[:, 2]
    V = ep.speed
    phi = -k_roll * V * r
    cph, sph = np.cos(phi), np.sin(phi)
    # omega x v: [0, V r, -V q] (turn and crest/dip centripetal terms), plus the lever's
    # omega_dot x l and omega x (omega x l) for l = [lever_x, 0, 0]
    fx = ep.speed_dot - (r * r + q * q) * lever_x + ep.g * st
    fy0 = V * r + r_dot * lever_x
    fz0 = -ep.g * ct - V * q - q_dot * lever_x
    # rotate (0, fy0, fz0) by the roll: f_v = R_x(phi)^T f_level
    f_v = np.column_stack([fx, cph * fy0 + sph * fz0, -sph * fy0 + cph * fz0])
    psid = r / np.maximum(ct, 0.5)
    w_model = np.column_stack([-psid * st, ep.theta_dot * cph + psid * sph * ct, r])
    return f_v, w_model


@dataclass(frozen=True)
class _Fit:
    C: Array
    accel_bias: Array
    k_roll: float
    lever_x: float
    sig_f: float
    sig_w: float
    use_f: Array
    use_w: Array
    rf: Array
    cov: Array  # covariance of (d_x, d_y, d_z, b_x, b_y, b_z, k_roll, lever_x)


def _skew_rows(v: Array) -> Array:
    """(N, 3, 3) skew matrices of the rows of ``v``."""
    z = np.zeros(v.shape[0])
    return np.stack(
        [np.column_stack([z, -v[:, 2], v[:, 1]]), np.column_stack([v[:, 2], z, -v[:, 0]]), np.column_stack([-v[:, 1], v[:, 0], z])],
        axis=1,
    )


def _initial_rotation(ep: _Epochs) -> Array:
    """Down axis from the mean specific force, then heading by Wahba on the level model."""
    down_b = -ep.f_b.mean(axis=0)
    down_b /= np.linalg.norm(down_b)
    r = ep.w_b @ down_b
    f_v = np.column_stack([ep.speed_dot + ep.g * np.sin(ep.theta), ep.speed * r, -ep.g * np.cos(ep.theta)])
    w_v = np.column_stack([np.zeros_like(r), np.zeros_like(r), r])
    return wahba(f_v.T @ ep.f_b / 0.2**2 + w_v.T @ ep.w_b / 0.01**2)


def _solve(
    ep: _Epochs,
    sig_ba: float,
    sig_k: float,
    lever_x0: float,
    sig_lx: float,
    iters: int = 6,
    init: _Fit | None = None,
    fix_heading: bool = False,
) -> _Fit:
    """Robust Gauss-Newton on ``r_f = f_v(C, k, lx) - C (f_b - b)`` and
    ``r_w = w_v(C, k) - C w_b`` for the rotation (``C <- exp([d x]) C``), the accelerometer
    bias ``b``, the body-roll coefficient ``k`` and the IMU's lever ``lx`` ahead of the rear
    axle, each with a Gaussian prior (sigma 0 = held at 0 / ``lever_x0``). The model's
    dependence on ``C`` (through the yaw rate) is iterated as a fixed point. ``init`` starts
    from a previous fit; ``fix_heading`` holds the rotation about the vehicle's down axis."""
    n = ep.f_b.shape[0]
    if init is None:
        k_roll, lx = BODY_ROLL_PRIOR if sig_k > 0 else 0.0, float(lever_x0)
        C = _initial_rotation(ep)
        b = np.zeros(3)
        sig_f, sig_w = 0.2, 0.01
    else:
        k_roll, lx, C, b, sig_f, sig_w = init.k_roll, init.lever_x, init.C, init.accel_bias, init.sig_f, init.sig_w
    free = np.array([True, True, not fix_heading] + [sig_ba > 0] * 3 + [sig_k > 0, sig_lx > 0])
    prior_sig = np.array([np.inf] * 3 + [sig_ba] * 3 + [sig_k, sig_lx])
    use_f = np.ones(n, dtype=bool)
    use_w = use_f.copy()
    clip = 4.0 * 1.73  # reject residual norms above 4 sigma per component
    H = np.eye(int(free.sum()))
    for _ in range(iters):
        for _ in range(3):  # Gauss-Newton steps at fixed weights and selection
            f_v, w_v = _model(ep, C, lx, k_roll)
            fc = (ep.f_b - b) @ C.T
            wc = ep.w_b @ C.T
            Jf = np.zeros((n, 3, 8))
            Jw = np.zeros((n, 3, 8))
            Jf[:, :, 0:3] = _skew_rows(fc)
            Jw[:, :, 0:3] = _skew_rows(wc)
            Jf[:, :, 3:6] = C[None, :, :]
            eps_k, eps_l = 1e-4, 1e-3
            fk, wk = _model(ep, C, lx, k_roll + eps_k)
            fl, wl = _model(ep, C, lx + eps_l, k_roll)
            Jf[:, :, 6] = (fk - f_v) / eps_k
            Jw[:, :, 6] = (wk - w_v) / eps_k
            Jf[:, :, 7] = (fl - f_v) / eps_l
            Jw[:, :, 7] = (wl - w_v) / eps_l
            J = np.concatenate([Jf[use_f].reshape(-1, 8) / sig_f, Jw[use_w].reshape(-1, 8) / sig_w])[:, free]
            res = np.concatenate([(f_v - fc)[use_f].ravel() / sig_f, (w_v - wc)[use_w].ravel() / sig_w])
            H = J.T @ J
            g = J.T @ res
            state = np.array([0.0, 0.0, 0.0, *b, k_roll - BODY_ROLL_PRIOR, lx - lever_x0])[free]
            ps = prior_sig[free]
            H += np.diag(np.where(np.isfinite(ps), 1.0 / ps**2, 0.0))
            g += np.where(np.isfinite(ps), state / ps**2, 0.0)
            x = np.zeros(8)
            x[free] = -np.linalg.solve(H, g)
            C = rotvec_to_dcm(x[:3]) @ C
            b = b + x[3:6]
            k_roll += x[6]
            lx += x[7]
        f_v, w_v = _model(ep, C, lx, k_roll)
        rf = np.linalg.norm(f_v - (ep.f_b - b) @ C.T, axis=1)
        rw = np.linalg.norm(w_v - ep.w_b @ C.T, axis=1)
        # robust sigma per component (the median of a chi(3) variable is about 1.54 sigma)
        sig_f = max(float(np.median(rf[use_f])) / 1.54, 1e-3)
        sig_w = max(float(np.median(rw[use_w])) / 1.54, 1e-4)
        use_f = rf < clip * sig_f
        use_w = rw < clip * sig_w
    cov = np.zeros((8, 8))
    cov[np.ix_(free, free)] = np.linalg.inv(H)
    return _Fit(C, b, k_roll, lx, sig_f, sig_w, use_f, use_w, rf, cov)


def _moving_mean_epochs(x: Array, t: Array, half_s: float) -> Array:
    return np.column_stack([_moving_mean(x[:, k], t, half_s) for k in range(x.shape[1])])


def _refine_heading(ep: _Epochs, fit: _Fit, hp_half_s: float) -> tuple[Array, float]:
    """Rotation about the vehicle down axis that best matches the high-passed horizontal
    specific force (model vs measured, both minus their moving mean over +- ``hp_half_s``).

    Slowly varying road camber and grade errors (which would turn the heading: a camber of
    2 deg against a grade of 4 deg mimics a 30 deg heading error) are removed by the filter;
    braking, accelerating and turning remain. Closed-form 2-D Procrustes with trimming.
    Returns the rotation to apply (``C <- R @ C``) and the 1-sigma of its angle (white
    residuals assumed)."""
    f_v, _ = _model(ep, fit.C, fit.lever_x, fit.k_roll)
    meas = (ep.f_b - fit.accel_bias) @ fit.C.T
    m = f_v[:, :2] - _moving_mean_epochs(f_v[:, :2], ep.t, hp_half_s)
    s = meas[:, :2] - _moving_mean_epochs(meas[:, :2], ep.t, hp_half_s)
    use = np.ones(ep.t.size, dtype=bool)
    alpha = 0.0
    for _ in range(4):
        cross = np.sum(s[use, 0] * m[use, 1] - s[use, 1] * m[use, 0])
        dot = np.sum(s[use, 0] * m[use, 0] + s[use, 1] * m[use, 1])
        alpha = float(np.arctan2(cross, dot))
        ca, sa = np.cos(alpha), np.sin(alpha)
        rs = np.column_stack([ca * s[:, 0] - sa * s[:, 1], sa * s[:, 0] + ca * s[:, 1]])
        res = np.linalg.norm(m - rs, axis=1)
        sig = max(float(np.median(res[use])) / 1.18, 1e-3)  # median of a chi(2) is 1.18 sigma
        use = res < 4.0 * 1.41 * sig
    ca, sa = np.cos(alpha), np.sin(alpha)
    info = float(np.sum(s[use] ** 2)) / sig**2  # information of alpha (per-component residual sigma)
    return np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]]), 1.0 / np.sqrt(max(info, 1e-30))


def estimate_mounting(
    t_imu_s: Array,
    omega_ib_b: Array,
    f_ib_b: Array,
    t_gnss_s: Array,
    v_n_gnss: Array,
    *,
    llh_gnss: Array | None = None,
    lever_x_m: float | None = None,
    window_s: float = 1.0,
    epoch_s: float = 0.2,
    grade_window_s: float = 3.0,
    min_speed_mps: float = 2.0,
    stationary: Array | None = None,
    accel_bias_sigma_mps2: float = 0.3,
    body_roll_sigma: float = 0.003,
    highpass_s: float = 20.0,
) -> MountingEstimate:
    """Estimate ``C_bv`` from a drive (see the module docstring for the method).

    ``v_n_gnss`` (M, 3) is the GNSS velocity at ``t_gnss_s`` (nan where unknown: those epochs
    are skipped; use :func:`gnss_velocity` to make it from positions). ``llh_gnss`` only sets
    the latitude and height for gravity (mid-latitude otherwise). ``lever_x_m``: the IMU's
    forward distance from the rear axle; None estimates it (prior 1 +- 2 m).
    ``grade_window_s``: the road grade is taken from the GNSS velocity averaged over this span.
    ``stationary``: a precomputed zero-velocity mask of the IMU samples (else
    :func:`stationary_mask`); the gyro mean over it is removed. ``accel_bias_sigma_mps2``:
    prior sigma of an accelerometer bias estimated jointly (the gyro's turn axis then fixes the
    tilt); 0 disables it. ``body_roll_sigma``: prior sigma of the body roll per m/s^2 of
    lateral acceleration (rad per m/s^2); 0 disables it.
    """
    t = np.asarray(t_imu_s, dtype=float)
    w = np.asarray(omega_ib_b, dtype=float)
    f = np.asarray(f_ib_b, dtype=float)
    tg = np.asarray(t_gnss_s, dtype=float)
    vg = np.asarray(v_n_gnss, dtype=float)
    if t.ndim != 1 or w.shape != (t.size, 3) or f.shape != (t.size, 3):
        raise ValueError(f"estimate_mounting: IMU shapes t {t.shape}, omega {w.shape}, f {f.shape} do not match")
    if tg.ndim != 1 or vg.shape != (tg.size, 3):
        raise ValueError(f"estimate_mounting: GNSS velocity shape {vg.shape} does not match {tg.size} times")
    stat = stationary_mask(t, w, f) if stationary is None else np.asarray(stationary, dtype=bool)
    # a quiet IMU can also be a smooth constant turn: keep only samples where GNSS says stopped
    ok_v = np.all(np.isfinite(vg), axis=1)
    if ok_v.sum() >= 2:
        sp_imu = np.interp(t, tg[ok_v], np.linalg.norm(vg[ok_v], axis=1), left=np.inf, right=np.inf)
        stat = stat & (sp_imu < 0.3)
    n_stat = int(stat.sum())
    dt_imu = float(np.median(np.diff(t)))
    bias = np.median(w[stat], axis=0) if n_stat * dt_imu >= 1.0 else np.full(3, np.nan)
    w_c = w - (bias if np.all(np.isfinite(bias)) else 0.0)
    if llh_gnss is not None and np.any(np.isfinite(llh_gnss)):
        lat, h = np.nanmedian(np.asarray(llh_gnss)[:, 0]), np.nanmedian(np.asarray(llh_gnss)[:, 2])
    else:
        lat, h = np.radians(45.0), 0.0
    g = float(earth.normal_gravity(lat, h))

    ok_g = np.all(np.isfinite(vg), axis=1)
    tgv, vgv = tg[ok_g], vg[ok_g]
    if tgv.size < 10:
        raise ValueError(f"estimate_mounting: only {tgv.size} GNSS epochs with a velocity; need at least 10")
    half = 0.5 * window_s
    margin = max(window_s, 0.5 * grade_window_s)
    t_lo = max(t[0], tgv[0]) + margin
    t_hi = min(t[-1], tgv[-1]) - margin
    if t_hi - t_lo < 10 * window_s:
        raise ValueError(f"estimate_mounting: IMU and GNSS overlap for only {t_hi - t_lo + 2 * margin:.1f} s")
    tc = np.arange(t_lo, t_hi, epoch_s)
    # epochs whose window spans no GNSS gap longer than the window (or 0.6 s)
    gap = np.diff(tgv)
    j_lo = np.searchsorted(tgv, tc - half, side="right") - 1
    j_hi = np.searchsorted(tgv, tc + half, side="left")
    gmax = np.array([gap[a:b].max() if b > a else np.inf for a, b in zip(np.clip(j_lo, 0, None), j_hi)])
    good = (j_lo >= 0) & (j_hi < tgv.size) & (gmax <= max(window_s, 0.6))

    cum_f = _cum_integral(t, f)
    cum_w = _cum_integral(t, w_c)
    f_b = _window_mean(t, cum_f, tc, half)
    w_b = _window_mean(t, cum_w, tc, half)
    w_b_dot = (_window_mean(t, cum_w, tc + half, half) - _window_mean(t, cum_w, tc - half, half)) / window_s
    cum_v = _cum_integral(tgv, vgv)
    sp = np.linalg.norm(vgv, axis=1)
    cum_s = _cum_integral(tgv, sp[:, None])
    speed = _window_mean(tgv, cum_s, tc, half)[:, 0]
    speed_dot = (np.interp(tc + half, tgv, sp) - np.interp(tc - half, tgv, sp)) / window_s
    gh = 0.5 * grade_window_s

    def grade_at(tt: Array) -> Array:
        vm = _window_mean(tgv, cum_v, tt, gh)
        return np.arctan2(-vm[:, 2], np.hypot(vm[:, 0], vm[:, 1]))

    theta = grade_at(tc)
    theta_dot = (grade_at(tc + half) - grade_at(tc - half)) / window_s
    slow_end = np.minimum(np.interp(tc - half, tgv, sp), np.interp(tc + half, tgv, sp))
    moving = good & (speed > min_speed_mps) & (slow_end > 0.5 * min_speed_mps)
    if moving.sum() < 20:
        raise ValueError(f"estimate_mounting: only {int(moving.sum())} epochs faster than {min_speed_mps} m/s with GNSS; need 20")
    m = moving
    ep = _Epochs(tc[m], f_b[m], w_b[m], w_b_dot[m], speed[m], speed_dot[m], theta[m], theta_dot[m], g)
    lx0, sig_lx = (1.0, 2.0) if lever_x_m is None else (float(lever_x_m), 0.0)
    # A: everything at once; B: heading from the high-passed horizontal dynamics; C: tilt,
    # bias, roll and lever with the heading held; B and C twice.
    fit = _solve(ep, accel_bias_sigma_mps2, body_roll_sigma, lx0, sig_lx)
    sig_heading = np.inf
    for _ in range(2):
        R, sig_heading = _refine_heading(ep, fit, 0.5 * highpass_s)
        fit = dataclasses.replace(fit, C=R @ fit.C)
        fit = _solve(ep, accel_bias_sigma_mps2, body_roll_sigma, lx0, sig_lx, init=fit, fix_heading=True, iters=3)
    method = "gauss-newton(f, omega; rotation, accel bias, body roll, lever_x) + high-passed heading"
    if lever_x_m is not None:
        method += ", lever_x given"
    # windows overlap by window/epoch: inflate the covariance by that factor
    overlap = max(1.0, window_s / epoch_s)
    sigma = np.sqrt(np.diag(fit.cov)[:3] * overlap)
    sigma[2] = sig_heading * np.sqrt(overlap)
    return MountingEstimate(
        C_bv=fit.C,
        euler_bv=dcm_to_euler(fit.C),
        sigma_rad=sigma,
        residual_rms_mps2=float(np.sqrt(np.mean(fit.rf[fit.use_f] ** 2))),
        n_used=int(fit.use_f.sum()),
        method=method,
        lever_x_m=float(fit.lever_x),
        gyro_bias_b=bias,
        n_stationary=n_stat,
        accel_bias_b=fit.accel_bias,
        body_roll_rad_per_mps2=float(fit.k_roll),
    )


# --------------------------------------------------------------------------------------------
# the publisher's mounting of gnssimu_drive0708a
# --------------------------------------------------------------------------------------------
_TRIPLE = r"\[\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*\]"


def mounting_from_meta(meta: Mapping[str, Any] | str) -> Array:
    """The publisher's ``C_bv`` from a meta.yaml (mapping or text) that states
    "roll/pitch/yaw [r, p, y] deg plus a misalignment of [r, p, y] deg".

    Composition (checked against gnssimu_drive0708a's data, see tests/nav/test_mounting.py):
    ``C_bv = euler_to_dcm(misalignment) @ euler_to_dcm(orientation)``: the orientation turns the
    IMU axes into a nominal body frame, the misalignment then turns that into the vehicle frame.
    """
    text = meta if isinstance(meta, str) else str(meta.get("imu", ""))
    m_or = re.search(r"roll/pitch/yaw\s*" + _TRIPLE, text)
    m_mis = re.search(r"misalignment[^\[]*" + _TRIPLE, text)
    if not m_or or not m_mis:
        raise ValueError(f"mounting_from_meta: no 'roll/pitch/yaw [..]' and 'misalignment [..]' in {text!r}")
    orient = np.radians([float(x) for x in m_or.groups()])
    mis = np.radians([float(x) for x in m_mis.groups()])
    return euler_to_dcm(mis) @ euler_to_dcm(orient)
