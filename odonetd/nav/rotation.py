"""Attitude representations and conversions (Groves 2013, ch. 2; Shin 2001, ch. 2).

Conventions used throughout odonetd:
- A direction cosine matrix ``C_xy`` maps a vector from frame x into frame y:
  ``x_n = C_bn @ x_b`` (body to navigation), ``x_v = C_bv @ x_b`` (IMU body to vehicle).
- Euler angles are ZYX: ``euler = (roll, pitch, yaw)`` in radians, as an array in that order, with
  ``C_bn = R_z(yaw) @ R_y(pitch) @ R_x(roll)`` (Groves eq. 2.22 transposed).
- Quaternions are scalar-first ``q = (w, x, y, z)``, Hamilton product, ``q_bn`` rotating b to n.
"""

from __future__ import annotations

import math

import numpy as np

Array = np.ndarray


def skew(v: Array) -> Array:
    """Skew-symmetric (cross-product) matrix: ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def euler_to_dcm(euler: Array) -> Array:
    """``C_bn`` from (roll, pitch, yaw): ``C_bn = R_z(yaw) R_y(pitch) R_x(roll)``."""
    r, p, y = euler
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cp * cy, -cr * sy + sr * sp * cy, sr * sy + cr * sp * cy],
            [cp * sy, cr * cy + sr * sp * sy, -sr * cy + cr * sp * sy],
            [-sp, sr * cp, cr * cp],
        ]
    )


def dcm_to_euler(C_bn: Array) -> Array:
    """(roll, pitch, yaw) from ``C_bn`` (inverse of :func:`euler_to_dcm`, pitch in [-pi/2, pi/2])."""
    pitch = np.arctan2(-C_bn[2, 0], np.hypot(C_bn[2, 1], C_bn[2, 2]))
    roll = np.arctan2(C_bn[2, 1], C_bn[2, 2])
    yaw = np.arctan2(C_bn[1, 0], C_bn[0, 0])
    return np.array([roll, pitch, yaw])


def quat_multiply(p: Array, q: Array) -> Array:
    """Hamilton product ``p * q``."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_conjugate(q: Array) -> Array:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q: Array) -> Array:
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def rotvec_to_quat(phi: Array) -> Array:
    """Quaternion of the rotation vector ``phi`` (axis * angle), exact for any angle."""
    angle = float(np.linalg.norm(phi))
    half = 0.5 * angle
    if angle < 1e-8:
        # Taylor series of sin(x/2)/x to second order
        s = 0.5 - angle * angle / 48.0
    else:
        s = np.sin(half) / angle
    return np.array([np.cos(half), s * phi[0], s * phi[1], s * phi[2]])


def quat_to_rotvec(q: Array) -> Array:
    q = quat_normalize(q)
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    angle = 2.0 * np.arctan2(s, q[0])
    return q[1:] * (angle / s)


def quat_to_dcm(q: Array) -> Array:
    w, x, y, z = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def dcm_to_quat(C: Array) -> Array:
    """Quaternion from a DCM (Shepperd's method, numerically safe for every attitude)."""
    tr = np.trace(C)
    candidates = np.array([tr, C[0, 0], C[1, 1], C[2, 2]])
    i = int(np.argmax(candidates))
    if i == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        q = np.array([w, (C[2, 1] - C[1, 2]) / (4 * w), (C[0, 2] - C[2, 0]) / (4 * w), (C[1, 0] - C[0, 1]) / (4 * w)])
    elif i == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * C[0, 0] - tr)
        q = np.array([(C[2, 1] - C[1, 2]) / (4 * x), x, (C[0, 1] + C[1, 0]) / (4 * x), (C[0, 2] + C[2, 0]) / (4 * x)])
    elif i == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * C[1, 1] - tr)
        q = np.array([(C[0, 2] - C[2, 0]) / (4 * y), (C[0, 1] + C[1, 0]) / (4 * y), y, (C[1, 2] + C[2, 1]) / (4 * y)])
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * C[2, 2] - tr)
        q = np.array([(C[1, 0] - C[0, 1]) / (4 * z), (C[0, 2] + C[2, 0]) / (4 * z), (C[1, 2] + C[2, 1]) / (4 * z), z])
    return quat_normalize(q)


def euler_to_quat(euler: Array) -> Array:
    return dcm_to_quat(euler_to_dcm(euler))


def quat_to_euler(q: Array) -> Array:
    return dcm_to_euler(quat_to_dcm(q))


def rotvec_to_dcm(phi: Array) -> Array:
    """Rodrigues' formula: DCM of the rotation vector ``phi``."""
    return quat_to_dcm(rotvec_to_quat(phi))


def orthonormalize(C: Array) -> Array:
    """Nearest rotation matrix to ``C`` (SVD), to remove accumulated round-off."""
    u, _, vt = np.linalg.svd(C)
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] = -u[:, -1]
        R = u @ vt
    return R


def wahba(B: Array) -> Array:
    """Rotation ``C`` maximising ``trace(C^T B)``, ``B = sum_k w_k a_k b_k^T`` for ``a_k ~ C b_k``
    (SVD solution of Wahba's problem, Markley 1988)."""
    u, _, vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def wrap_pi(angle: Array | float) -> Array | float:
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rotvec_to_quat_floats(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """:func:`rotvec_to_quat` on three floats, a tuple out (the per-sample mechanisation: no small arrays)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-16:
        s = 0.5 - a2 / 48.0
        c = 1.0 - a2 / 8.0
    else:
        a = math.sqrt(a2)
        s = math.sin(0.5 * a) / a
        c = math.cos(0.5 * a)
    return c, s * x, s * y, s * z


def quat_multiply_floats(p, q) -> tuple[float, float, float, float]:
    """:func:`quat_multiply` (Hamilton product) on 4-sequences of floats, a tuple out."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def quat_to_dcm_floats(q) -> tuple[tuple[float, float, float], ...]:
    """:func:`quat_to_dcm` on a 4-sequence of floats, rows as tuples."""
    w, x, y, z = q
    return (
        (w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )
