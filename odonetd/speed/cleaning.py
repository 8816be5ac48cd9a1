"""Data cleaning for OdoNet, one implementation shared by training and by the daemon.

Two steps (paper sec. III.A):

1. :func:`resample` brings the IMU from its native rate (100 Hz, 120 Hz, ...) to the model's
   50 Hz with a proper anti-alias low-pass: a Blackman-windowed sinc evaluated at the exact
   time offset between every output instant and every input sample, normalised to unit DC gain.
   The kernel is symmetric in time, so the result is zero-phase (no delay): this is the offline
   path for files (training, the drive-to-recording converter). The daemon's IMU board already
   delivers 50 Hz.

   Cut-off (the -6 dB point) ``0.4 * rate_hz`` = 20 Hz at 50 Hz; the kernel spans
   ``+-KERNEL_HALF_S`` = 0.3 s, so the Blackman transition band is about 5.5 / 0.6 s = 9 Hz wide:
   flat (<0.1 dB ripple) to about 15.5 Hz, below -74 dB from about 24.5 Hz (the 50 Hz Nyquist).

2. :func:`compensate` subtracts the gyro and accelerometer biases and rotates the sensor axes
   into the vehicle frame (forward-right-down) with the estimated mounting ``C_bv``.

   Roll decision: the full estimated ``C_bv`` is applied by default (``apply_roll=True``),
   because its roll comes from gravity (levelling), which is well observed in a car whose mean
   road bank is near zero, and a sensor mounted upside down (gnssimu_drive0708a) then still
   yields a z-down vehicle frame. :func:`strip_roll` gives the paper's variant (pitch and heading
   only). Either way the model is trained with random roll about the forward axis (see
   tools/odonet), so a wrong roll costs little; see models/odonet.json for what was measured.

Channel order and units of every cleaned sample and model window are fixed here.
"""

from __future__ import annotations

import numpy as np

from odonetd.nav.rotation import dcm_to_euler, euler_to_dcm

# Order of the six channels of one compensated sample / model input row.
CHANNELS: tuple[str, ...] = ("gx", "gy", "gz", "ax", "ay", "az")
UNITS: tuple[str, ...] = ("rad/s", "rad/s", "rad/s", "m/s^2", "m/s^2", "m/s^2")
FRAME = "vehicle_frd"  # x forward, y right, z down
N_CHANNELS = len(CHANNELS)

SAMPLE_RATE_HZ = 50.0
# The network's window, 50 samples = 1 s at 50 Hz (the paper's). The default of the trainer
# (odonetlab/training/net.py ArchSpec.window), of the daemon's expectation (speed.model.window) and of the
# datasets; a model of another window runs with speed.model.window set to its card's (2 s was
# studied: docs/studies/model-studies.md "Window length").
WINDOW_SAMPLES = 50
CUTOFF_FRACTION = 0.4  # anti-alias cut-off as a fraction of the output rate (20 Hz at 50 Hz)
KERNEL_HALF_S = 0.3  # half-length of the resampling kernel


class CleaningError(ValueError):
    """Input that cannot be cleaned (shape, non-finite times, empty overlap)."""


def _blackman_sinc(dt_s: np.ndarray, cutoff_hz: float, half_s: float) -> np.ndarray:
    """Windowed-sinc low-pass impulse response at time offsets ``dt_s`` (unnormalised)."""
    h = np.sinc(2.0 * cutoff_hz * dt_s)
    u = np.clip(dt_s / half_s, -1.0, 1.0)  # -1..1 across the kernel
    w = 0.42 + 0.5 * np.cos(np.pi * u) + 0.08 * np.cos(2.0 * np.pi * u)  # Blackman, centred
    w[np.abs(dt_s) >= half_s] = 0.0
    return h * w


