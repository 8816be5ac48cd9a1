"""Speed post-filters studied beside the shipped one, and the standstill test's other sources.

The daemon ships :class:`odonetd.speed.postfilter.KalmanImuSpeed` (``speed.postfilter:
kalman_imu``) and the standstill flag from the filtered speed. The studies compare it with:

- :class:`FirFilter` with :func:`design_fir_lowpass`: the paper's 64th-order FIR low-pass with a
  0.1 Hz cut-off (``fir64``) and a shorter one (``fir_short``, order 24). A linear-phase FIR of
  order M delays by M/2 samples: 0.64 s for M = 64 at 50 Hz. At 50 Hz a 65-tap window is 1.3 s
  long, so it cannot realise a 0.1 Hz cut-off: its response is essentially that of the Hamming
  window itself (:func:`response_edges`; ``tools/odonet_eval.py filters``).
- :class:`KalmanSpeed` (``kalman``): a Kalman filter on the speed alone, state (v, a) with a
  random-walk acceleration (white jerk), the raw network speed as measurement.

:func:`make_study_postfilter` builds any of them by name; give it to
``PseudoOdometer(model, cfg, postfilter=...)`` to run a study through the daemon's own class.
"""

from __future__ import annotations

import numpy as np

from odonetd.speed.config import SpeedConfig
from odonetd.speed.postfilter import make_postfilter

FILTERS = ("none", "fir64", "fir_short", "kalman", "kalman_imu")
FIR_SHORT_ORDER = 24
KALMAN_ACCEL_PSD = 0.05  # m^2/s^3, random-walk acceleration of ``kalman``
ZERO_VELOCITY_SOURCES = ("filtered", "raw", "raw_unless_filtered_moving")
FILTERED_MOVING_MPS = 0.3  # raw_unless_filtered_moving: a filtered speed at or above this is moving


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



def make_study_postfilter(kind: str, cfg: SpeedConfig = SpeedConfig(), rate_hz: float | None = None):
    """The filter named ``kind`` (one of :data:`FILTERS`) for a stream at ``rate_hz``."""
    rate = float(rate_hz if rate_hz is not None else cfg.model.sample_rate_hz)
    if kind == "fir64":
        return FirFilter(design_fir_lowpass(64, 0.1, rate), rate)
    if kind == "fir_short":
        return FirFilter(design_fir_lowpass(FIR_SHORT_ORDER, 0.1, rate), rate)
    if kind == "kalman":
        return KalmanSpeed(rate, cfg.kalman_meas_sd_mps, KALMAN_ACCEL_PSD)
    if kind in ("none", "kalman_imu"):
        import dataclasses

        return make_postfilter(dataclasses.replace(cfg, postfilter=kind), rate)
    raise ValueError(f"unknown post-filter {kind!r}: one of {', '.join(FILTERS)}")


def zero_velocity_from(raw_mps, filtered_mps, source: str, threshold_mps: float, filtered_moving_mps: float = FILTERED_MOVING_MPS):
    """A standstill flag from the speed ``source`` names (paper sec. III.C: below 0.1 m/s); the
    daemon's is ``filtered``. ``raw_unless_filtered_moving``: the raw speed, unless the filtered one
    is at or above ``filtered_moving_mps``. Floats or numpy arrays; nan is never standstill."""
    if source == "filtered":
        return filtered_mps < threshold_mps
    if source == "raw":
        return raw_mps < threshold_mps
    if source == "raw_unless_filtered_moving":
        return (raw_mps < threshold_mps) & (filtered_mps < filtered_moving_mps)
    raise ValueError(f"zero-velocity source {source!r}: one of {', '.join(ZERO_VELOCITY_SOURCES)}")
