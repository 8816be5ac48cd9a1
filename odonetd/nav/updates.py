"""Measurement models of the navigation filter: innovation ``y = h(x_hat) - z`` and ``H = dh/d(dx)``.

Every model returns ``(y, H, r)`` with ``r`` the measurement variances, for :meth:`Ekf.update`.
Error-state definitions are those of :mod:`odonetd.nav.ekf` (estimate minus true; attitude
``C_bn_hat = (I - [phi x]) C_bn``; mounting ``C_bv_hat = (I - [mu x]) C_bv``, mu = (0, pitch, yaw)).

Lever arms ``l_v`` are given in the vehicle frame and carried into the body frame with the current
mounting estimate, ``l_b = C_bv_hat^T l_v``; the Jacobians include that dependence.
"""

from __future__ import annotations

import numpy as np

from odonetd.nav import ekf
from odonetd.nav.earth import radii

Array = np.ndarray


def _skew(v) -> Array:
    return np.array(((0.0, -v[2], v[1]), (v[2], 0.0, -v[0]), (-v[1], v[0], 0.0)))


def gnss_position(
    llh_hat: Array, C_bn: Array, C_bv: Array, lever_v: Array, llh_meas: Array, sd_ned: Array
) -> tuple[Array, Array, Array]:
    """GNSS antenna position (Shin 2001 eq. 4.8 with the lever arm).

    ``y = D (llh_hat - llh_meas) + C_bn l_b`` in NED metres, the predicted antenna position minus the
    received one (D as in the ekf docstring, at the estimate).
    """
    lat, h = float(llh_hat[0]), float(llh_hat[2])
    rm, rn = radii(lat)
    d = llh_hat - llh_meas
    C_vb = C_bv.T
    l_b = C_vb @ lever_v
    l_n = C_bn @ l_b
    y = np.array((d[0] * (rm + h), d[1] * (rn + h) * np.cos(lat), -d[2])) + l_n
    H = np.zeros((3, ekf.N))
    np.fill_diagonal(H[:, ekf.POS], 1.0)
    H[:, ekf.ATT] = _skew(l_n)
    H[:, ekf.MOUNT] = -(C_bn @ C_vb @ _skew(lever_v))[:, 1:3]
    return y, H, np.asarray(sd_ned, dtype=float) ** 2


def gnss_velocity(
    v_n_hat: Array, C_bn: Array, C_bv: Array, omega_nb_b: Array, lever_v: Array, v_meas_n: Array, sd_mps: Array
) -> tuple[Array, Array, Array]:
    """GNSS antenna velocity (Groves 2013 eq. 14.110 with the lever arm; PX4 EKF2 fuses it with the
    position): ``y = v_n + C_bn (omega_nb_b x l_b) - v_meas`` in NED m/s.

    Jacobian blocks: ``dv: I``; ``phi: [(C_bn (omega x l_b)) x]``; ``db_g: C_bn [l_b x]`` (the rate
    is the gyro's less the bias estimate); ``mu: -C_bn [omega x] C_vb [l_v x]`` (columns y, z).
    """
    C_vb = C_bv.T
    l_b = C_vb @ lever_v
    v_lever_n = C_bn @ np.cross(omega_nb_b, l_b)
    y = v_n_hat + v_lever_n - np.asarray(v_meas_n, dtype=float)
    H = np.zeros((3, ekf.N))
    np.fill_diagonal(H[:, ekf.VEL], 1.0)
    H[:, ekf.ATT] = _skew(v_lever_n)
    H[:, ekf.BG] = C_bn @ _skew(l_b)
    H[:, ekf.MOUNT] = -(C_bn @ _skew(omega_nb_b) @ C_vb @ _skew(lever_v))[:, 1:3]
    return y, H, np.asarray(sd_mps, dtype=float) ** 2


