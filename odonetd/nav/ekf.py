"""The 19-state error-state extended Kalman filter of the navigation core.

Error state ``dx`` (all errors are ESTIMATE minus TRUE, Shin 2001 / KF-GINS):

====  =========  ===========================================================================
idx   name       definition
====  =========  ===========================================================================
0-2   dr_n       position error, NED metres: ``dr = D (llh_hat - llh)``, D = diag(R_M+h, (R_N+h)cos L, -1)
3-5   dv_n       velocity error, NED m/s: ``v_hat - v``
6-8   phi        attitude error (phi-angle, n-frame): ``C_bn_hat = (I - [phi x]) C_bn``
9-11  db_g       gyro bias error, body rad/s: ``b_g_hat - b_g``
12-14 db_a       accel bias error, body m/s^2: ``b_a_hat - b_a``
15    ds         pseudo-odometer scale factor error ``s_hat - s`` (speed = (1 + s) v_fwd + o)
16    do         pseudo-odometer offset error ``o_hat - o``, m/s
17    dm_pitch   mounting error about the vehicle y axis, rad  } ``C_bv_hat = (I - [mu x]) C_bv``
18    dm_yaw     mounting error about the vehicle z axis, rad  }  with ``mu = (0, dm_pitch, dm_yaw)``
====  =========  ===========================================================================

The attitude error uses the phi-angle (true-frame) formulation with the full transport-rate
coupling; the psi-angle model the paper names differs from it by the position-angle error
(about 1e-7 rad per metre), which is far below a MEMS IMU's attitude error.

Closed-loop feedback (:func:`correction` in the navigator) subtracts ``dx`` from the nominal state
after every update, so the filter's error mean is zero before each update.
"""

from __future__ import annotations

import math

import numpy as np

from odonetd.nav import earth
from odonetd.nav.earth import normal_gravity, radii
from odonetd.nav.ins import NavState
from odonetd.nav.rotation import (
    quat_conjugate,
    quat_multiply,
    quat_multiply_floats,
    quat_to_rotvec,
    rotvec_to_quat_floats,
)

Array = np.ndarray

N = 19
POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
BG = slice(9, 12)
BA = slice(12, 15)
ODO_SCALE = 15
ODO_OFFSET = 16
MOUNT_PITCH = 17
MOUNT_YAW = 18
MOUNT = slice(17, 19)
VEL_H = slice(3, 5)  # north and east velocity
PHI_N, PHI_E, PHI_D = 6, 7, 8
LEVEL = slice(6, 8)  # the tilt: phi_n, phi_e
HEADING = PHI_D
ODO = slice(15, 17)  # pseudo-odometer scale and offset
CALIB = slice(15, 19)  # the installation: odometer scale and offset, mounting pitch and yaw
STATE_NAMES = (
    "dr_n", "dr_e", "dr_d", "dv_n", "dv_e", "dv_d", "phi_n", "phi_e", "phi_d",
    "dbg_x", "dbg_y", "dbg_z", "dba_x", "dba_y", "dba_z", "odo_scale", "odo_offset", "mount_pitch", "mount_yaw",
)  # fmt: skip

_WIE = earth.OMEGA_IE

# flat indices of the entries of F that change from step to step (filled by fill_dynamics)
_BLOCKS = ((0, 0), (0, 3), (3, 0), (3, 3), (3, 6), (3, 12), (6, 0), (6, 3), (6, 6), (6, 9))
_IDX = np.array([(r + i) * N + (c + j) for (r, c) in _BLOCKS for i in range(3) for j in range(3)])


