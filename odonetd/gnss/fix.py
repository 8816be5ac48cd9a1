"""A GNSS position fix as the navigation core consumes it, whatever receiver or file it came from."""

from __future__ import annotations

import enum
import math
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


# Physical plausibility of a vehicle's fix (FixScreen). Wide: a car on any road, a receiver of any
# grade; what falls outside is not a measurement of a car.
PLAUSIBLE_SPEED_MPS = 100.0  # 360 km/h
PLAUSIBLE_HEIGHT_M = (-500.0, 10000.0)  # ellipsoidal: the Dead Sea shore is -430 m, the highest road 5.8 km
PLAUSIBLE_SD_M = (0.005, 1000.0)  # no receiver knows a car's antenna to 5 mm; 1 km is no fix
PLAUSIBLE_ACCEL_MPS2 = 10.0  # about 1 g: the fastest a car's velocity changes (braking, a bend)
JUMP_MARGIN_M = 5.0  # what a real receiver's position jumps by now and then (RTK re-fixes, multipath)
JUMP_CONFIRM_S = 10.0  # fixes agreeing with each other, not with the last taken one, for this long: followed
NULL_ISLAND_DEG = 1e-6  # lat and lon both within this of 0: a receiver's zeroed fields, not a position


class FixScreen:
    """Physical-plausibility screen of a stream of fixes (a vehicle's receiver).

    :meth:`check` returns None for a fix to use, else the reason it is refused: ``implausible_speed``
    (above :data:`PLAUSIBLE_SPEED_MPS`), ``implausible_height`` (outside :data:`PLAUSIBLE_HEIGHT_M`),
    ``implausible_sd`` (a standard deviation outside :data:`PLAUSIBLE_SD_M`), ``null_island``
    (lat/lon 0/0), ``implausible_jump``: the position further from where the last fix taken
    predicts it (its position and velocity, the elapsed time, :data:`PLAUSIBLE_ACCEL_MPS2`) than
    accelerating could have taken the car, plus 3 sigma of both fixes and
    :data:`JUMP_MARGIN_M`; without a velocity, further than :data:`PLAUSIBLE_SPEED_MPS` x the
    elapsed time. A new position that the following fixes keep agreeing with for
    :data:`JUMP_CONFIRM_S` (the last one taken was the wrong one) is followed; so is one that the
    reach, growing with the time since the last fix taken, comes to include. Either way a fix
    agreeing with the track left behind is then taken again at once (the receiver came back from a
    lasting jump). This screen catches jumps no car can make; a lasting offset that it lets through
    is the navigator's to gate against the inertial solution. Time is not judged here (a fix that
    repeats or goes back in time passes; the processing core refuses it).
    """

    def __init__(self) -> None:
        self._last: GnssFix | None = None  # the last fix taken
        self._left: GnssFix | None = None  # the last fix of the track left when a jump was followed
        self._cand: tuple[GnssFix, GnssFix] | None = None  # (first, latest) of fixes agreeing with each other
        self.jumps_followed = 0

    def check(self, fix: GnssFix) -> str | None:
        # on Python floats: a fix's few numbers, numpy's per-call cost would be most of the work
        v = [float(x) for x in fix.v_n]
        if all(map(math.isfinite, v)) and math.hypot(*v) > PLAUSIBLE_SPEED_MPS:
            return "implausible_speed"
        if not PLAUSIBLE_HEIGHT_M[0] <= fix.h_m <= PLAUSIBLE_HEIGHT_M[1]:
            return "implausible_height"
        lo, hi = PLAUSIBLE_SD_M
        if not all(lo <= s <= hi for s in map(float, fix.sd_ned_m) if math.isfinite(s)):
            return "implausible_sd"
        if abs(math.degrees(fix.lat_rad)) < NULL_ISLAND_DEG and abs(math.degrees(fix.lon_rad)) < NULL_ISLAND_DEG:
            return "null_island"
        last = self._last
        if self._left is not None and _consistent(self._left, fix) and (last is None or not _consistent(last, fix)):
            self._left = None  # back on the track the jump left
            self._take(fix)
            return None
        if last is None or _consistent(last, fix):
            if self._cand is not None:
                # taken after refusals: the reach grows with the time since the last fix taken, so this
                # may be the jumped track; the track it left stays acceptable
                self._left = last
            self._take(fix)
            return None
        first, latest = self._cand if self._cand is not None else (fix, fix)
        if self._cand is not None and not _consistent(latest, fix):
            first = fix
        self._cand = (first, fix)
        if fix.t_s - first.t_s >= JUMP_CONFIRM_S:
            self.jumps_followed += 1
            self._left = last
            self._take(fix)
            return None
        return "implausible_jump"

    def _take(self, fix: GnssFix) -> None:
        self._last = fix
        self._cand = None


def _consistent(a: GnssFix, b: GnssFix) -> bool:
    """Whether fix ``b`` is where a car seen at fix ``a`` can be (FixScreen)."""
    dt = b.t_s - a.t_s
    if not dt > 0.0:
        return True  # not judged here (a repeated or older epoch)
    from odonetd.nav.earth import ned_offset  # here: odonetd.nav imports this module

    d_n, d_e, _ = ned_offset(b.lat_rad, b.lon_rad, b.h_m, a.lat_rad, a.lon_rad, a.h_m)
    slack = 3.0 * math.hypot(_horizontal_sd(a), _horizontal_sd(b)) + JUMP_MARGIN_M
    va_n, va_e = float(a.v_n[0]), float(a.v_n[1])
    reach = PLAUSIBLE_SPEED_MPS * dt
    if math.isfinite(va_n) and math.isfinite(va_e):
        sd_v = a.sd_v_mps if math.isfinite(a.sd_v_mps) else 1.0
        off = math.hypot(d_n - va_n * dt, d_e - va_e * dt)
        return off <= min(0.5 * PLAUSIBLE_ACCEL_MPS2 * dt * dt + 3.0 * sd_v * dt, reach) + slack
    return math.hypot(d_n, d_e) <= reach + slack


def _horizontal_sd(fix: GnssFix) -> float:
    """The larger of a fix's north and east standard deviations (3 m where it has none: a single
    fix's typical one)."""
    return max(float(fix.sd_ned_m[0]), float(fix.sd_ned_m[1])) if fix.has_sd else 3.0
