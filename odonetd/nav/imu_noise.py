"""The IMU's white noise as mounted in the running car, measured at standstills.

Engine vibration makes a MEMS IMU in a car several times noisier than its datasheet (the
navigator's process noise would then be too small and its covariance collapse, refusing good
fixes). At a standstill the true rate and specific force are constant, so the scatter of the
1 s means about their standstill mean is the noise that integrates: its std in deg/s is the
angle random walk in deg/sqrt(s) (x 60 for deg/sqrt(h)), the same for the velocity random walk
(Groves 2013, 4.4.3). :class:`StandstillNoise` takes the samples of each standstill and gives
(ARW, VRW), worst axis, once a standstill has lasted ``min_blocks`` seconds.
"""

from __future__ import annotations

import math

import numpy as np


class StandstillNoise:
    def __init__(self, block_s: float = 1.0, min_blocks: int = 5):
        self.block_s = block_s
        self.min_blocks = min_blocks
        self.end_standstill()

    def end_standstill(self) -> None:
        self._blocks: list[np.ndarray] = []  # 1 s means of (gyro, accel)
        self._sum = np.zeros(6)
        self._n = 0
        self._t0: float | None = None

    def add(self, t_s: float, omega_ib_b, f_ib_b) -> tuple[float, float] | None:
        """One standstill sample; (ARW deg/sqrt(h), VRW m/s/sqrt(h)) each time a block completes with
        ``min_blocks`` in this standstill, else None."""
        if self._t0 is None:
            self._t0 = t_s
        self._sum[0:3] += omega_ib_b
        self._sum[3:6] += f_ib_b
        self._n += 1
        if t_s - self._t0 < self.block_s - 1e-9:
            return None
        self._blocks.append(self._sum / self._n)
        self._sum = np.zeros(6)
        self._n = 0
        self._t0 = None
        if len(self._blocks) < self.min_blocks:
            return None
        sd = np.array(self._blocks).std(axis=0, ddof=1) * math.sqrt(self.block_s)
        return float(math.degrees(sd[0:3].max()) * 60.0), float(sd[3:6].max() * 60.0)