def wheel_velocity_v(v_n: Array, C_bn: Array, C_bv: Array, omega_nb_b: Array, lever_v: Array) -> tuple[Array, Array]:
    """Velocity of the wheel measurement point in the vehicle frame, and its Jacobian (3x19).

    ``v_v = C_bv (C_bn^T v_n + omega_nb_b x l_b)`` (paper eq. 9; Shin 2001 eq. 4.31), with
    ``omega_nb_b`` the bias-compensated gyro rate (the earth and transport rates, below 1e-4 rad/s,
    are left out). Rows: forward (odometer), lateral and vertical (NHC).

    Jacobian blocks: ``dv: C_nv``; ``phi: -C_nv [v_n x]``; ``db_g: [l_v x] C_bv``;
    ``mu: [v_iv x] - [l_v x][omega_v x]`` (columns y, z), with ``C_nv = C_bv C_bn^T``.
    """
    v_v, c_nv, att, l_bg, m_mu = _wheel_velocity_parts(v_n, C_bn, C_bv, omega_nb_b, lever_v)
    H = np.zeros((3, ekf.N))
    H[:, ekf.VEL] = c_nv
    H[:, ekf.ATT] = att
    if l_bg is not None:
        H[:, ekf.BG] = l_bg
    H[:, ekf.MOUNT] = m_mu
    return np.array(v_v), H


def wheel_forward_speed(v_n: Array, C_bn: Array, C_bv: Array, omega_nb_b: Array, lever_v: Array) -> tuple[float, Array]:
    """The forward row of :func:`wheel_velocity_v`: the wheel point's forward speed and its Jacobian (19,)."""
    v_v, c_nv, att, l_bg, m_mu = _wheel_velocity_parts(v_n, C_bn, C_bv, omega_nb_b, lever_v)
    h = np.zeros(ekf.N)
    h[_VEL_ATT_BG] = (*c_nv[0], *att[0], *(l_bg[0] if l_bg is not None else (0.0, 0.0, 0.0)))
    h[ekf.MOUNT] = m_mu[0]
    return v_v[0], h


# the velocity, attitude and gyro bias blocks, contiguous in the error state: one assignment
_VEL_ATT_BG = slice(ekf.VEL.start, ekf.BG.stop)
assert ekf.VEL.stop == ekf.ATT.start and ekf.ATT.stop == ekf.BG.start


