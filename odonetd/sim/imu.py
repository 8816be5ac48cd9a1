"""Simulated IMU samples: exact rates and specific forces of a mounted IMU, then sensor errors.

Sample conventions (what an INS must assume to reproduce the truth), chosen per simulation:

- ``"instant"`` (the default of :func:`odonetd.sim.simulate`, matching
  ``odonetd.nav.config``'s ``imu.sample_convention``): sample ``k`` is the exact instantaneous
  ``omega_ib_b`` and ``f_ib_b`` at its stamp ``t_k``; an INS integrates the trapezoid of two
  samples (an O(dt^3) error per step in tight turns);
- ``"average"``: sample ``k`` is the **average over the interval (t_k - dt, t_k]** (the angle
  and velocity increments divided by dt, as an integrating IMU delivers them), computed with
  4-node Gauss-Legendre quadrature of the exact analytic values, so the increments are exact
  to ~1e-12 and an INS reproduces the truth to its own algorithm error only.

Measured with :mod:`odonetd.nav.ins` on noise-free samples (tests/sim/test_simulator.py):
urban_loop at 50 Hz, 226 s: 1.6 cm ("average") and 0.20 m ("instant", trapezoid error) of
horizontal error; highway, 245 s: 3.6 mm and 8.7 cm; the "average" error falls as dt^2
(1 mm at 200 Hz), i.e. it is the INS's second-order algorithm error, not the simulator's.

Errors (:class:`ImuErrors`), applied in this order to each clean sample ``x``:
``y = (1 + scale) * x + bias_const + bias_gm(t) + white (+ road vibration + wheel line)``, then faults (bias step / stuck axis),
quantisation to a least significant bit, and saturation at a range. White noise is given as a
density (gyro ARW in rad/sqrt(s), accel VRW in m/s/sqrt(s)): the per-sample standard deviation
of an averaged sample is ``density / sqrt(dt)``. The Gauss-Markov biases are first-order with
standard deviation ``sigma`` and correlation time ``tau``, started from their stationary
distribution.

The wheel line (off by default) is the vibration a car's turning wheels put into the body (tyre
non-uniformity, imbalance): on every axis a sinusoid at the wheel's rotation frequency
``f = k v`` and one at ``2 f``, ``k = 1 / (2 pi r)`` Hz per m/s, with the phase of the wheel's
angle ``2 pi k integral(v dt)``. The real drives carry it (:mod:`odonetd.speed.wheel_line`; k =
0.55 Hz per m/s on the WID car); :meth:`ImuErrors.with_wheel_line` gives amplitudes of the order
found on them (``tools/wheel_line_report.py``, and at 7-11 m/s a first harmonic of 0.03-0.12 m/s^2
and 1-7 mrad/s per axis, by a 256-sample FFT of steady cruising). Without it the simulated
vibration has no speed cue but its level, which a network trained on real drives need not read.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from odonetd.sim.trajectory import Trajectory, point_state

Array = np.ndarray

DEG = np.pi / 180.0
DEG_PER_SQRT_H = DEG / 60.0  # 1 deg/sqrt(h) in rad/sqrt(s)
MPS_PER_SQRT_H = 1.0 / 60.0  # 1 m/s/sqrt(h) in m/s/sqrt(s)
DEG_PER_H = DEG / 3600.0
MG = 9.80665e-3

_GL_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GL_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])


@dataclass(frozen=True)
class ImuFault:
    """A fault on one axis from ``t_start_s`` to ``t_end_s``.

    ``kind="bias_step"`` adds ``value`` (rad/s or m/s^2); ``kind="stuck"`` holds the axis at
    ``value`` (or at the last sample before the fault when ``value`` is nan).
    """

    kind: str  # "bias_step" | "stuck"
    sensor: str  # "gyro" | "accel"
    axis: int  # 0, 1, 2 (IMU body axes)
    t_start_s: float
    t_end_s: float = float("inf")
    value: float = float("nan")

    def __post_init__(self) -> None:
        if self.kind not in ("bias_step", "stuck"):
            raise ValueError(f"ImuFault.kind {self.kind!r}: must be 'bias_step' or 'stuck'")
        if self.sensor not in ("gyro", "accel"):
            raise ValueError(f"ImuFault.sensor {self.sensor!r}: must be 'gyro' or 'accel'")
        if self.axis not in (0, 1, 2):
            raise ValueError(f"ImuFault.axis {self.axis!r}: must be 0, 1 or 2")
        if self.kind == "bias_step" and not np.isfinite(self.value):
            raise ValueError("ImuFault: a bias_step needs a finite value")


def _vec3(x) -> tuple[float, float, float]:
    a = np.broadcast_to(np.asarray(x, dtype=float), (3,))
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class ImuErrors:
    """Sensor error model; the default is a perfect IMU."""

    arw_rad_per_sqrt_s: float = 0.0  # gyro white noise density
    vrw_mps_per_sqrt_s: float = 0.0  # accel white noise density
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # constant (turn-on) bias
    accel_bias_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_gm_sigma_rad_s: float = 0.0  # Gauss-Markov bias instability
    gyro_gm_tau_s: float = 3600.0
    accel_gm_sigma_mps2: float = 0.0
    accel_gm_tau_s: float = 3600.0
    gyro_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)  # scale factor errors (fraction)
    accel_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_lsb_rad_s: float = 0.0  # quantisation step, 0 = none
    accel_lsb_mps2: float = 0.0
    gyro_range_rad_s: float = float("inf")  # saturation
    accel_range_mps2: float = float("inf")
    # road vibration: a Gauss-Markov disturbance per axis (correlation time vibration_tau_s)
    # whose rms scales with the forward speed (the given rms at 10 m/s, capped at 1.5x); zero
    # at a standstill. It is not part of the truth trajectory (like noise).
    vibration_accel_rms_mps2: float = 0.0
    vibration_gyro_rms_rad_s: float = 0.0
    vibration_tau_s: float = 0.05
    # > 0: the vibration through a 2nd-order Butterworth high-pass at this corner (a body that
    # shakes about its mean position: no velocity random walk below the corner); 0: as generated
    vibration_highpass_hz: float = 0.0
    # wheel line (module docstring): k in Hz per m/s (0 = none), the amplitude of the first and
    # second harmonic per IMU axis at 10 m/s, scaled with the speed like the vibration
    wheel_line_k_hz_per_mps: float = 0.0
    wheel_line_accel_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wheel_line_gyro_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wheel_line_second_harmonic: float = 0.7  # amplitude of 2 f relative to f
    faults: tuple[ImuFault, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("gyro_bias_rad_s", "accel_bias_mps2", "gyro_scale", "accel_scale", "wheel_line_accel_mps2", "wheel_line_gyro_rad_s"):
            object.__setattr__(self, name, _vec3(getattr(self, name)))
        for name in ("arw_rad_per_sqrt_s", "vrw_mps_per_sqrt_s", "gyro_gm_sigma_rad_s", "accel_gm_sigma_mps2", "gyro_lsb_rad_s", "accel_lsb_mps2", "vibration_accel_rms_mps2", "vibration_gyro_rms_rad_s", "wheel_line_k_hz_per_mps", "wheel_line_second_harmonic", "vibration_highpass_hz"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"ImuErrors.{name} = {getattr(self, name)!r}: must be >= 0")
        for name in ("gyro_gm_tau_s", "accel_gm_tau_s", "gyro_range_rad_s", "accel_range_mps2", "vibration_tau_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ImuErrors.{name} = {getattr(self, name)!r}: must be > 0")
        for name in ("wheel_line_accel_mps2", "wheel_line_gyro_rad_s"):
            if not all(a >= 0.0 for a in getattr(self, name)):
                raise ValueError(f"ImuErrors.{name} = {getattr(self, name)!r}: amplitudes must be >= 0")
        object.__setattr__(self, "faults", tuple(self.faults))

    def with_wheel_line(self, k_hz_per_mps: float = 0.55) -> "ImuErrors":
        """These errors plus a wheel line of the real drives' order (module docstring): per axis
        (x, y, z) 0.06 / 0.08 / 0.06 m/s^2 and 4 / 2 / 1.5 mrad/s at 10 m/s."""
        return replace(self, wheel_line_k_hz_per_mps=k_hz_per_mps, wheel_line_accel_mps2=(0.06, 0.08, 0.06),
                       wheel_line_gyro_rad_s=(0.004, 0.002, 0.0015))

    @staticmethod
    def perfect() -> "ImuErrors":
        return ImuErrors()

    @staticmethod
    def consumer_mems(**overrides) -> "ImuErrors":
        """A consumer MEMS IMU (Xsens-DOT / BMI-class): ARW 0.3 deg/sqrt(h), VRW 0.05 m/s/sqrt(h),
        turn-on biases of about 0.1-0.3 deg/s and 20-50 mg, bias instability 10 deg/h and 0.5 mg
        with 1 h correlation time. ``overrides`` replace any field."""
        base = dict(
            arw_rad_per_sqrt_s=0.3 * DEG_PER_SQRT_H,
            vrw_mps_per_sqrt_s=0.05 * MPS_PER_SQRT_H,
            gyro_bias_rad_s=(0.15 * DEG, -0.25 * DEG, 0.1 * DEG),
            accel_bias_mps2=(0.03 * 9.80665, -0.02 * 9.80665, 0.05 * 9.80665),
            gyro_gm_sigma_rad_s=10.0 * DEG_PER_H,
            gyro_gm_tau_s=3600.0,
            accel_gm_sigma_mps2=0.5 * MG,
            accel_gm_tau_s=3600.0,
        )
        base.update(overrides)
        return ImuErrors(**base)


@dataclass(frozen=True)
class ImuSamples:
    t_s: Array  # (N,)
    omega_ib_b: Array  # (N, 3) rad/s, with errors
    f_ib_b: Array  # (N, 3) m/s^2, with errors
    omega_ib_b_true: Array  # (N, 3) error-free samples (same convention)
    f_ib_b_true: Array  # (N, 3)
    gyro_bias_b: Array  # (N, 3) planted bias (constant + Gauss-Markov, without faults)
    accel_bias_b: Array  # (N, 3)
    convention: str  # "average" or "instant"

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t_s)))


def clean_samples(
    traj: Trajectory, t: Array, dt: float, C_bv: Array, l_imu_v: Array, convention: str = "average", chunk: int = 20000
) -> tuple[Array, Array]:
    """Error-free ``omega_ib_b`` and ``f_ib_b`` at the sample times ``t`` (trajectory time)."""
    if convention not in ("average", "instant"):
        raise ValueError(f"IMU sample convention {convention!r}: must be 'average' or 'instant'")
    C_vb = np.asarray(C_bv, dtype=float).T
    n = t.size
    omega = np.empty((n, 3))
    f = np.empty((n, 3))
    for a in range(0, n, chunk):
        tt = t[a : a + chunk]
        if convention == "instant":
            ps = point_state(traj, tt, l_imu_v)
            omega[a : a + chunk] = ps.omega_iv_v @ C_vb.T
            f[a : a + chunk] = ps.f_v @ C_vb.T
            continue
        nodes = (tt[:, None] - 0.5 * dt + 0.5 * dt * _GL_X[None, :]).ravel()
        ps = point_state(traj, nodes, l_imu_v)
        w = ps.omega_iv_v.reshape(tt.size, 4, 3)
        fv = ps.f_v.reshape(tt.size, 4, 3)
        omega[a : a + chunk] = (0.5 * np.einsum("k,nkj->nj", _GL_W, w)) @ C_vb.T
        f[a : a + chunk] = (0.5 * np.einsum("k,nkj->nj", _GL_W, fv)) @ C_vb.T
    return omega, f


def _gauss_markov(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float) -> Array:
    """(n, 3) first-order Gauss-Markov series with stationary standard deviation ``sigma``."""
    if sigma == 0.0:
        return np.zeros((n, 3))
    phi = np.exp(-dt / tau)
    q = sigma * np.sqrt(1.0 - phi * phi)
    w = rng.standard_normal((n, 3)) * q
    w[0] = rng.standard_normal(3) * sigma  # stationary start
    # b_k = phi b_{k-1} + w_k, vectorised per block: b_k = phi^k (b_0 + sum_j phi^-j w_j) within a
    # block whose length keeps phi^-L below e^30
    out = np.empty((n, 3))
    block = max(1, int(30.0 * tau / dt))
    b_prev = np.zeros(3)
    for a in range(0, n, block):
        ww = w[a : a + block].copy()
        if a == 0:
            b_prev = ww[0] / phi  # so that b_0 = w_0 (stationary draw)
            ww[0] = 0.0
        k = np.arange(1, ww.shape[0] + 1)[:, None]
        scaled = ww * phi ** (-k)
        out[a : a + block] = phi**k * (b_prev[None, :] + np.cumsum(scaled, axis=0))
        b_prev = out[a + ww.shape[0] - 1]
    return out


def _speed_scale(speed_mps: Array) -> Array:
    """(N, 1) gain of the road vibration and the wheel line: the speed / 10 m/s, capped at 1.5, 0 at rest."""
    return np.clip(np.asarray(speed_mps, dtype=float) / 10.0, 0.0, 1.5)[:, None]


def high_pass(x: Array, dt: float, corner_hz: float) -> Array:
    """(N, k) ``x`` through a 2nd-order Butterworth high-pass (bilinear transform with the corner
    pre-warped; zero initial state), column by column."""
    if not 0.0 < corner_hz < 0.5 / dt:
        raise ValueError(f"high-pass corner {corner_hz!r} Hz: must be in (0, {0.5 / dt:g}) (Nyquist)")
    K = np.tan(np.pi * corner_hz * dt)
    norm = 1.0 / (1.0 + np.sqrt(2.0) * K + K * K)
    b0, b1, b2 = norm, -2.0 * norm, norm
    a1, a2 = 2.0 * (K * K - 1.0) * norm, (1.0 - np.sqrt(2.0) * K + K * K) * norm
    y = np.zeros_like(x)
    x1 = x2 = y1 = y2 = np.zeros(x.shape[1])
    for i in range(x.shape[0]):  # direct form I
        y[i] = b0 * x[i] + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        x2, x1, y2, y1 = x1, x[i], y1, y[i]
    return y


def wheel_line(t: Array, speed_mps: Array, err: ImuErrors, rng: np.random.Generator) -> tuple[Array, Array]:
    """(accel, gyro) (N, 3) of the wheel line (module docstring): on axis j,
    ``a_j s(v) [sin(phi + p_j) + h sin(2 phi + q_j)]`` with ``phi = 2 pi k integral(v dt)`` (the
    wheel's angle, trapezoid), ``s(v) = clip(v / 10, 0, 1.5)`` and random phases p, q per axis."""
    v = np.clip(speed_mps, 0.0, None)
    dphi = np.concatenate([[0.0], 0.5 * (v[1:] + v[:-1]) * np.diff(t)])
    phi = 2.0 * np.pi * err.wheel_line_k_hz_per_mps * np.cumsum(dphi)
    scale = _speed_scale(v)
    p = rng.uniform(0.0, 2.0 * np.pi, (2, 2, 3))  # (accel/gyro, harmonic, axis)
    h = err.wheel_line_second_harmonic
    out = []
    for i, amp in enumerate((err.wheel_line_accel_mps2, err.wheel_line_gyro_rad_s)):
        wave = np.sin(phi[:, None] + p[i, 0][None, :]) + h * np.sin(2.0 * phi[:, None] + p[i, 1][None, :])
        out.append(scale * np.asarray(amp)[None, :] * wave)
    return out[0], out[1]


def apply_errors(
    t: Array,
    omega_true: Array,
    f_true: Array,
    err: ImuErrors,
    rng: np.random.Generator,
    speed_mps: Array | None = None,
) -> tuple[Array, Array, Array, Array]:
    """Measured (omega, f) and the planted (gyro, accel) bias series. ``speed_mps`` scales the
    road vibration (none when not given)."""
    n = t.size
    dt = float(np.median(np.diff(t))) if n > 1 else 0.01
    bg = np.asarray(err.gyro_bias_rad_s)[None, :] + _gauss_markov(rng, n, dt, err.gyro_gm_sigma_rad_s, err.gyro_gm_tau_s)
    ba = np.asarray(err.accel_bias_mps2)[None, :] + _gauss_markov(rng, n, dt, err.accel_gm_sigma_mps2, err.accel_gm_tau_s)
    wg = rng.standard_normal((n, 3)) * (err.arw_rad_per_sqrt_s / np.sqrt(dt))
    wa = rng.standard_normal((n, 3)) * (err.vrw_mps_per_sqrt_s / np.sqrt(dt))
    omega = (1.0 + np.asarray(err.gyro_scale))[None, :] * omega_true + bg + wg
    f = (1.0 + np.asarray(err.accel_scale))[None, :] * f_true + ba + wa
    if speed_mps is not None and (err.vibration_accel_rms_mps2 > 0 or err.vibration_gyro_rms_rad_s > 0):
        scale = _speed_scale(speed_mps)
        vib_f = scale * _gauss_markov(rng, n, dt, err.vibration_accel_rms_mps2, err.vibration_tau_s)
        vib_w = scale * _gauss_markov(rng, n, dt, err.vibration_gyro_rms_rad_s, err.vibration_tau_s)
        if err.vibration_highpass_hz > 0.0:
            vib_f, vib_w = high_pass(vib_f, dt, err.vibration_highpass_hz), high_pass(vib_w, dt, err.vibration_highpass_hz)
        f, omega = f + vib_f, omega + vib_w
    if speed_mps is not None and err.wheel_line_k_hz_per_mps > 0.0:
        f_line, omega_line = wheel_line(t, np.asarray(speed_mps, dtype=float), err, rng)
        f, omega = f + f_line, omega + omega_line
    for fault in err.faults:
        arr = omega if fault.sensor == "gyro" else f
        sel = (t >= fault.t_start_s) & (t < fault.t_end_s)
        if not sel.any():
            continue
        if fault.kind == "bias_step":
            arr[sel, fault.axis] += fault.value
        else:
            first = int(np.flatnonzero(sel)[0])
            held = fault.value if np.isfinite(fault.value) else arr[max(first - 1, 0), fault.axis]
            arr[sel, fault.axis] = held
    if err.gyro_lsb_rad_s > 0:
        omega = np.round(omega / err.gyro_lsb_rad_s) * err.gyro_lsb_rad_s
    if err.accel_lsb_mps2 > 0:
        f = np.round(f / err.accel_lsb_mps2) * err.accel_lsb_mps2
    omega = np.clip(omega, -err.gyro_range_rad_s, err.gyro_range_rad_s)
    f = np.clip(f, -err.accel_range_mps2, err.accel_range_mps2)
    return omega, f, bg, ba
