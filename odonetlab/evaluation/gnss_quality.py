"""Whether a drive's GNSS is clean RTK: the pool the new box's speed with GNSS is scored on.

A car cannot leave the straight line through its two previous fixes by more than half a metre in
0.2 s (that takes 25 m/s^2); an RTK solution that jumps does (the WID drives' jumps of up to a
metre, the OXTS blends of two KITTI drives that step by metres in position and height). A drive is
clean RTK when at least :data:`MIN_RTK_SHARE` of its fixes are RTK fixed and fewer than
:data:`MAX_JUMPS` fixes jump so, horizontally or vertically. The test reads the positions alone, so it applies alike to files with and without
velocity and says nothing of how the filter did on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odonetd.data.drive import Drive, GnssSeries
from odonetd.nav.earth import radii

JUMP_M = 0.5  # departure from the extrapolation of the two previous fixes
MAX_GAP_S = 0.5  # fixes further apart are not compared
MAX_JUMPS = 5
MIN_RTK_SHARE = 0.99  # a few float fixes in a drive (gnssimu_drive0708a: 8 of 1,060) leave it clean
RTK_FIXED = 1  # gnss.csv's fix code


@dataclass(frozen=True)
class GnssQuality:
    fixes: int
    rtk_fixed: int
    jumps_h: int  # fixes more than JUMP_M off the extrapolation, horizontally
    jumps_v: int  # ... vertically
    max_jump_h_m: float
    max_jump_v_m: float

    @property
    def clean_rtk(self) -> bool:
        return (self.fixes > 0 and self.rtk_fixed >= MIN_RTK_SHARE * self.fixes
                and max(self.jumps_h, self.jumps_v) < MAX_JUMPS)  # fmt: skip


def gnss_quality(gnss: GnssSeries) -> GnssQuality:
    """The jumps of ``gnss``: each fix against the straight line through the two before it."""
    t = np.asarray(gnss.t_s, dtype=float)
    n = t.size
    rtk = int(np.sum(np.asarray(gnss.fix) == RTK_FIXED))
    if n < 3:
        return GnssQuality(n, rtk, 0, 0, 0.0, 0.0)
    lat = np.radians(np.asarray(gnss.lat_deg, dtype=float))
    lon = np.radians(np.asarray(gnss.lon_deg, dtype=float))
    rm, rn = radii(float(lat[0]))
    p = np.column_stack([(lat - lat[0]) * rm, (lon - lon[0]) * rn * np.cos(lat[0]), -np.asarray(gnss.h_m, dtype=float)])
    dt1, dt2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    ok = (dt1 > 0) & (dt2 > 0) & (dt1 < MAX_GAP_S) & (dt2 < MAX_GAP_S)
    ratio = np.divide(dt2, dt1, out=np.zeros_like(dt2), where=dt1 > 0)
    resid = p[2:] - (p[1:-1] + (p[1:-1] - p[:-2]) * ratio[:, None])
    rh = np.hypot(resid[:, 0], resid[:, 1])[ok]
    rv = np.abs(resid[:, 2])[ok]
    return GnssQuality(
        fixes=n, rtk_fixed=rtk, jumps_h=int(np.sum(rh > JUMP_M)), jumps_v=int(np.sum(rv > JUMP_M)),
        max_jump_h_m=float(rh.max()) if rh.size else 0.0, max_jump_v_m=float(rv.max()) if rv.size else 0.0,
    )  # fmt: skip


def clean_rtk_drives(drives: list[Drive]) -> list[str]:
    """The names of the drives whose GNSS is clean RTK (module docstring)."""
    return [d.name for d in drives if gnss_quality(d.gnss).clean_rtk]