def dynamics_matrix(
    lat: float, h: float, v_n, C_bn: Array, f_b, tau_g_s: float, tau_a_s: float, out: Array | None = None
) -> Array:
    """Continuous-time error dynamics ``F`` (19x19) at the nominal state (KF-GINS insPropagation).

    ``f_b`` is the bias-compensated specific force in the body frame. Signs follow the error
    definitions in the module docstring (bias errors estimate-minus-true, hence +C_bn into phi and
    -C_bn into dv).
    """
    F = np.zeros((N, N)) if out is None else out
    vn, ve, vd = float(v_n[0]), float(v_n[1]), float(v_n[2])
    rm, rn = radii(lat)
    rmh, rnh = rm + h, rn + h
    sl, cl = math.sin(lat), math.cos(lat)
    tl = sl / cl
    g = normal_gravity(lat, h)
    c = C_bn
    fn0 = c[0, 0] * f_b[0] + c[0, 1] * f_b[1] + c[0, 2] * f_b[2]
    fn1 = c[1, 0] * f_b[0] + c[1, 1] * f_b[1] + c[1, 2] * f_b[2]
    fn2 = c[2, 0] * f_b[0] + c[2, 1] * f_b[1] + c[2, 2] * f_b[2]
    w_in0 = _WIE * cl + ve / rnh
    w_in1 = -vn / rmh
    w_in2 = -_WIE * sl - ve * tl / rnh
    c00, c01, c02 = float(c[0, 0]), float(c[0, 1]), float(c[0, 2])
    c10, c11, c12 = float(c[1, 0]), float(c[1, 1]), float(c[1, 2])
    c20, c21, c22 = float(c[2, 0]), float(c[2, 1]), float(c[2, 2])
    vals = [
        # F_rr
        -vd / rmh, 0.0, vn / rmh,
        ve * tl / rnh, -(vd + vn * tl) / rnh, ve / rnh,
        0.0, 0.0, 0.0,
        # F_rv = I
        1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0,
        # F_vr
        -2 * ve * _WIE * cl / rmh - ve * ve / (rmh * rnh * cl * cl), 0.0, vn * vd / (rmh * rmh) - ve * ve * tl / (rnh * rnh),
        2 * _WIE * (vn * cl - vd * sl) / rmh + vn * ve / (rmh * rnh * cl * cl), 0.0, (ve * vd + vn * ve * tl) / (rnh * rnh),
        2 * _WIE * ve * sl / rmh, 0.0, -ve * ve / (rnh * rnh) - vn * vn / (rmh * rmh) + 2 * g / (math.sqrt(rm * rn) + h),
        # F_vv
        vd / rmh, -2 * (_WIE * sl + ve * tl / rnh), vn / rmh,
        2 * _WIE * sl + ve * tl / rnh, (vd + vn * tl) / rnh, 2 * _WIE * cl + ve / rnh,
        -2 * vn / rmh, -2 * (_WIE * cl + ve / rnh), 0.0,
        # F_vphi = [f_n x]
        0.0, -fn2, fn1, fn2, 0.0, -fn0, -fn1, fn0, 0.0,
        # F_v,ba = -C_bn
        -c00, -c01, -c02, -c10, -c11, -c12, -c20, -c21, -c22,
        # F_phi,r
        -_WIE * sl / rmh, 0.0, ve / (rnh * rnh),
        0.0, 0.0, -vn / (rmh * rmh),
        -_WIE * cl / rmh - ve / (rmh * rnh * cl * cl), 0.0, -ve * tl / (rnh * rnh),
        # F_phi,v
        0.0, 1.0 / rnh, 0.0, -1.0 / rmh, 0.0, 0.0, 0.0, -tl / rnh, 0.0,
        # F_phiphi = -[w_in x]
        0.0, w_in2, -w_in1, -w_in2, 0.0, w_in0, w_in1, -w_in0, 0.0,
        # F_phi,bg = +C_bn
        c00, c01, c02, c10, c11, c12, c20, c21, c22,
    ]  # fmt: skip
    F.flat[_IDX] = vals
    if out is None or F[9, 9] == 0.0:
        F[BG, BG] = np.eye(3) * (-1.0 / tau_g_s)
        F[BA, BA] = np.eye(3) * (-1.0 / tau_a_s)
    return F


def _inv_small(S: Array) -> Array:
    """Inverse of a 1x1, 2x2 or 3x3 symmetric positive definite matrix (adjugate; general solve above)."""
    m = S.shape[0]
    if m == 1:
        return 1.0 / S
    if m == 2:
        (a, b), (c, d) = S.tolist()
        det = a * d - b * c
        return np.array(((d / det, -b / det), (-c / det, a / det)))
    if m == 3:
        (a, b, c), (d, e, f), (g, h, i) = S.tolist()
        A_, B_, C_ = e * i - f * h, -(d * i - f * g), d * h - e * g
        det = a * A_ + b * B_ + c * C_
        r = 1.0 / det
        return np.array(
            (
                (A_ * r, -(b * i - c * h) * r, (b * f - c * e) * r),
                (B_ * r, (a * i - c * g) * r, -(a * f - c * d) * r),
                (C_ * r, -(a * h - b * g) * r, (a * e - b * d) * r),
            )
        )
    return np.linalg.inv(S)


