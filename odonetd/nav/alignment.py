"""Initial alignment: roll and pitch from gravity, heading from the GNSS course (Groves 2013, 5.6).

All functions work for any IMU orientation: the body attitude is levelled with the gravity vector
measured in the body frame, and the heading goes through the mounting rotation ``C_bv`` (the
vehicle's forward axis, not the sensor's x axis, moves along the GNSS course).

Where the mounting is not known, the course cannot give the body's heading; two velocity-matching
alignments give it without the mounting (Groves 2013, 14.4.2, "in-motion alignment"):

- :func:`heading_offset`: a levelled INS coasting from a standstill has the true velocity turned by
  its heading error; the 2-D Procrustes rotation from its horizontal velocities to the GNSS ones is
  that error.
- :class:`InMotionAligner`: already moving, nothing levelled: the optimisation-based alignment of
  Wu and Pan (2013): ``v_n(t) - v_n(t0) - g_n (t - t0) = C_nb0 integral(C_b0b f_b dt)``, the right side
  from the gyro and the accelerometer alone, the left from GNSS; Wahba's problem over the epochs
  gives the attitude ``C_nb0`` at the start of the window, gravity fixing the tilt and the
  horizontal velocity changes the heading.
"""

from __future__ import annotations

import math

import numpy as np

from collections import deque

from odonetd.nav.rotation import euler_to_dcm, quat_to_dcm, rotvec_to_quat, quat_multiply, quat_normalize, wahba

Array = np.ndarray


def level(f_b_mean: Array) -> tuple[float, float]:
    """(roll, pitch) of the body from the mean specific force of a stationary IMU (Groves eq. 5.101).

    Stationary, ``f_b = C_bn^T (0, 0, -g)``; valid for any orientation including upside down.
    """
    fx, fy, fz = (float(v) for v in f_b_mean)
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.hypot(fy, fz))
    return roll, pitch


def yaw_for_heading(roll: float, pitch: float, C_bv: Array, heading: float) -> float:
    """Body yaw that points the vehicle's forward axis along ``heading`` (rad from north).

    With ``C_bn = R_z(yaw) R_y(pitch) R_x(roll)`` and the forward axis ``u_b = C_bv^T e_x``, the
    level-frame direction ``w = R_y R_x u_b`` has azimuth ``atan2(w_y, w_x)``, so
    ``yaw = heading - atan2(w_y, w_x)``.
    """
    u_b = C_bv[0, :]  # C_bv^T e_x
    w = euler_to_dcm(np.array((roll, pitch, 0.0))) @ u_b
    return heading - math.atan2(float(w[1]), float(w[0]))


def vehicle_heading(C_bn: Array, C_bv: Array) -> float:
    """Azimuth (rad from north) of the vehicle's forward axis ``C_bn C_bv^T e_x``."""
    u_n = C_bn @ C_bv[0, :]
    return math.atan2(float(u_n[1]), float(u_n[0]))


def triad(a_b: Array, a_n: Array, b_b: Array, b_n: Array) -> Array:
    """``C_bn`` from two vector pairs (TRIAD, Shuster 1981): ``a`` is trusted exactly, ``b`` for the rest."""

    def frame(a: Array, b: Array) -> Array:
        t1 = a / np.linalg.norm(a)
        t2 = np.cross(a, b)
        n2 = np.linalg.norm(t2)
        if n2 < 1e-9 * np.linalg.norm(a) * np.linalg.norm(b):
            raise ValueError("triad: the two reference vectors are parallel")
        t2 = t2 / n2
        return np.column_stack((t1, t2, np.cross(t1, t2)))

    return frame(a_n, b_n) @ frame(a_b, b_b).T


def course(v_n: Array) -> float:
    """Azimuth (rad from north) of a NED velocity."""
    return math.atan2(float(v_n[1]), float(v_n[0]))


def heading_offset(v_ins_h: Array, v_gnss_h: Array) -> tuple[float, float]:
    """(angle, rms) of the rotation about the vertical that best takes the INS's horizontal
    velocities ``v_ins_h`` (N, 2, north/east) onto the GNSS ones (2-D Procrustes, weights equal):
    ``angle = atan2(sum x_i cross y_i, sum x_i . y_i)``; ``rms`` is the residual in m/s."""
    x = np.asarray(v_ins_h, dtype=float)
    y = np.asarray(v_gnss_h, dtype=float)
    cross = float(np.sum(x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]))
    dot = float(np.sum(x[:, 0] * y[:, 0] + x[:, 1] * y[:, 1]))
    a = math.atan2(cross, dot)
    c, s = math.cos(a), math.sin(a)
    r = y - x @ np.array(((c, s), (-s, c)))
    return a, float(math.sqrt(np.mean(np.sum(r * r, axis=1))))


