"""Strapdown inertial mechanisation in the local-level NED frame on the WGS-84 ellipsoid.

The algorithm is KF-GINS ``insMech`` (Shin 2001, ch. 2; Groves 2013, ch. 5.4-5.5):

- IMU *samples* (rate, specific force at an instant) are turned into *increments* over the sample
  interval by the trapezoid rule: ``dtheta_k = (omega_{k-1} + omega_k) / 2 * dt`` and the same for
  ``dvel``, after removing the estimated biases.
- attitude: two-sample coning correction with the previous interval ("previous-interval
  correction", Shin 2001 eq. 2.61): ``phi_b = dtheta_k + dtheta_{k-1} x dtheta_k / 12``;
  ``q_bn(k) = q_nn * q_bn(k-1) * q_bb`` with ``q_nn`` the rotation of the n-frame over the interval
  (earth rate + transport rate at mid-interval).
- velocity: rotation (``dtheta x dvel / 2``) and sculling (``(dtheta_{k-1} x dvel_k + dvel_{k-1} x
  dtheta_k) / 12``) compensation, n-frame rotation over half the interval, gravity and Coriolis at
  the extrapolated mid-interval position and velocity (Shin 2001 eq. 2.48-2.53).
- position: mid-point rule with the radii of curvature at mid-interval.

The arithmetic is done on Python floats (about 10x faster than numpy on 3-vectors); the public
types hold numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odonetd.nav import earth
from odonetd.nav.earth import normal_gravity, radii
from odonetd.nav.rotation import dcm_to_euler, quat_multiply_floats, quat_to_dcm, quat_to_dcm_floats, rotvec_to_quat_floats

Array = np.ndarray

_WIE = earth.OMEGA_IE


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU sample at ``t_s``: angular rate (rad/s) and specific force (m/s^2) in the body frame."""

    t_s: float
    omega_ib_b: tuple[float, float, float]
    f_ib_b: tuple[float, float, float]

    @staticmethod
    def of(t_s: float, omega_ib_b, f_ib_b) -> "ImuSample":
        o = omega_ib_b
        f = f_ib_b
        return ImuSample(float(t_s), (float(o[0]), float(o[1]), float(o[2])), (float(f[0]), float(f[1]), float(f[2])))

    def interpolate(self, other: "ImuSample", t_s: float) -> "ImuSample":
        """The sample linearly interpolated at ``t_s`` between ``self`` and the later ``other``."""
        span = other.t_s - self.t_s
        a = 0.0 if span <= 0.0 else (t_s - self.t_s) / span
        b = 1.0 - a
        o0, o1, f0, f1 = self.omega_ib_b, other.omega_ib_b, self.f_ib_b, other.f_ib_b
        return ImuSample(
            t_s,
            (b * o0[0] + a * o1[0], b * o0[1] + a * o1[1], b * o0[2] + a * o1[2]),
            (b * f0[0] + a * f1[0], b * f0[1] + a * f1[1], b * f0[2] + a * f1[2]),
        )


