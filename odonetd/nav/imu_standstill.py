"""A standstill test on the IMU alone (no GNSS, no network), causal, for where the network's own
zero-velocity flag cannot be trusted.

A vehicle at rest shows engine vibration and sensor noise, but no motion at the scale of a
quarter second: the specific force and the angular rate are low-passed by a trailing boxcar of
``lowpass_s`` (which removes the vibration, at idle larger than while driving), and the vehicle is
at rest when, over the trailing ``window_s``, the rms deviation (square root of the trace of the
covariance) of the low-passed specific force is below ``accel_std_max_mps2`` and that of the
low-passed rate below ``gyro_std_max_rad_s``, and the latest low-passed sample is within twice
those of the window's mean (so that a start is seen after about half the low-pass, not after half
the window). Works in any sensor orientation. The offline detector of the evaluation
(:func:`odonetlab.nav.mounting.stationary_mask`) is the same test on centred windows, with the same
thresholds.

Samples are kept as they come (:meth:`ImuStandstill.add`, cheap); the test is computed only when
asked (:meth:`ImuStandstill.stationary`).
"""

from __future__ import annotations

from collections import deque

import numpy as np

LOWPASS_S = 0.25
WINDOW_S = 1.0
ACCEL_STD_MAX_MPS2 = 0.05  # rms of the low-passed specific force about its window mean
GYRO_STD_MAX_RAD_S = 0.004  # rms of the low-passed angular rate (about 0.23 deg/s)


class ImuStandstill:
    def __init__(self, lowpass_s: float = LOWPASS_S, window_s: float = WINDOW_S,
                 accel_std_max_mps2: float = ACCEL_STD_MAX_MPS2, gyro_std_max_rad_s: float = GYRO_STD_MAX_RAD_S) -> None:  # fmt: skip
        self.lowpass_s = lowpass_s
        self.window_s = window_s
        self.accel_std_max_mps2 = accel_std_max_mps2
        self.gyro_std_max_rad_s = gyro_std_max_rad_s
        self._t: deque[float] = deque()
        self._x: deque[tuple[float, ...]] = deque()  # (f_x, f_y, f_z, w_x, w_y, w_z) per sample

    def add(self, t_s: float, omega_ib_b, f_ib_b) -> None:
        """One raw IMU sample (rad/s, m/s^2, body axes)."""
        self._t.append(t_s)
        self._x.append((f_ib_b[0], f_ib_b[1], f_ib_b[2], omega_ib_b[0], omega_ib_b[1], omega_ib_b[2]))
        t_keep = t_s - self.window_s - self.lowpass_s
        while self._t[0] < t_keep:
            self._t.popleft()
            self._x.popleft()

    def stationary(self) -> bool | None:
        """The test on the samples kept (None until they span the low-pass and the window)."""
        t = np.fromiter(self._t, float, len(self._t))
        if t.size < 5 or t[-1] - t[0] < 0.9 * (self.window_s + self.lowpass_s):
            return None
        x = np.array(self._x)
        c = np.vstack((np.zeros(6), np.cumsum(x, axis=0)))
        lo = np.searchsorted(t, t - self.lowpass_s, side="right")  # trailing boxcar (lo, k]
        k = np.arange(t.size)
        lp = (c[k + 1] - c[lo]) / (k + 1 - lo)[:, None]
        win = lp[t >= t[-1] - self.window_s]
        mean = win.mean(axis=0)
        dev = win - mean
        sd_f = float(np.sqrt((dev[:, :3] ** 2).sum(axis=1).mean()))
        sd_w = float(np.sqrt((dev[:, 3:] ** 2).sum(axis=1).mean()))
        last_f = float(np.sqrt((dev[-1, :3] ** 2).sum()))
        last_w = float(np.sqrt((dev[-1, 3:] ** 2).sum()))
        af, aw = self.accel_std_max_mps2, self.gyro_std_max_rad_s
        return sd_f < af and sd_w < aw and last_f < 2.0 * af and last_w < 2.0 * aw