class Ekf:
    """Covariance bookkeeping of the error-state filter (the nominal state lives in the navigator).

    The covariance is propagated lazily, as PX4 EKF2 predicts it on down-sampled IMU data: the
    strapdown integrates every sample, :meth:`predict` only accumulates the interval (its specific
    force averaged) until ``propagate_interval_s`` are pending or something reads :attr:`P` (an
    update, a reset), and then propagates it in one step with ``Phi = I + F T + (F T)^2 / 2`` (the
    series of ``exp(F T)`` to second order: over 0.1 s the velocity's coupling of attitude into
    position counts) and ``Q = diag(q) T`` (the white-noise densities in ``q`` are isotropic per
    3-block, so ``G Qc G^T = Qc``). A change of ``q`` (compared by identity: the navigator's are
    cached per situation) propagates what is pending with the old one; ``propagate_interval_s`` 0
    propagates every call. Each propagation is followed by :meth:`condition`, with the
    positive-definite check every ``pd_check_every``-th. ``update`` gates each component by its
    normalised innovation squared and applies the rest in Joseph form.
    """

    def __init__(self, P0: Array, q_density: Array, tau_g_s: float, tau_a_s: float, min_variance: float = 1e-14,
                 propagate_interval_s: float = 0.0, pd_check_every: int = 50):  # fmt: skip
        P0 = np.array(P0, dtype=float)
        if P0.shape != (N, N):
            raise ValueError(f"Ekf: P0 has shape {P0.shape}, expected ({N}, {N})")
        self._P = 0.5 * (P0 + P0.T)
        self.q_density = np.array(q_density, dtype=float)
        self.tau_g_s = float(tau_g_s)
        self.tau_a_s = float(tau_a_s)
        self.min_variance = float(min_variance)
        self.propagate_interval_s = float(propagate_interval_s)
        self.pd_check_every = int(pd_check_every)
        self._F = np.zeros((N, N))
        self._Phi = np.zeros((N, N))
        self._diag = np.arange(N) * (N + 1)
        self.repairs = 0
        self.propagations = 0
        # the interval not yet propagated: its length, sum of f_b dt, the latest nominal state, q
        self._pend_dt = 0.0
        self._pend_fdt = [0.0, 0.0, 0.0]
        self._pend_args: tuple | None = None

    @property
    def P(self) -> Array:
        """The covariance at the nominal state's time (what is pending is propagated first)."""
        if self._pend_args is not None:
            self._propagate()
        return self._P

    @P.setter
    def P(self, value: Array) -> None:
        self._P = value

    @property
    def P_lagged(self) -> Array:
        """The covariance as last propagated or updated, at most ``propagate_interval_s`` behind the nominal
        state, without propagating: the solution's standard deviations read it, so that reading
        them never changes when the filter propagates (the daemon and the evaluation, which read
        the solution at different rates, compute the same)."""
        return self._P

    def predict(self, lat: float, h: float, v_n, C_bn: Array, f_b, dt: float, q_density: Array | None = None) -> None:
        """Propagate P over ``dt`` seconds (lazily, see the class docstring); ``q_density`` (N,)
        replaces the default noise densities."""
        if dt <= 0.0:
            return
        q = self.q_density if q_density is None else q_density
        pend = self._pend_args
        if pend is not None and pend[4] is not q:  # the noise changed: what is pending goes with the old one
            self._propagate()
        fdt = self._pend_fdt
        fdt[0] += float(f_b[0]) * dt
        fdt[1] += float(f_b[1]) * dt
        fdt[2] += float(f_b[2]) * dt
        self._pend_dt += dt
        self._pend_args = (lat, h, v_n, C_bn, q)
        if self._pend_dt >= self.propagate_interval_s - 1e-9:
            self._propagate()

    def _propagate(self) -> None:
        lat, h, v_n, C_bn, q = self._pend_args
        T = self._pend_dt
        fdt = self._pend_fdt
        f_b = (fdt[0] / T, fdt[1] / T, fdt[2] / T)
        self._pend_args = None
        self._pend_dt = 0.0
        self._pend_fdt = [0.0, 0.0, 0.0]
        F = dynamics_matrix(lat, h, v_n, C_bn, f_b, self.tau_g_s, self.tau_a_s, out=self._F)
        FT = F * T
        Phi = self._Phi
        np.matmul(FT, FT, out=Phi)
        Phi *= 0.5
        Phi += FT
        Phi.flat[self._diag] += 1.0  # Phi = I + F T + (F T)^2 / 2
        P = Phi @ self._P @ Phi.T
        P.flat[self._diag] += q * T
        self._P = P
        self.propagations += 1
        self.condition(self.propagations % self.pd_check_every == 0)

    def add_noise(self, var: Array) -> None:
        self.P.flat[self._diag] += var

    def markov_step(self, i: int, phi: float, sd: float) -> None:
        """Propagate error state ``i`` as a first-order Gauss-Markov process uncoupled from the other
        states' dynamics: ``x -> phi x + w``, ``phi = exp(-dt / tau)``, ``E[w^2] = sd^2 (1 - phi^2)``
        (Brown & Hwang, first-order Gauss-Markov process, discrete model): row and column ``i`` of P
        scale by ``phi``, its variance gains ``sd^2 (1 - phi^2)``."""
        P = self.P
        P[i, :] *= phi
        P[:, i] *= phi
        P[i, i] += sd * sd * (1.0 - phi * phi)

    def update(
        self,
        y: Array,
        H: Array,
        r: Array,
        gate: float,
        held: Array | None = None,
        soft: Array | None = None,
        r_gate: Array | None = None,
    ) -> tuple[Array | None, Array, Array]:
        """Gated Joseph-form update with innovation ``y = h(x_hat) - z`` and Jacobian ``H = dh/d(dx)``.

        ``r`` are the measurement variances (diagonal R). A component whose NIS ``y_i^2 / S_ii``
        exceeds ``gate`` is left out. ``held`` (bool, N) marks states held (Schmidt "consider"
        states): their gain is zero, their uncertainty still enters S, and the Joseph form keeps P
        right for that suboptimal gain. ``soft`` (bool, m) marks components that, if over the gate,
        are used anyway with ``r`` inflated so that their NIS equals the gate. ``r_gate``, if given,
        are the variances the NIS is computed with instead of ``r`` (the gate judges one measurement
        by its own error; ``r`` may weigh it as several, :meth:`Navigator.add_speed`).
        Returns ``(dx or None, nis, accepted)``; ``accepted`` is False for soft-used components.
        """
        if len(y) == 1:
            return self._update_scalar(float(y[0]), H[0], float(r[0]), gate, held, soft is not None and bool(soft[0]),
                                       float(r[0] if r_gate is None else r_gate[0]))  # fmt: skip
        P = self.P
        PHt = P @ H.T
        hph = (H * PHt.T).sum(axis=1)
        nis = y * y / (hph + (r if r_gate is None else r_gate))
        accepted = nis <= gate
        if soft is not None and soft.any():
            inflate = soft & ~accepted
            if inflate.any():
                r = r.copy()
                r[inflate] = y[inflate] ** 2 / gate - hph[inflate]
                use = accepted | inflate
                return self._apply(y, H, r, PHt, use, held), nis, accepted
        if not accepted.any():
            return None, nis, accepted
        return self._apply(y, H, r, PHt, accepted, held), nis, accepted

    def _update_scalar(
        self, y: float, h: Array, r: float, gate: float, held: Array | None, soft: bool, r_gate: float
    ) -> tuple[Array | None, Array, Array]:
        """:meth:`update` for one component (the speed measurements): the same algebra on vectors,
        ``u = P h``, ``s = h u + r``, ``k = u / s``, and P + X + X^T with ``X = (s k / 2 - u) k^T``
        (see :meth:`_apply`)."""
        u = self.P @ h
        hph = float(h @ u)
        s = hph + r
        nis = y * y / (hph + r_gate)
        accepted = nis <= gate
        if not accepted:
            if not soft:
                return None, np.array((nis,)), np.array((False,))
            s = y * y / gate  # r inflated so that the NIS equals the gate
        k = u / s
        if held is not None:
            k[held] = 0.0
        dx = k * y
        X = np.multiply.outer(0.5 * s * k - u, k)
        P_new = X + X.T
        P_new += self.P
        self.P = P_new
        return dx, np.array((nis,)), np.array((accepted,))

    def _apply(self, y: Array, H: Array, r: Array, PHt: Array, use: Array, held: Array | None) -> Array:
        P = self.P
        m = int(use.sum())
        if m < len(y):
            H = H[use]
            y = y[use]
            r = r[use]
            PHt = PHt[:, use]
        S = H @ PHt
        S.flat[:: m + 1] += r
        K = PHt @ _inv_small(S)
        if held is not None:
            K[held] = 0.0
        dx = K @ y
        # Joseph form A P A^T + K R K^T, A = I - K H, expanded with U = P H^T, S = H P H^T + R:
        # P - K U^T - U K^T + K S K^T = P + X + X^T with X = (K S / 2 - U) K^T. Exact for any gain
        # (held rows zeroed included) and symmetric by construction; one N x m x N product
        # instead of two N^3 ones.
        X = (0.5 * (K @ S) - PHt) @ K.T
        P_new = X + X.T
        P_new += P
        self.P = P_new
        return dx

    def condition(self, full_check: bool) -> bool:
        """Symmetrise, floor the diagonal, and (if ``full_check``) verify P is positive definite.

        Returns True when P had to be repaired.
        """
        P = self.P + self.P.T
        P *= 0.5
        self.P = P
        d = P.diagonal()
        repaired = False
        if not math.isfinite(float(d.sum())):  # a NaN or an infinite variance (or ones summing past 1e308)
            raise FloatingPointError("Ekf: covariance has non-finite elements")
        if d.min() < self.min_variance:
            P.flat[self._diag] = np.maximum(d, self.min_variance)
            repaired = True
        if full_check:
            try:
                np.linalg.cholesky(P)
            except np.linalg.LinAlgError:
                w, V = np.linalg.eigh(P)
                w = np.maximum(w, self.min_variance)
                P = (V * w) @ V.T
                P = 0.5 * (P + P.T)
                repaired = True
            self.P = P
        if repaired:
            self.repairs += 1
        return repaired

    def reset_block(self, idx: slice | list[int], variances) -> None:
        """Forget the correlations of the states ``idx`` and give them new variances."""
        ii = np.arange(N)[idx]
        self.P[ii, :] = 0.0
        self.P[:, ii] = 0.0
        self.P[ii, ii] = variances