@dataclass(frozen=True, slots=True)
class Increment:
    """Bias-compensated angle and velocity increments over one interval of ``dt_s`` seconds."""

    dt_s: float
    dtheta: tuple[float, float, float]  # rad
    dvel: tuple[float, float, float]  # m/s

    @staticmethod
    def zero() -> "Increment":
        return Increment(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@dataclass(frozen=True, slots=True)
class NavState:
    """The nominal navigation state at ``t_s``.

    ``llh`` = (lat rad, lon rad, ellipsoidal height m); ``v_n`` NED m/s; ``q_bn`` scalar-first
    quaternion with ``C_bn = quat_to_dcm(q_bn)``; ``b_g`` gyro bias rad/s and ``b_a`` accel bias
    m/s^2 in the body frame (measured = true + bias).
    """

    t_s: float
    llh: Array
    v_n: Array
    q_bn: Array
    b_g: Array
    b_a: Array

    @property
    def C_bn(self) -> Array:
        return quat_to_dcm(self.q_bn)

    @property
    def euler(self) -> Array:
        """Body (roll, pitch, yaw) in radians."""
        return dcm_to_euler(self.C_bn)

    def replace(self, **kw) -> "NavState":
        d = {k: getattr(self, k) for k in ("t_s", "llh", "v_n", "q_bn", "b_g", "b_a")}
        d.update(kw)
        return NavState(**d)


# --- float helpers --------------------------------------------------------------------------


def _rates(lat: float, h: float, vn: float, ve: float, rm: float, rn: float) -> tuple[float, float, float, float, float, float]:
    """(omega_ie_n, omega_en_n) as 6 floats (Groves 2.123, 5.44); ``rm``, ``rn`` the radii at ``lat``."""
    cl, sl = math.cos(lat), math.sin(lat)
    return (
        _WIE * cl,
        0.0,
        -_WIE * sl,
        ve / (rn + h),
        -vn / (rm + h),
        -ve * (sl / cl) / (rn + h),
    )


# --- increments -------------------------------------------------------------------------------


def increment(imu_prev: ImuSample, imu_curr: ImuSample, b_g: Array, b_a: Array, average: bool = False) -> Increment:
    """Increments over ``[imu_prev.t_s, imu_curr.t_s]`` with the biases removed.

    ``average=False`` (samples are instantaneous values): trapezoid of the two samples.
    ``average=True`` (each sample is the mean over the interval ending at its stamp, as an
    integrating IMU delivers): ``imu_curr * dt``.
    """
    dt = imu_curr.t_s - imu_prev.t_s
    o0, o1, f0, f1 = imu_prev.omega_ib_b, imu_curr.omega_ib_b, imu_prev.f_ib_b, imu_curr.f_ib_b
    if average:
        o0, f0 = o1, f1
    bg0, bg1, bg2 = b_g.tolist()
    ba0, ba1, ba2 = b_a.tolist()
    h = 0.5 * dt
    return Increment(
        dt,
        ((o0[0] + o1[0]) * h - bg0 * dt, (o0[1] + o1[1]) * h - bg1 * dt, (o0[2] + o1[2]) * h - bg2 * dt),
        ((f0[0] + f1[0]) * h - ba0 * dt, (f0[1] + f1[1]) * h - ba1 * dt, (f0[2] + f1[2]) * h - ba2 * dt),
    )


# --- mechanisation ----------------------------------------------------------------------------


def _vel_increment(fn0: float, fn1: float, fn2: float, dt: float, lat: float, h: float, vn: float, ve: float,
                   vd: float, rm: float, rn: float) -> tuple[float, float, float]:  # fmt: skip
    """The n-frame velocity increment over ``dt`` of the specific-force increment ``C_bn dv_fb``
    (``fn``), with the rates, gravity and Coriolis at (``lat``, ``h``, ``v``); ``rm``, ``rn`` the
    radii there (Shin 2001 eq. 2.49-2.53)."""
    ie0, ie1, ie2, en0, en1, en2 = _rates(lat, h, vn, ve, rm, rn)
    # (I - [zeta/2 x]) C_bn dv_fb, zeta = (w_ie + w_en) dt
    z0, z1, z2 = 0.5 * dt * (ie0 + en0), 0.5 * dt * (ie1 + en1), 0.5 * dt * (ie2 + en2)
    dn0 = fn0 - (z1 * fn2 - z2 * fn1)
    dn1 = fn1 - (z2 * fn0 - z0 * fn2)
    dn2 = fn2 - (z0 * fn1 - z1 * fn0)
    # gravity and Coriolis: g - (2 w_ie + w_en) x v
    w0, w1, w2 = 2 * ie0 + en0, 2 * ie1 + en1, 2 * ie2 + en2
    g = normal_gravity(lat, h)
    dn0 += -(w1 * vd - w2 * ve) * dt
    dn1 += -(w2 * vn - w0 * vd) * dt
    dn2 += (g - (w0 * ve - w1 * vn)) * dt
    return dn0, dn1, dn2


def mechanise(state: NavState, inc_prev: Increment, inc: Increment, t_s: float | None = None) -> NavState:
    """One mechanisation step over ``inc`` (KF-GINS insMech); ``inc_prev`` is the previous interval.

    The new state is stamped ``t_s`` (default ``state.t_s + inc.dt_s``).
    """
    dt = inc.dt_s
    lat, lon, h = state.llh.tolist()
    vn, ve, vd = state.v_n.tolist()
    q = tuple(state.q_bn.tolist())
    t0, t1, t2 = inc.dtheta
    v0, v1, v2 = inc.dvel
    p0, p1, p2 = inc_prev.dtheta
    u0, u1, u2 = inc_prev.dvel

    # velocity increment from specific force in b (rotation + sculling), Shin eq. 2.48
    a0 = 0.5 * (t1 * v2 - t2 * v1) + (p1 * v2 - p2 * v1 + u1 * t2 - u2 * t1) / 12.0
    a1 = 0.5 * (t2 * v0 - t0 * v2) + (p2 * v0 - p0 * v2 + u2 * t0 - u0 * t2) / 12.0
    a2 = 0.5 * (t0 * v1 - t1 * v0) + (p0 * v1 - p1 * v0 + u0 * t1 - u1 * t0) / 12.0
    fb0, fb1, fb2 = v0 + a0, v1 + a1, v2 + a2

    C = quat_to_dcm_floats(q)
    fn0 = C[0][0] * fb0 + C[0][1] * fb1 + C[0][2] * fb2
    fn1 = C[1][0] * fb0 + C[1][1] * fb1 + C[1][2] * fb2
    fn2 = C[2][0] * fb0 + C[2][1] * fb1 + C[2][2] * fb2

    # first pass at the previous epoch, then at the extrapolated mid-interval (KF-GINS)
    rm, rn = radii(lat)
    d0, d1, d2 = _vel_increment(fn0, fn1, fn2, dt, lat, h, vn, ve, vd, rm, rn)
    mvn, mve, mvd = vn + 0.5 * d0, ve + 0.5 * d1, vd + 0.5 * d2
    mlat = lat + 0.5 * dt * mvn / (rm + h)
    mh = h - 0.5 * dt * mvd
    d0, d1, d2 = _vel_increment(fn0, fn1, fn2, dt, mlat, mh, mvn, mve, mvd, *radii(mlat))
    nvn, nve, nvd = vn + d0, ve + d1, vd + d2

    # position: mid-point rule
    mvn, mve, mvd = 0.5 * (vn + nvn), 0.5 * (ve + nve), 0.5 * (vd + nvd)
    mlat = lat + 0.5 * dt * mvn / (rm + h)
    mh = h - 0.5 * dt * mvd
    rm_m, rn_m = radii(mlat)
    nlat = lat + dt * mvn / (rm_m + mh)
    nlon = lon + dt * mve / ((rn_m + mh) * math.cos(mlat))
    nh = h - dt * mvd

    # attitude: n-frame rotation at mid-interval and coning-corrected body rotation
    ie0, ie1, ie2, en0, en1, en2 = _rates(mlat, mh, mvn, mve, rm_m, rn_m)
    q_nn = rotvec_to_quat_floats(-(ie0 + en0) * dt, -(ie1 + en1) * dt, -(ie2 + en2) * dt)
    c0 = t0 + (p1 * t2 - p2 * t1) / 12.0
    c1 = t1 + (p2 * t0 - p0 * t2) / 12.0
    c2 = t2 + (p0 * t1 - p1 * t0) / 12.0
    q_bb = rotvec_to_quat_floats(c0, c1, c2)
    w, x, y, z = quat_multiply_floats(quat_multiply_floats(q_nn, q), q_bb)
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return NavState(
        state.t_s + dt if t_s is None else t_s,
        np.array((nlat, nlon, nh)),
        np.array((nvn, nve, nvd)),
        np.array((w * n, x * n, y * n, z * n)),
        state.b_g,
        state.b_a,
    )


def propagate(
    state: NavState,
    imu_prev: ImuSample,
    imu_curr: ImuSample,
    inc_prev: Increment | None = None,
    average: bool = False,
) -> tuple[NavState, Increment]:
    """Propagate ``state`` (valid at ``imu_prev.t_s``) to ``imu_curr.t_s``.

    Returns the new state and this interval's increment (pass it as ``inc_prev`` next time, for the
    coning and sculling corrections; ``None`` means none, as on the first step).
    """
    inc = increment(imu_prev, imu_curr, state.b_g, state.b_a, average)
    return mechanise(state, inc_prev if inc_prev is not None else Increment.zero(), inc, imu_curr.t_s), inc