class InMotionAligner:
    """The body attitude of a moving vehicle from the IMU and GNSS velocity, any sensor orientation
    and no mounting needed (optimisation-based alignment, Wu and Pan 2013; see the module docstring).

    Feed every IMU sample (:meth:`add_imu`, the gyro bias removed where known) and every GNSS velocity
    (:meth:`add_velocity`); :meth:`solve` gives ``C_bn`` at the latest IMU sample once the horizontal
    velocity has changed by ``min_dv_h_mps`` within the window (gravity alone fixes only the tilt).
    The Earth rate and the transport rate are left out (a few 1e-4 rad over the window). The window
    restarts after ``max_span_s``: an unknown gyro bias turns the integral by ``bias * t``.
    """

    def __init__(self, min_dv_h_mps: float = 3.0, max_span_s: float = 30.0):
        self.min_dv_h_mps = float(min_dv_h_mps)
        self.max_span_s = float(max_span_s)
        self._reset()

    def _reset(self) -> None:
        self._t0: float | None = None  # start of the window (first IMU sample)
        self._q_b0b = np.array((1.0, 0.0, 0.0, 0.0))
        self._beta = np.zeros(3)  # integral of C_b0b f_b dt since t0
        self._hist: deque[tuple[float, Array]] = deque(maxlen=64)  # (t, beta) for the fixes' times
        self._t_last: float | None = None
        self._v0: Array | None = None  # GNSS velocity at the window's first fix, and its time
        self._tv0 = 0.0
        self._beta_v0 = np.zeros(3)
        self._B = np.zeros((3, 3))
        self._n = 0
        self._dv_h_max = 0.0
        self._pairs: list[tuple[Array, Array]] = []

    def add_imu(self, t_s: float, omega_ib_b: Array, f_ib_b: Array) -> None:
        if self._t_last is None:
            self._t0 = self._t_last = t_s
            self._hist.append((t_s, self._beta.copy()))
            return
        dt = t_s - self._t_last
        if dt <= 0.0 or dt > 0.5:  # a gap: the integral no longer holds
            self._reset()
            self.add_imu(t_s, omega_ib_b, f_ib_b)
            return
        C = quat_to_dcm(self._q_b0b)
        self._beta = self._beta + C @ np.asarray(f_ib_b, dtype=float) * dt
        self._q_b0b = quat_normalize(quat_multiply(self._q_b0b, rotvec_to_quat(np.asarray(omega_ib_b, dtype=float) * dt)))
        self._t_last = t_s
        self._hist.append((t_s, self._beta.copy()))
        if t_s - self._t0 > self.max_span_s:
            self._reset()

    def _beta_at(self, t_s: float) -> Array | None:
        """The integral at ``t_s`` (linear between IMU samples); None outside the samples kept."""
        h = self._hist
        if not h or t_s < h[0][0] or t_s > h[-1][0] + 0.05:
            return None
        for i in range(len(h) - 1, 0, -1):
            ta, ba = h[i - 1]
            tb, bb = h[i]
            if ta <= t_s:
                return bb if t_s >= tb else ba + (bb - ba) * ((t_s - ta) / (tb - ta))
        return h[0][1]

    def add_velocity(self, t_s: float, v_n: Array, g_mps2: float) -> None:
        beta = self._beta_at(t_s)
        if beta is None:
            return
        v = np.asarray(v_n, dtype=float)
        if self._v0 is None:
            self._v0, self._tv0, self._beta_v0 = v, t_s, beta
            return
        alpha = v - self._v0 - np.array((0.0, 0.0, g_mps2)) * (t_s - self._tv0)
        b = beta - self._beta_v0
        self._B += np.outer(alpha, b)
        self._pairs.append((alpha, b))
        self._n += 1
        self._dv_h_max = max(self._dv_h_max, math.hypot(v[0] - self._v0[0], v[1] - self._v0[1]))

    def solve(self) -> tuple[Array, float] | None:
        """(C_bn at the latest IMU sample, rms residual m/s) once observable, else None."""
        if self._n < 5 or self._dv_h_max < self.min_dv_h_mps:
            return None
        C_nb0 = wahba(self._B)  # maps b0 to n
        res = [a - C_nb0 @ b for a, b in self._pairs]
        rms = float(math.sqrt(np.mean([r @ r for r in res])))
        return C_nb0 @ quat_to_dcm(self._q_b0b), rms
