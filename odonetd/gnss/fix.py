"""A GNSS position fix as the navigation core consumes it, whatever receiver or file it came from."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class FixType(enum.IntEnum):
    """Solution quality, best last. RTK_FLOAT/RTK_FIXED come from UBX NAV-PVT carrSoln 1/2."""

    NONE = 0
    DEAD_RECKONING = 1
    SINGLE = 2
    DGNSS = 3
    RTK_FLOAT = 4
    RTK_FIXED = 5


# The drive files' `fix` column (1 = RTK fixed, 2 = float, 5 = single) mapped to FixType.
DRIVE_FIX_CODES = {1: FixType.RTK_FIXED, 2: FixType.RTK_FLOAT, 5: FixType.SINGLE}


@dataclass(frozen=True)
class GnssFix:
    """One fix at its time of validity.

    ``sd_ned_m`` and ``v_n`` hold ``nan`` where the source did not report them (the navigation
    core then falls back to its configured standard deviation, or ignores the velocity).
    """

    t_s: float  # time of validity on the navigation time base (GPS seconds in the daemon)
    lat_rad: float
    lon_rad: float
    h_m: float  # ellipsoidal height
    sd_ned_m: np.ndarray  # (3,) 1-sigma north, east, down
    v_n: np.ndarray  # (3,) NED velocity, m/s
    sd_v_mps: float = float("nan")  # 1-sigma speed accuracy
    fix_type: FixType = FixType.NONE
    num_sv: int = 0

    @property
    def llh(self) -> np.ndarray:
        return np.array([self.lat_rad, self.lon_rad, self.h_m])

    @property
    def has_sd(self) -> bool:
        return bool(np.all(np.isfinite(self.sd_ned_m)))

    @property
    def has_velocity(self) -> bool:
        return bool(np.all(np.isfinite(self.v_n)))
