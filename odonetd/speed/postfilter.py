"""Causal streaming filters on the 50 Hz network speed, and the zero-velocity test (paper sec. III.C).

- :class:`FirFilter` with :func:`design_fir_lowpass`: the paper's 64th-order FIR low-pass with a
  0.1 Hz cut-off (``fir64``) and a shorter one (``fir_short``). A linear-phase FIR of order M
  delays by M/2 samples: 0.64 s for M = 64 at 50 Hz. At 50 Hz a 65-tap window is 1.3 s long, so
  it cannot realise a 0.1 Hz cut-off: its response is essentially that of the Hamming window
  itself. Measured (:func:`response_edges`): -3 dB at 0.51 Hz, -20 dB at 1.2 Hz (order 24: 1.34 /
  3.2 Hz; a real 0.1 Hz design needs about 330 taps, 3.3 s of delay: order 256 gives -3 dB at
  0.135 Hz with 2.56 s delay). See tools/odonet_eval.py ``filters`` for what it does to the error.
- :class:`KalmanSpeed` (``kalman``): a Kalman filter on the speed alone, state (v, a) with a
  random-walk acceleration (white jerk), the raw network speed as measurement.
- :class:`KalmanImuSpeed` (``kalman_imu``): the forward specific force of the same compensated
  IMU sample drives the speed (``v' = f_x - b``), ``b`` (road slope times g plus residual accel
  bias and pitch mounting error) is a random walk, and the raw network speed corrects both: the
  IMU carries the fast part with no delay, the network the slow part.

All filters are causal and take one sample per call; outputs are clamped to >= 0.
"""

from __future__ import annotations


import numpy as np

from odonetd.speed.config import SpeedConfig


