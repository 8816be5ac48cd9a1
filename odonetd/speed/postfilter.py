"""The causal streaming filter on the 50 Hz network speed, and the zero-velocity test (paper sec. III.C).

- :class:`KalmanImuSpeed` (``kalman_imu``): the forward specific force of the same compensated
  IMU sample drives the speed (``v' = f_x - b``), ``b`` (road slope times g plus residual accel
  bias and pitch mounting error) is a random walk, and the raw network speed corrects both: the
  IMU carries the fast part with no delay, the network the slow part. The paper's 64th-order FIR
  (0.64 s of delay) and a speed-only Kalman filter are kept for comparison with the studies
  (``odonetlab/training/postfilters.py``).
- :class:`PassThrough` (``none``): the network speed as it is, clamped.

A filter is causal, takes one sample per call (``step(speed_raw_mps, f_forward_mps2)``; a
network speed of None on the samples the network skips, ``SpeedConfig.network_stride``), clamps
its output to >= 0 and states its group delay ``delay_s``.
"""

from __future__ import annotations

import math

import numpy as np

from odonetd.speed.config import SpeedConfig


class PassThrough:
    delay_s = 0.0

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._last = 0.0

    def step(self, x: float | None, f_forward: float = 0.0) -> float:
        if x is not None:
            self._last = max(x, 0.0)
        return self._last


class KalmanImuSpeed:
    """State (v, b): v' = f_x - b + w_a, b' = w_b; measurement v_raw.

    ``f_x`` is the forward specific force of the compensated sample (m/s^2); ``b`` absorbs
    g * sin(road pitch), the residual accelerometer bias and the pitch mounting error.
    Written out in scalars (2 x 2 covariance). Every sample predicts with its ``f_x``; a sample
    with a network speed also corrects.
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

    def step(self, z: float | None, f_forward: float = 0.0) -> float:
        if self.x is None:
            if z is None:
                return 0.0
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
        if z is None:
            self.p11, self.p12, self.p22 = p11, p12, p22
            self.x = (v, b)
            return max(v, 0.0)
        s = p11 + self.R
        k1, k2 = p11 / s, p12 / s
        r = z - v
        v, b = v + k1 * r, b + k2 * r
        self.p11, self.p12, self.p22 = (1.0 - k1) * p11, (1.0 - k1) * p12, p22 - k2 * p12
        self.x = (v, b)
        return max(v, 0.0)


def make_postfilter(cfg: SpeedConfig, rate_hz: float | None = None, stride: int = 1):
    """The filter named by ``cfg.postfilter``, ready for a stream at ``rate_hz`` with a network
    speed every ``stride``-th sample: its variance ``kalman_meas_sd_mps^2`` divided by the stride,
    the information per second of one speed on every sample."""
    rate = float(rate_hz if rate_hz is not None else cfg.model.sample_rate_hz)
    kind = cfg.postfilter
    if kind == "none":
        return PassThrough()
    if kind == "kalman_imu":
        return KalmanImuSpeed(rate, cfg.kalman_meas_sd_mps / math.sqrt(stride), cfg.kalman_imu_accel_sd,
                              cfg.kalman_imu_bias_psd)  # fmt: skip
    raise ValueError(f"unknown postfilter {kind!r}")


def filter_series(flt, speed_raw: np.ndarray, f_forward: np.ndarray | None = None) -> np.ndarray:
    """Run the streaming filter over a whole series (offline evaluation uses the same code)."""
    flt.reset()
    out = np.empty(len(speed_raw))
    fx = np.zeros(len(speed_raw)) if f_forward is None else np.asarray(f_forward, dtype=float)
    for i, (z, a) in enumerate(zip(np.asarray(speed_raw, dtype=float), fx)):
        out[i] = flt.step(float(z), float(a))
    return out


def zero_velocity_flag(filtered_mps, threshold_mps: float):
    """The standstill flag the daemon raises (paper sec. III.C: speed below 0.1 m/s): the filtered
    speed below ``threshold_mps``. A float or a numpy array; nan is never standstill."""
    return filtered_mps < threshold_mps