# --- mapping between the nominal state and the error state -----------------------------------


def correct(state, dx: Array):
    """Closed-loop feedback: the nominal state with the estimated errors ``dx[0:15]`` removed.

    (``llh -= D^-1 dr``, ``v -= dv``, ``C_bn <- Exp(phi) C_bn``, ``b -= db``; Shin 2001 eq. 3.71.)
    The odometer and mounting entries are fed back by the navigator, which owns those estimates.
    """
    d = dx.tolist()
    lat, lon, h = state.llh.tolist()
    rm, rn = radii(lat)
    llh = np.array((lat - d[0] / (rm + h), lon - d[1] / ((rn + h) * math.cos(lat)), h + d[2]))
    w, x, y, z = quat_multiply_floats(rotvec_to_quat_floats(d[6], d[7], d[8]), state.q_bn.tolist())
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    vn, ve, vd = state.v_n.tolist()
    g0, g1, g2 = state.b_g.tolist()
    a0, a1, a2 = state.b_a.tolist()
    return NavState(
        state.t_s,
        llh,
        np.array((vn - d[3], ve - d[4], vd - d[5])),
        np.array((w * n, x * n, y * n, z * n)),
        np.array((g0 - d[9], g1 - d[10], g2 - d[11])),
        np.array((a0 - d[12], a1 - d[13], a2 - d[14])),
    )


def perturb(state, dx: Array):
    """The state whose error relative to ``state`` is ``dx[0:15]`` (inverse of :func:`error`; for tests)."""
    return correct(state, dx)


def error(hat, true) -> Array:
    """The error state ``dx[0:15]`` of the estimate ``hat`` relative to ``true`` (for tests)."""
    lat, h = float(hat.llh[0]), float(hat.llh[2])
    rm, rn = radii(lat)
    d = hat.llh - true.llh
    dr = np.array((d[0] * (rm + h), d[1] * (rn + h) * math.cos(lat), -d[2]))
    phi = quat_to_rotvec(quat_multiply(true.q_bn, quat_conjugate(hat.q_bn)))
    return np.concatenate((dr, hat.v_n - true.v_n, phi, hat.b_g - true.b_g, hat.b_a - true.b_a))
