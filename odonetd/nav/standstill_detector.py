"""An IMU-only standstill detector that works in any sensor orientation.

A car at rest has a specific force and an angular rate that stay constant once the engine's
vibration and the sensor's white noise are averaged out; a moving car's change. The detector uses
the two statistics of the offline detector (:func:`odonetlab.nav.mounting.stationary_mask`),
made causal. Both the specific force and the angular rate are low-passed by a trailing boxcar of
``lowpass_s``. Over the trailing ``window_s``, the sample is stationary when the rms deviation of
each low-passed vector about its window mean is below its threshold (the square root of the trace
of its covariance). A trace is invariant under rotation, so the test needs neither the mounting nor
the biases. The navigator uses it while the network cannot be: before the forward axis is known,
the network reads body axes it was not trained on. Its limit is a very slow creep on a smooth road,
which can pass as a standstill; the navigator does not use the flag while GNSS measures the car
moving.
"""

from __future__ import annotations

import math
from collections import deque

# the values of the offline detector (odonetlab/nav/mounting.py takes them from here)
LOWPASS_S = 0.25
WINDOW_S = 1.0
ACCEL_STD_MAX_MPS2 = 0.05  # rms of the low-passed specific force about its window mean
GYRO_STD_MAX_RAD_S = 0.004  # rms of the low-passed angular rate (about 0.23 deg/s)


class ImuStandstillDetector:
    """Streaming form of the detector: :meth:`push` one sample, the flag once the windows are full.

    ``sample_rate_hz`` sets the window lengths in samples. A gap longer than 1.5 sample periods,
    or a sample not later than the last, restarts the windows (the flag is then None until they
    are full again).
    """

    def __init__(
        self,
        sample_rate_hz: float = 50.0,
        lowpass_s: float = LOWPASS_S,
        window_s: float = WINDOW_S,
        accel_std_max_mps2: float = ACCEL_STD_MAX_MPS2,
        gyro_std_max_rad_s: float = GYRO_STD_MAX_RAD_S,
    ) -> None:
        if not (sample_rate_hz > 0 and lowpass_s > 0 and window_s > 0):
            raise ValueError(
                f"ImuStandstillDetector: sample_rate_hz {sample_rate_hz}, lowpass_s {lowpass_s}, window_s {window_s} must be > 0"
            )
        self._n_lp = max(1, round(lowpass_s * sample_rate_hz))
        self._n_win = max(2, round(window_s * sample_rate_hz))
        self._max_dt = 1.5 / sample_rate_hz
        self._var_f_max = accel_std_max_mps2**2
        self._var_w_max = gyro_std_max_rad_s**2
        self.reset()

    def reset(self) -> None:
        self._t_last = -math.inf
        self._raw: deque[tuple[float, ...]] = deque()  # the last n_lp raw samples (6 floats)
        self._raw_sum = [0.0] * 6
        self._lp: deque[tuple[float, ...]] = deque()  # the last n_win low-passed samples
        self._lp_sum = [0.0] * 6
        self._lp_sq = [0.0] * 6
        self._pushes = 0

    def push(self, t_s: float, omega_ib_b, f_ib_b) -> bool | None:
        """One raw sample (rad/s, m/s^2, body axes); True/False once ``lowpass_s + window_s`` of
        samples have come without a gap, None before."""
        if not (t_s > self._t_last and t_s - self._t_last <= self._max_dt):
            if self._t_last != -math.inf:
                self.reset()
        self._t_last = t_s
        x = (float(omega_ib_b[0]), float(omega_ib_b[1]), float(omega_ib_b[2]),
             float(f_ib_b[0]), float(f_ib_b[1]), float(f_ib_b[2]))  # fmt: skip
        raw, rs = self._raw, self._raw_sum
        raw.append(x)
        for i in range(6):
            rs[i] += x[i]
        if len(raw) > self._n_lp:
            old = raw.popleft()
            for i in range(6):
                rs[i] -= old[i]
        if len(raw) < self._n_lp:
            return None
        n = self._n_lp
        y = tuple(s / n for s in rs)
        lp, ls, lq = self._lp, self._lp_sum, self._lp_sq
        lp.append(y)
        for i in range(6):
            ls[i] += y[i]
            lq[i] += y[i] * y[i]
        if len(lp) > self._n_win:
            old = lp.popleft()
            for i in range(6):
                ls[i] -= old[i]
                lq[i] -= old[i] * old[i]
        self._pushes += 1
        if self._pushes % 1000 == 0:  # running sums re-made from the windows: no drift over hours
            self._raw_sum = [sum(v[i] for v in raw) for i in range(6)]
            self._lp_sum = [sum(v[i] for v in lp) for i in range(6)]
            self._lp_sq = [sum(v[i] * v[i] for v in lp) for i in range(6)]
            ls, lq = self._lp_sum, self._lp_sq
        if len(lp) < self._n_win:
            return None
        m = self._n_win
        var = [lq[i] / m - (ls[i] / m) ** 2 for i in range(6)]
        return var[0] + var[1] + var[2] < self._var_w_max and var[3] + var[4] + var[5] < self._var_f_max
