"""Which drives have clean RTK (odonetlab/evaluation/gnss_quality.py): a series that jumps is found
whatever its velocity columns say, a smooth one is clean, and on the real drives the test finds
the jumps the data's README describes (WID trial06 and trial07) and names the same clean WID drives
as the issue (trial02 and trial08)."""

from __future__ import annotations

import numpy as np

from odonetd.data.drive import GnssSeries, load_drive
from odonetlab.evaluation.gnss_quality import JUMP_M, MAX_JUMPS, gnss_quality


def _series(t: np.ndarray, north_m: np.ndarray, up_m: np.ndarray, fix: int = 1) -> GnssSeries:
    lat0 = 49.0
    nan3 = np.full((t.size, 3), np.nan)
    return GnssSeries(t_s=t, lat_deg=lat0 + np.degrees(north_m / 6_371_000.0), lon_deg=np.full(t.size, 8.4),
                      h_m=115.0 + up_m, sd_ned_m=nan3, v_n=nan3, fix=np.full(t.size, fix))  # fmt: skip


def test_a_smooth_braking_drive_is_clean_and_jumps_are_counted():
    t = np.arange(0.0, 60.0, 0.2)
    v = np.clip(15.0 - 0.8 * t, 0.0, None)  # 15 m/s braking at 0.8 m/s^2 to a standstill
    north = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.2)])
    smooth = gnss_quality(_series(t, north, np.zeros(t.size)))
    assert smooth.clean_rtk and smooth.jumps_h == smooth.jumps_v == 0 and smooth.max_jump_h_m < 0.05
    jumped = north.copy()
    jumped[100:110] += 1.0  # a metre north for 2 s: two jumps (out and back)
    up = np.zeros(t.size)
    up[200:] += 3.0  # and a 3 m step in height
    q = gnss_quality(_series(t, jumped, up))
    assert q.jumps_h >= 2 and q.jumps_v >= 1 and q.max_jump_v_m > 2.0
    assert gnss_quality(_series(t, north, np.zeros(t.size), fix=2)).clean_rtk is False  # RTK float
    many = north.copy()
    many[10 : 10 + 4 * MAX_JUMPS : 4] += 2 * JUMP_M
    assert not gnss_quality(_series(t, many, np.zeros(t.size))).clean_rtk


def test_the_real_drives_clean_rtk_matches_what_is_known_of_them(drives_dir):
    clean = {n: gnss_quality(load_drive(drives_dir / n).gnss).clean_rtk
             for n in ("wid_trial02", "wid_trial06", "wid_trial07", "wid_trial08", "gnssimu_drive0708a")}  # fmt: skip
    assert clean == {"wid_trial02": True, "wid_trial06": False, "wid_trial07": False, "wid_trial08": True,
                     "gnssimu_drive0708a": True}  # fmt: skip