def resample(
    t_s: np.ndarray,
    x: np.ndarray,
    rate_hz: float = SAMPLE_RATE_HZ,
    *,
    cutoff_hz: float | None = None,
    half_s: float = KERNEL_HALF_S,
    max_gap_s: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Low-pass and resample ``x`` (N, C) sampled at ``t_s`` (N,) onto a ``rate_hz`` grid.

    Output instants are the multiples of ``1/rate_hz`` inside ``[t_s[0], t_s[-1]]`` (a grid tied
    to the time base, so two files on the same clock land on the same instants). Every output
    sample is ``sum_k h(t - t_k) x_k / sum_k h(t - t_k)`` with ``h`` the Blackman-windowed sinc
    of cut-off ``cutoff_hz`` (default ``0.4 * rate_hz``): anti-aliasing and interpolation in one
    step, exact for any input rate and tolerant of jittered stamps. Output instants within
    ``max_gap_s`` of no input sample (a gap in the recording), or whose kernel covers input for
    less than half its integral (the edge of a gap), are ``nan``.
    Returns ``(t_out, x_out)``.
    """
    t_s = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    squeeze = x.ndim == 1
    if squeeze:
        x = x[:, None]
    if t_s.ndim != 1 or x.ndim != 2 or x.shape[0] != t_s.shape[0]:
        raise CleaningError(f"resample: t_s {t_s.shape} and x {x.shape} do not match (need (N,) and (N, C))")
    if t_s.size < 2 or not np.all(np.isfinite(t_s)) or np.any(np.diff(t_s) <= 0):
        raise CleaningError("resample: t_s must hold at least 2 finite, strictly increasing times")
    if cutoff_hz is None:
        cutoff_hz = CUTOFF_FRACTION * rate_hz
    native_hz = 1.0 / float(np.median(np.diff(t_s)))
    if cutoff_hz >= 0.5 * native_hz:
        cutoff_hz = 0.45 * native_hz  # input slower than assumed: do not pass above its Nyquist
    k0 = int(np.ceil(t_s[0] * rate_hz - 1e-9))
    k1 = int(np.floor(t_s[-1] * rate_hz + 1e-9))
    if k1 < k0:
        raise CleaningError(f"resample: span {t_s[0]:.3f}..{t_s[-1]:.3f} s holds no {rate_hz} Hz instant")
    t_out = np.arange(k0, k1 + 1, dtype=float) / rate_hz
    # the input samples inside each output instant's kernel support: a fixed-width band
    lo = np.searchsorted(t_s, t_out - half_s, side="left")
    hi = np.searchsorted(t_s, t_out + half_s, side="right")
    width = int(np.max(hi - lo))
    idx = lo[:, None] + np.arange(width)[None, :]
    valid = idx < hi[:, None]
    idx = np.minimum(idx, t_s.size - 1)
    # each input sample weighted by the time it stands for (midpoint rule), so that jittered or
    # uneven stamps still integrate the kernel correctly
    span = np.empty_like(t_s)
    span[1:-1] = 0.5 * (t_s[2:] - t_s[:-2])
    span[0], span[-1] = t_s[1] - t_s[0], t_s[-1] - t_s[-2]
    w = _blackman_sinc(t_s[idx] - t_out[:, None], cutoff_hz, half_s) * span[idx]
    w[~valid] = 0.0
    den = w.sum(axis=1)
    # the kernel's full integral: an instant at the edge of a gap sees only part of it, and where
    # that part is small (the side lobes left alone) the normalisation blows the sum up (hundreds of
    # m/s^2 from a 9.8 m/s^2 signal): such instants are gaps too
    grid = np.linspace(-half_s, half_s, 2001)
    full = float(np.sum(_blackman_sinc(grid, cutoff_hz, half_s)) * (grid[1] - grid[0]))
    den[den < 0.5 * full] = np.nan
    out = np.einsum("ok,okc->oc", w, x[idx]) / den[:, None]
    # gaps: no input sample within max_gap_s of the output instant
    j = np.clip(np.searchsorted(t_s, t_out), 1, t_s.size - 1)
    nearest = np.minimum(np.abs(t_s[j] - t_out), np.abs(t_s[j - 1] - t_out))
    out[nearest > max_gap_s] = np.nan
    return t_out, (out[:, 0] if squeeze else out)


def resample_response(freq_hz: np.ndarray, rate_hz: float = SAMPLE_RATE_HZ, native_hz: float = 1000.0) -> np.ndarray:
    """Amplitude response of :func:`resample`'s kernel (sampled at ``native_hz``) at ``freq_hz``."""
    cutoff = CUTOFF_FRACTION * rate_hz
    n = int(np.floor(KERNEL_HALF_S * native_hz))
    dt = np.arange(-n, n + 1) / native_hz
    h = _blackman_sinc(dt, cutoff, KERNEL_HALF_S)
    h = h / h.sum()
    return np.abs(np.exp(-2j * np.pi * np.outer(freq_hz, dt)) @ h)


def strip_roll(C_bv: np.ndarray) -> np.ndarray:
    """``C_bv`` with its roll removed (only pitch and heading kept, as in the paper)."""
    roll, pitch, yaw = dcm_to_euler(np.asarray(C_bv, dtype=float))
    return euler_to_dcm(np.array([0.0, pitch, yaw]))


def compensate(
    omega_ib_b: np.ndarray,
    f_ib_b: np.ndarray,
    gyro_bias_b: np.ndarray,
    accel_bias_b: np.ndarray,
    C_bv: np.ndarray,
    *,
    apply_roll: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Bias-free angular rate and specific force in the vehicle frame (FRD).

    ``omega_v = C_bv (omega_ib_b - b_g)``, ``f_v = C_bv (f_ib_b - b_a)``. Works on one sample
    (3,) or on a series (N, 3) with constant or per-sample (N, 3) biases. With
    ``apply_roll=False`` the roll part of the mounting is left in (see :func:`strip_roll`).
    """
    C = np.asarray(C_bv, dtype=float)
    if C.shape != (3, 3):
        raise CleaningError(f"compensate: C_bv has shape {C.shape}, expected (3, 3)")
    if not apply_roll:
        C = strip_roll(C)
    w = np.asarray(omega_ib_b, dtype=float) - np.asarray(gyro_bias_b, dtype=float)
    f = np.asarray(f_ib_b, dtype=float) - np.asarray(accel_bias_b, dtype=float)
    return w @ C.T, f @ C.T


def compensate_sample(
    omega_ib_b, f_ib_b, gyro_bias_b, accel_bias_b, C_bv_rows
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """:func:`compensate` for one sample on Python floats (the daemon's per-sample path: numpy's
    per-call cost is most of the work on 3-vectors). Every argument is a sequence of three floats;
    ``C_bv_rows`` the three rows of the mounting to apply (:func:`strip_roll`'s where the roll is
    left in)."""
    w0, w1, w2 = omega_ib_b[0] - gyro_bias_b[0], omega_ib_b[1] - gyro_bias_b[1], omega_ib_b[2] - gyro_bias_b[2]
    f0, f1, f2 = f_ib_b[0] - accel_bias_b[0], f_ib_b[1] - accel_bias_b[1], f_ib_b[2] - accel_bias_b[2]
    (a, b, c), (d, e, g), (h, i, j) = C_bv_rows
    return ((a * w0 + b * w1 + c * w2, d * w0 + e * w1 + g * w2, h * w0 + i * w1 + j * w2),
            (a * f0 + b * f1 + c * f2, d * f0 + e * f1 + g * f2, h * f0 + i * f1 + j * f2))  # fmt: skip


def stack_channels(omega_v: np.ndarray, f_v: np.ndarray) -> np.ndarray:
    """(N, 6) float32 rows in :data:`CHANNELS` order from (N, 3) rates and (N, 3) forces."""
    return np.concatenate([np.atleast_2d(omega_v), np.atleast_2d(f_v)], axis=1).astype(np.float32)
