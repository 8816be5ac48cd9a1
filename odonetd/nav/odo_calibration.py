"""Does the pseudo-odometer's online scale/offset hold forward in time? The rule behind
``nav.odometer.pseudo_calibration_in_outages = "auto"``.

The filter estimates a scale s and an offset o of the learned speed (``speed = (1 + s) v + o``,
:func:`odonetd.nav.updates.pseudo_odometer`) while GNSS carries the velocity, and an outage is
where they would be used. Whether they should be depends on what the network's error is:

- a stable scale or offset (a car unlike the training cars, a simulated IMU): the fit holds, and
  the calibrated speed is the better one in the outage;
- segment-long offsets that change from one stretch of road to the next (the real WID drives,
  error correlated over 4-10 s): the fit is the previous stretch's error, and applying it in the
  outage multiplies the speed error (the figures: docs/studies/parameter-studies.md,
  pseudo_calibration_in_outages).

So while GNSS is good, each pseudo-odometer speed is compared with the filter's forward speed twice:
as it is, and corrected with the scale and offset the filter had ``lag_s`` earlier,
``v_hat = (speed - o) / (1 + s)``. The exponentially weighted mean squares of the two errors (time
constant ``window_s``) measure how well a calibration fitted in the past predicts the error at the
horizon of an outage. In an outage the calibration is applied only if, over at least
``min_compared_s``, its mean squared error was below ``ratio`` times that of the speed as it is:
a clear gain, since with a minute of evidence a segment-long error can make either look better by
chance. (Without the lag the test would always favour the fit: the states hardly
change between two samples, so it would be an in-sample comparison.)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field


@dataclass
class CalibrationCheck:
    lag_s: float = 30.0
    window_s: float = 120.0
    min_compared_s: float = 20.0
    ratio: float = 0.5  # used when ms_cal < ratio * ms_raw
    ms_raw: float = 0.0  # EW mean square of (speed - v_fwd), m^2/s^2
    ms_cal: float = 0.0  # EW mean square of (v_hat with the lagged calibration - v_fwd)
    compared_s: float = 0.0
    ms_now: float = 0.0  # EW mean square of (speed - v_fwd) without the lag (the error as it stands)
    mean_now: float = 0.0  # EW mean of (speed - v_fwd): the network's bias on this drive
    measured_s: float = 0.0
    _hist: deque = field(default_factory=deque)  # (t_s, scale, offset), one per second
    _t_last: float = -math.inf

    def add(self, t_s: float, speed_mps: float, v_fwd_mps: float, scale: float, offset_mps: float) -> None:
        """One pseudo-odometer speed while GNSS carries the velocity (``v_fwd_mps``: the filter's)."""
        h = self._hist
        if not h or t_s - h[-1][0] >= 1.0:
            h.append((t_s, scale, offset_mps))
        while len(h) > 1 and h[1][0] <= t_s - self.lag_s:
            h.popleft()
        dt = t_s - self._t_last
        self._t_last = t_s
        if 0.0 < dt <= 1.0:
            a = dt / self.window_s if self.measured_s >= self.window_s else dt / max(self.measured_s + dt, dt)
            e = speed_mps - v_fwd_mps
            self.ms_now += a * (e * e - self.ms_now)
            self.mean_now += a * (e - self.mean_now)
            self.measured_s += dt
        t_h, s_lag, o_lag = h[0]
        if t_h > t_s - self.lag_s or not (0.0 < dt <= 1.0) or 1.0 + s_lag <= 0.0:
            return  # no calibration old enough yet, or a pause (the next sample restarts the rate)
        a = dt / self.window_s if self.compared_s >= self.window_s else dt / max(self.compared_s + dt, dt)
        e_raw = speed_mps - v_fwd_mps
        e_cal = (speed_mps - o_lag) / (1.0 + s_lag) - v_fwd_mps
        self.ms_raw += a * (e_raw * e_raw - self.ms_raw)
        self.ms_cal += a * (e_cal * e_cal - self.ms_cal)
        self.compared_s += dt

    def rms_error_mps(self, calibrated: bool) -> float | None:
        """RMS of the network's error against the GNSS-aided speed over the last ``window_s``: with
        the lagged calibration applied (once ``min_compared_s`` of that comparison are in), or as it
        is (once ``min_compared_s`` of speeds are in); None before."""
        if calibrated:
            return math.sqrt(max(self.ms_cal, 0.0)) if self.compared_s >= self.min_compared_s else None
        return math.sqrt(max(self.ms_now, 0.0)) if self.measured_s >= self.min_compared_s else None

    def mean_error_mps(self) -> float | None:
        """Mean of the network's error against the GNSS-aided speed over the last ``window_s`` (its bias
        on this drive: what an outage integrates into position), once ``min_compared_s`` are in."""
        return self.mean_now if self.measured_s >= self.min_compared_s else None

    def use_calibration(self) -> bool:
        """Apply the scale/offset in an outage: it predicted clearly better than the speed as it is."""
        return self.compared_s >= self.min_compared_s and self.ms_cal < self.ratio * self.ms_raw
