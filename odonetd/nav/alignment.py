"""Initial alignment: roll and pitch from gravity, heading from the GNSS course (Groves 2013, 5.6).

All functions work for any IMU orientation: the body attitude is levelled with the gravity vector
measured in the body frame, and the heading goes through the mounting rotation ``C_bv`` (the
vehicle's forward axis, not the sensor's x axis, moves along the GNSS course).
"""

from __future__ import annotations

import math

import numpy as np

from odonetd.nav.rotation import euler_to_dcm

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
