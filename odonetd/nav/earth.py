"""The WGS-84 earth model for local-level NED navigation (Groves 2013, ch. 2.4 and 2.4.7).

Positions are geodetic ``(lat_rad, lon_rad, h_m)`` with ellipsoidal height.
"""

from __future__ import annotations

import math

import numpy as np

Array = np.ndarray

A_M = 6378137.0  # WGS-84 semi-major axis
F = 1.0 / 298.257223563  # flattening
E2 = F * (2.0 - F)  # first eccentricity squared
B_M = A_M * (1.0 - F)
OMEGA_IE = 7.2921151467e-5  # earth rotation rate, rad/s
GM = 3.986004418e14  # m^3/s^2

# Somigliana normal gravity constants (Groves eq. 2.134)
_G_EQ = 9.7803253359
_K_SOMIGLIANA = 1.931853e-3


_M_GRAVITY = OMEGA_IE**2 * A_M**2 * B_M / GM  # Groves eq. 2.139's m


def _sin_sqrt(x):
    """(sin, sqrt) for a float (math: a per-sample call costs a fraction of numpy's) or an array."""
    return (math.sin, math.sqrt) if isinstance(x, float) else (np.sin, np.sqrt)


def radii(lat_rad):
    """Meridian (R_M, north-south) and transverse (R_N, east-west) radii of curvature (Groves
    2.105-2.106); floats for a float latitude, arrays for an array."""
    sin, sqrt = _sin_sqrt(lat_rad)
    s = sin(lat_rad)
    w2 = 1.0 - E2 * s * s
    w = sqrt(w2)
    return A_M * (1.0 - E2) / (w2 * w), A_M / w


def normal_gravity(lat_rad, h_m):
    """Magnitude of normal gravity at latitude and height (Somigliana + free-air, Groves 2.134/2.139);
    a float for float arguments, an array for arrays."""
    sin, sqrt = _sin_sqrt(lat_rad)
    s2 = sin(lat_rad) ** 2
    g0 = _G_EQ * (1.0 + _K_SOMIGLIANA * s2) / sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A_M * (1.0 + F + _M_GRAVITY - 2.0 * F * s2) * h_m + 3.0 * h_m * h_m / (A_M * A_M))


def gravity_n(lat_rad: float, h_m: float) -> Array:
    """Gravity vector in NED (down positive), ignoring the small north deflection."""
    return np.array([0.0, 0.0, normal_gravity(lat_rad, h_m)])


def omega_ie_n(lat_rad: float) -> Array:
    """Earth rotation rate resolved in NED (Groves 2.123)."""
    return np.array([OMEGA_IE * np.cos(lat_rad), 0.0, -OMEGA_IE * np.sin(lat_rad)])


def omega_en_n(lat_rad: float, h_m: float, v_n: Array) -> Array:
    """Transport rate of the NED frame over the ellipsoid (Groves 5.44)."""
    R_M, R_N = radii(lat_rad)
    return np.array(
        [
            v_n[1] / (R_N + h_m),
            -v_n[0] / (R_M + h_m),
            -v_n[1] * np.tan(lat_rad) / (R_N + h_m),
        ]
    )


def llh_to_ecef(llh: Array) -> Array:
    """ECEF position of a geodetic one (Groves 2.112)."""
    lat, lon, h = np.asarray(llh, dtype=float).tolist()
    return np.array(_ecef(lat, lon, h))


def _ecef(lat: float, lon: float, h: float) -> tuple[float, float, float]:
    """:func:`llh_to_ecef` on Python floats."""
    s = math.sin(lat)
    r_n = A_M / math.sqrt(1.0 - E2 * s * s)  # R_N of radii()
    c = (r_n + h) * math.cos(lat)
    return c * math.cos(lon), c * math.sin(lon), (r_n * (1.0 - E2) + h) * s


def ecef_to_llh(r_e: Array) -> Array:
    """Geodetic position from ECEF (iterative, converges to < 1 mm in a few steps)."""
    x, y, z = r_e
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - E2))
    h = 0.0
    for _ in range(6):
        _, R_N = radii(lat)
        h = p / np.cos(lat) - R_N
        lat = np.arctan2(z, p * (1.0 - E2 * R_N / (R_N + h)))
    return np.array([lat, lon, h])


def C_ne(lat_rad: float, lon_rad: float) -> Array:
    """DCM mapping NED vectors to ECEF: ``x_e = C_ne @ x_n`` (Groves 2.150 transposed)."""
    sl, cl, so, co = np.sin(lat_rad), np.cos(lat_rad), np.sin(lon_rad), np.cos(lon_rad)
    return np.array(
        [
            [-sl * co, -so, -cl * co],
            [-sl * so, co, -cl * so],
            [cl, 0.0, -sl],
        ]
    )


def llh_to_ned(llh: Array, llh0: Array) -> Array:
    """NED offset of ``llh`` (one point, or an (N, 3) array) from the origin ``llh0``, exact (via ECEF)."""
    llh = np.asarray(llh, dtype=float)
    lat0, lon0, h0 = np.asarray(llh0, dtype=float).tolist()
    out = np.array([ned_offset(lat, lon, h, lat0, lon0, h0) for lat, lon, h in np.atleast_2d(llh).tolist()])
    return out[0] if llh.ndim == 1 else out


def ned_offset(lat: float, lon: float, h: float, lat0: float, lon0: float, h0: float) -> tuple[float, float, float]:
    """:func:`llh_to_ned` of one point on Python floats: the ECEF difference (:func:`llh_to_ecef`)
    resolved in the NED frame at the origin (``C_ne^T``, :func:`C_ne`)."""
    x1, y1, z1 = _ecef(lat, lon, h)
    x0, y0, z0 = _ecef(lat0, lon0, h0)
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    return (-sl * co * dx - sl * so * dy + cl * dz, -so * dx + co * dy, -cl * co * dx - cl * so * dy - sl * dz)


def ned_to_llh(ned: Array, llh0: Array) -> Array:
    """Geodetic position of the NED offset ``ned`` (one point or (N, 3)) from ``llh0``."""
    ned = np.asarray(ned, dtype=float)
    single = ned.ndim == 1
    pts = np.atleast_2d(ned)
    r0 = llh_to_ecef(np.asarray(llh0, dtype=float))
    C = C_ne(llh0[0], llh0[1])
    out = np.array([ecef_to_llh(r0 + C @ p) for p in pts])
    return out[0] if single else out


def ned_to_dllh(llh: Array, d_ned) -> Array:
    """The (lat, lon, h) change of a small NED displacement ``d_ned`` at ``llh`` (Groves 2.119)."""
    lat, h = float(llh[0]), float(llh[2])
    R_M, R_N = radii(lat)
    return np.array((d_ned[0] / (R_M + h), d_ned[1] / ((R_N + h) * math.cos(lat)), -d_ned[2]))


def dr_to_dllh(lat_rad: float, h_m: float) -> Array:
    """Diagonal matrix D^-1 with d(lat, lon, h) = D^-1 @ d(north, east, down) (Groves 2.119, local)."""
    R_M, R_N = radii(lat_rad)
    return np.diag([1.0 / (R_M + h_m), 1.0 / ((R_N + h_m) * np.cos(lat_rad)), -1.0])