def _wheel_velocity_parts(v_n: Array, C_bn: Array, C_bv: Array, omega_nb_b: Array, lever_v: Array):
    """:func:`wheel_velocity_v` on Python floats (a dozen small numpy operations cost more than the
    arithmetic): ``v_v`` and the rows of the Jacobian blocks dv, phi, db_g (None without a lever
    arm) and mu."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = C_bv.tolist()
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = C_bn.tolist()
    # C_nv = C_bv C_bn^T: row i of C_nv is C_bv row i times C_bn^T
    c = (
        (a00 * b00 + a01 * b01 + a02 * b02, a00 * b10 + a01 * b11 + a02 * b12, a00 * b20 + a01 * b21 + a02 * b22),
        (a10 * b00 + a11 * b01 + a12 * b02, a10 * b10 + a11 * b11 + a12 * b12, a10 * b20 + a11 * b21 + a12 * b22),
        (a20 * b00 + a21 * b01 + a22 * b02, a20 * b10 + a21 * b11 + a22 * b12, a20 * b20 + a21 * b21 + a22 * b22),
    )
    vn, ve, vd = v_n.tolist()
    lx, ly, lz = lever_v.tolist()
    vx = c[0][0] * vn + c[0][1] * ve + c[0][2] * vd
    vy = c[1][0] * vn + c[1][1] * ve + c[1][2] * vd
    vz = c[2][0] * vn + c[2][1] * ve + c[2][2] * vd
    att = tuple((ve * ci[2] - vd * ci[1], vd * ci[0] - vn * ci[2], vn * ci[1] - ve * ci[0]) for ci in c)  # -C_nv [v x]
    if lx == 0.0 and ly == 0.0 and lz == 0.0:
        # no lever arm: the gyro bias does not enter; mu: [v_iv x] columns y, z
        return (vx, vy, vz), c, att, None, ((-vz, vy), (0.0, -vx), (vx, 0.0))
    ox, oy, oz = omega_nb_b.tolist()
    # omega_v = C_bv omega_nb_b
    wx = a00 * ox + a01 * oy + a02 * oz
    wy = a10 * ox + a11 * oy + a12 * oz
    wz = a20 * ox + a21 * oy + a22 * oz
    # v_v = v_iv + omega_v x l_v
    v_v = (vx + wy * lz - wz * ly, vy + wz * lx - wx * lz, vz + wx * ly - wy * lx)
    # [l_v x] C_bv
    l_bg = (
        (ly * a20 - lz * a10, ly * a21 - lz * a11, ly * a22 - lz * a12),
        (lz * a00 - lx * a20, lz * a01 - lx * a21, lz * a02 - lx * a22),
        (lx * a10 - ly * a00, lx * a11 - ly * a01, lx * a12 - ly * a02),
    )
    # [v_iv x] - [l_v x][omega_v x], columns y and z ([l x][w x] = w l^T - (l . w) I)
    lw = lx * wx + ly * wy + lz * wz
    m_mu = (
        (-vz - wx * ly, vy - wx * lz),
        (-(wy * ly - lw), -vx - wy * lz),
        (vx - wz * ly, -(wz * lz - lw)),
    )
    return v_v, c, att, l_bg, m_mu


def nhc(v_v: Array, H_v: Array, sigma_mps: float) -> tuple[Array, Array, Array]:
    """Non-holonomic constraint: zero lateral and vertical velocity at the wheel point (paper eq. 10)."""
    return v_v[1:3].copy(), H_v[1:3].copy(), np.full(2, sigma_mps * sigma_mps)


def wheel_odometer(v_v: Array, H_v: Array, speed_mps: float, sigma_mps: float) -> tuple[Array, Array, Array]:
    """A real wheel odometer's forward speed at the wheel point (no scale states)."""
    return np.array((v_v[0] - speed_mps,)), H_v[0:1].copy(), np.array((sigma_mps * sigma_mps,))


def pseudo_odometer(
    v_v: Array, H_v: Array, scale: float, offset: float, speed_mps: float, sigma_mps: float
) -> tuple[Array, Array, Array]:
    """The learned pseudo-odometer: ``speed = (1 + s) v_fwd + o`` with scale s and offset o as states."""
    v_fwd = float(v_v[0])
    H = H_v[0:1] * (1.0 + scale)
    H[0, ekf.ODO_SCALE] = v_fwd
    H[0, ekf.ODO_OFFSET] = 1.0
    return np.array(((1.0 + scale) * v_fwd + offset - speed_mps,)), H, np.array((sigma_mps * sigma_mps,))


def zupt(v_n: Array, sigma_mps: float) -> tuple[Array, Array, Array]:
    """Zero velocity update: the IMU's NED velocity is zero."""
    H = np.zeros((3, ekf.N))
    np.fill_diagonal(H[:, ekf.VEL], 1.0)
    return np.asarray(v_n, dtype=float).copy(), H, np.full(3, sigma_mps * sigma_mps)


def zaru(omega_ib_b_corr: Array, C_bn: Array, omega_ie_n: Array, sigma_rad_s: float) -> tuple[Array, Array, Array]:
    """Zero angular rate update: ``omega_nb_b = (omega_ib_b - b_g) - C_bn^T omega_ie_n`` is zero.

    ``omega_ib_b_corr`` is the bias-compensated gyro rate. ``H = [.. C_nb [w_ie x] (phi) .. -I (b_g) ..]``.
    """
    C_nb = C_bn.T
    y = omega_ib_b_corr - C_nb @ omega_ie_n
    H = np.zeros((3, ekf.N))
    H[:, ekf.ATT] = C_nb @ _skew(omega_ie_n)
    np.fill_diagonal(H[:, ekf.BG], -1.0)
    return y, H, np.full(3, sigma_rad_s * sigma_rad_s)
