"""Standstill aiding: zero velocity (ZUPT) and zero angular rate (ZARU) while stationary.

The standstill flag comes from a detector outside the navigator (:meth:`Navigator.set_stationary`).
The daemon's is the network's zero-velocity output with its moving-speed veto
(:mod:`odonetd.speed.pseudo_odometer`) once the forward axis is known; before it, the network reads
body axes, and the flag is the IMU-only detector's (:mod:`odonetd.nav.standstill_detector`). The
flag of either is not used

- while a fix of the last second measures the car moving (GNSS speed above
  ``zupt.gnss_moving_speed_mps``): a ZUPT against a moving car drags the velocity to zero, and the
  gate then refuses the fixes that were right (counted ``zupt_refused_gnss_moving``);
- (the network's) in an outage where the network itself is refused
  (``odometer.outage_refuse_above_mps``, ``odometer.outage_refuse_unverified``): a network that
  reads this car's speed metres per second wrong, or has not been checked on it yet, may read its
  driving as standstills (counted ``zupt_refused_in_outage``); the core then gives the IMU-only
  detector's flag instead (``Navigator.network_refused``).

Either count is once per episode of a refused flag. While a standstill is in use,
every ``zupt.interval_s``: ZUPT on the NED velocity, then ZARU on the mean bias-compensated rate
since the last one, its noise including the samples' spread (engine vibration at idle is several deg/s per sample). Where GNSS confirms the
standstill, the samples also measure the IMU's noise in the car (:mod:`odonetd.nav.imu_noise`),
which raises the process noise where it is larger than the configured one.
"""

from __future__ import annotations

import math

import numpy as np

from odonetd.nav import ekf, updates
from odonetd.nav.config import NavConfig
from odonetd.nav.earth import omega_ie_n
from odonetd.nav.imu_noise import StandstillNoise
from odonetd.nav.ins import ImuSample

DEG = math.pi / 180.0


class StandstillAiding:
    """ZUPT/ZARU of :class:`odonetd.nav.navigator.Navigator` and the standstill flag in use (a mixin)."""

    def _init_standstill(self, cfg: NavConfig) -> None:
        self._stationary: bool | None = None  # the detector's flag (None until one came)
        self._stationary_source = "detector"
        self._standstill_refused: str | None = None  # why the box's own flag is set and not used (counted once per episode)
        self._standstill_prev = False  # a standstill was in use at the previous sample
        self._t_last_zupt = -math.inf
        self._gyro_sums = [0.0] * 7  # sums of the raw gyro (x, y, z, x^2, y^2, z^2, n) since the last ZARU
        # the noise measured in the car at standstills raises q's random walks where it is larger (imu_noise.py)
        self._noise = StandstillNoise() if cfg.imu.measure_in_vehicle else None
        self._arw_vrw = (cfg.imu.arw_deg_per_sqrt_h, cfg.imu.vrw_mps_per_sqrt_h)

    def _set_stationary_flag(self, stationary: bool, source: str) -> None:
        """The detector's flag at its time."""
        self._stationary_source = source
        if not stationary and self._noise is not None:
            self._noise.end_standstill()
        self._stationary = stationary

    def _own_flag_refusal(self) -> str | None:
        """Why the box's own flag (the network's or the IMU detector's) is not to be used now (the
        counter's name), None where it may be or the flag is an outside detector's (module docstring)."""
        if self._stationary_source == "detector":
            return None
        if self._moving_by_gnss():
            return "zupt_refused_gnss_moving"
        if self._stationary_source != "pseudo":
            return None
        oe = self._outage_err
        if oe is not None and oe.refused:
            return "zupt_refused_in_outage"
        return None

    def _standstill_in_use(self) -> bool:
        """The standstill as applied: the flag, unless it is the box's own and refused."""
        return bool(self._stationary) and self._own_flag_refusal() is None

    def _standstill_edges(self, in_use: bool) -> None:
        """Per sample: a new standstill restarts the ZARU sums; the box's own flags not used are
        counted, once per episode."""
        if in_use and not self._standstill_prev:
            self._gyro_sums = [0.0] * 7
            self._t_last_zupt = -math.inf
        refused = self._own_flag_refusal() if self._stationary else None
        if refused is not None and refused != self._standstill_refused:
            self._health.count(refused)
        self._standstill_refused = refused
        self._standstill_prev = in_use

    def _standstill_updates(self, sample: ImuSample) -> None:
        """One stationary IMU sample: the noise measurement, the ZARU sums, and ZUPT/ZARU when due."""
        st = self._state
        w = sample.omega_ib_b
        t = st.t_s
        cfg = self.cfg
        if self._noise is not None:
            if self._static_by_gnss():
                self._measure_noise(t, w, sample.f_ib_b)
            else:  # GNSS does not confirm the standstill: this block is not one to measure on
                self._noise.end_standstill()
        sums = self._gyro_sums
        sums[0] += w[0]
        sums[1] += w[1]
        sums[2] += w[2]
        sums[3] += w[0] * w[0]
        sums[4] += w[1] * w[1]
        sums[5] += w[2] * w[2]
        sums[6] += 1.0
        if t - self._t_last_zupt >= cfg.zupt.interval_s - 1e-9:
            self._t_last_zupt = t
            y, H, r = updates.zupt(st.v_n, cfg.zupt.zupt_sigma_mps)
            self._update("zupt", y, H, r)
            st = self._state
            # ZARU on the mean rate since the last one; its noise includes the samples' spread
            n = sums[6]
            mean = np.array(sums[0:3]) / n
            var = np.maximum(np.array(sums[3:6]) / n - mean * mean, 0.0)
            self._gyro_sums = [0.0] * 7
            w_ie = omega_ie_n(float(st.llh[0]))
            y, H, r = updates.zaru(mean - st.b_g, self._C_bn, w_ie, cfg.zupt.zaru_sigma_deg_per_s * DEG)
            r = r + var / max(n - 1.0, 1.0)
            self._update("zaru", y, H, r)

    def _aligning_static(self) -> bool:
        """Stationary by the detector's flag as applied, or by GNSS where no flag has come."""
        if self._stationary is not None:
            return self._standstill_in_use()
        return self._static_by_gnss()

    def _measure_noise(self, t: float, omega_ib_b, f_ib_b) -> None:
        """A standstill sample to the in-vehicle noise estimate; a larger ARW or VRW than the one in use
        becomes the process noise (never below the configured one)."""
        got = self._noise.add(t, omega_ib_b, f_ib_b)
        if got is None:
            return
        arw, vrw = max(got[0], self._arw_vrw[0]), max(got[1], self._arw_vrw[1])
        if arw <= self._arw_vrw[0] * 1.05 and vrw <= self._arw_vrw[1] * 1.05:
            return
        self._arw_vrw = (arw, vrw)
        self._q[ekf.VEL] = (vrw / 60.0) ** 2
        self._q[ekf.ATT] = (arw * DEG / 60.0) ** 2
        self._held_cache.clear()
        self._health.count("imu_noise_raised")