def design_fir_lowpass(order: int, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """Hamming-windowed sinc low-pass of ``order`` (order + 1 taps), unit DC gain (as MATLAB fir1)."""
    n = np.arange(order + 1) - order / 2.0
    h = 2.0 * cutoff_hz / rate_hz * np.sinc(2.0 * cutoff_hz / rate_hz * n)
    h *= np.hamming(order + 1)
    return h / h.sum()


def fir_response(taps: np.ndarray, rate_hz: float, freq_hz: np.ndarray) -> np.ndarray:
    """Amplitude response of the FIR ``taps`` at ``freq_hz``."""
    k = np.arange(len(taps))
    return np.abs(np.exp(-2j * np.pi * np.outer(freq_hz, k) / rate_hz) @ taps)


def response_edges(taps: np.ndarray, rate_hz: float) -> dict[str, float]:
    """-3 dB and -20 dB frequencies of a low-pass FIR (read off its response on a 0.001 Hz grid)."""
    f = np.arange(0.0, rate_hz / 2, 0.001)
    a = 20 * np.log10(np.maximum(fir_response(taps, rate_hz, f), 1e-12))
    return {
        "f_3db_hz": float(f[np.argmax(a < -3.0)]),
        "f_20db_hz": float(f[np.argmax(a < -20.0)]),
        "delay_s": (len(taps) - 1) / 2.0 / rate_hz,
    }


class FirFilter:
    """Causal FIR filter; the history starts filled with the first input (no start-up ramp)."""

    def __init__(self, taps: np.ndarray, rate_hz: float) -> None:
        self.taps = np.asarray(taps, dtype=float)[::-1].copy()  # newest sample last
        self.n = len(self.taps)
        self._buf = np.zeros(2 * self.n)
        self._i = 0
        self._started = False
        self.delay_s = (self.n - 1) / 2.0 / rate_hz

    def reset(self) -> None:
        self._started = False

    def step(self, x: float, f_forward: float = 0.0) -> float:
        if not self._started:
            self._buf[:] = x
            self._i = 0
            self._started = True
        i = self._i
        self._buf[i] = x
        self._buf[i + self.n] = x
        self._i = i + 1 if i + 1 < self.n else 0
        return max(float(np.dot(self.taps, self._buf[self._i : self._i + self.n])), 0.0)


class PassThrough:
    delay_s = 0.0

    def reset(self) -> None:
        pass

    def step(self, x: float, f_forward: float = 0.0) -> float:
        return max(x, 0.0)


class KalmanSpeed:
    """State (v, a): v' = a, a' = white jerk of PSD ``accel_psd``; measurement v_raw (Groves 3.2).

    Written out in scalars (2 x 2 covariance): a few microseconds per sample.
    """

    delay_s = 0.0

    def __init__(self, rate_hz: float, meas_sd_mps: float, accel_psd: float) -> None:
        self.dt = dt = 1.0 / rate_hz
        q = accel_psd
        self.q11, self.q12, self.q22 = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
        self.R = meas_sd_mps**2
        self.reset()

    def reset(self) -> None:
        self.x = None

    def step(self, z: float, f_forward: float = 0.0) -> float:
        if self.x is None:
            self.x = (z, 0.0)
            self.p11, self.p12, self.p22 = self.R, 0.0, 1.0
            return max(z, 0.0)
        dt = self.dt
        v, a = self.x
        v += a * dt
        # P = F P F^T + Q with F = [[1, dt], [0, 1]]
        p11 = self.p11 + 2.0 * dt * self.p12 + dt * dt * self.p22 + self.q11
        p12 = self.p12 + dt * self.p22 + self.q12
        p22 = self.p22 + self.q22
        s = p11 + self.R
        k1, k2 = p11 / s, p12 / s
        r = z - v
        v, a = v + k1 * r, a + k2 * r
        self.p11, self.p12, self.p22 = (1.0 - k1) * p11, (1.0 - k1) * p12, p22 - k2 * p12
        self.x = (v, a)
        return max(v, 0.0)


class KalmanImuSpeed:
    """State (v, b): v' = f_x - b + w_a, b' = w_b; measurement v_raw.

    ``f_x`` is the forward specific force of the compensated sample (m/s^2); ``b`` absorbs
    g * sin(road pitch), the residual accelerometer bias and the pitch mounting error.
    Written out in scalars (2 x 2 covariance).
    """

    delay_s = 0.0

    def __init__(self, rate_hz: float, meas_sd_mps: float, accel_sd: float, bias_psd: float) -> None:
        self.dt = dt = 1.0 / rate_hz
        self.qv = (accel_sd * dt) ** 2
        self.qb = bias_psd * dt
        self.R = meas_sd_mps**2
        self.reset()

    def reset(self) -> None:
        self.x = None

    def step(self, z: float, f_forward: float = 0.0) -> float:
        if self.x is None:
            self.x = (z, 0.0)
            self.p11, self.p12, self.p22 = self.R, 0.0, 0.5**2
            return max(z, 0.0)
        dt = self.dt
        v, b = self.x
        v += (f_forward - b) * dt
        # P = F P F^T + Q with F = [[1, -dt], [0, 1]]
        p11 = self.p11 - 2.0 * dt * self.p12 + dt * dt * self.p22 + self.qv
        p12 = self.p12 - dt * self.p22
        p22 = self.p22 + self.qb
        s = p11 + self.R
        k1, k2 = p11 / s, p12 / s
        r = z - v
        v, b = v + k1 * r, b + k2 * r
        self.p11, self.p12, self.p22 = (1.0 - k1) * p11, (1.0 - k1) * p12, p22 - k2 * p12
        self.x = (v, b)
        return max(v, 0.0)


def make_postfilter(cfg: SpeedConfig, rate_hz: float | None = None):
    """The filter named by ``cfg.postfilter``, ready for a stream at ``rate_hz``."""
    rate = float(rate_hz if rate_hz is not None else cfg.model.sample_rate_hz)
    kind = cfg.postfilter
    if kind == "none":
        return PassThrough()
    if kind == "fir64":
        return FirFilter(design_fir_lowpass(64, 0.1, rate), rate)
    if kind == "fir_short":
        return FirFilter(design_fir_lowpass(cfg.fir_short_order, 0.1, rate), rate)
    if kind == "kalman":
        return KalmanSpeed(rate, cfg.kalman_meas_sd_mps, cfg.kalman_accel_psd)
    if kind == "kalman_imu":
        return KalmanImuSpeed(rate, cfg.kalman_meas_sd_mps, cfg.kalman_imu_accel_sd, cfg.kalman_imu_bias_psd)
    raise ValueError(f"unknown postfilter {kind!r}")


def filter_series(flt, speed_raw: np.ndarray, f_forward: np.ndarray | None = None) -> np.ndarray:
    """Run the streaming filter over a whole series (offline evaluation uses the same code)."""
    flt.reset()
    out = np.empty(len(speed_raw))
    fx = np.zeros(len(speed_raw)) if f_forward is None else np.asarray(f_forward, dtype=float)
    for i, (z, a) in enumerate(zip(np.asarray(speed_raw, dtype=float), fx)):
        out[i] = flt.step(float(z), float(a))
    return out


def zero_velocity_flag(raw_mps, filtered_mps, source: str, threshold_mps: float, filtered_moving_mps: float):
    """The standstill flag the daemon raises (``speed.zero_velocity_source``; paper sec. III.C: speed
    below 0.1 m/s): the speed that ``source`` names below ``threshold_mps``; with ``raw_unless_filtered_moving`` the raw speed, unless the filtered
    one is at or above ``filtered_moving_mps``. Floats or numpy arrays (the offline evaluation's series);
    nan is never standstill."""
    if source == "filtered":
        return filtered_mps < threshold_mps
    if source == "raw":
        return raw_mps < threshold_mps
    if source == "raw_unless_filtered_moving":
        return (raw_mps < threshold_mps) & (filtered_mps < filtered_moving_mps)
    raise ValueError(f"speed.zero_velocity_source {source!r}: must be raw, filtered or raw_unless_filtered_moving")
