"""The Navigator on every real drive in ../shared/data/drives (native IMU rate).

Configuration comes from each drive itself (odonetlab.nav.replay.drive_setup): the offline mounting
estimate of odonetlab.nav.mounting, the IMU noise measured at a standstill, meta.yaml's antenna lever
arm. The tables for the report (all-GNSS agreement, 60 s outages NHC-only vs reference speed as
odometer) are printed by ``tools/nav_real_drives.py``; the outage test here runs with
``ODONETD_SLOW=1``.

RTK quality differs a lot between the drives: gnssimu_drive0708a, wid_trial02 and wid_trial08 are
clean, while wid_trial03/04/06/07 hold 60-160 fixes each implying accelerations above 5 m/s^2
(position jumps of up to a metre, lasting up to seconds). The filter refuses those, so its
agreement with the raw RTK is measured against the *consistent* fixes (replay.consistent_fixes).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from odonetd.data.drive import load_drive
from odonetlab.nav import replay
from odonetlab.nav.replay import consistent_fixes
from odonetlab.nav.mounting import mounting_from_meta
from odonetd.nav.rotation import dcm_to_quat, quat_to_rotvec

DEG = math.pi / 180.0
CLEAN = ("gnssimu_drive0708a", "wid_trial02", "wid_trial08")


@pytest.fixture(scope="module")
def all_gnss(drive_paths):
    out = {}
    # the WID and gnssimu drives these figures are of; the KITTI drives (many under a minute, some
    # never faster than the offline estimator's 2 m/s) are replayed from nothing by tests/daemon/test_e2e_drives.py
    for p in [p for p in drive_paths if not p.name.startswith("kitti_")]:
        d = load_drive(p)
        setup = replay.drive_setup(d)
        r = replay.replay_drive(d, setup.cfg, C_bv=setup.C_bv, mounting_sd_rad=setup.mounting_sd_rad, stationary=setup.stationary)
        out[p.name] = (d, setup, r)
    return out


def test_all_gnss_positions_agree_with_rtk(all_gnss):
    """With all GNSS used, the filter's antenna position against the consistent RTK fixes:
    clean drives RMS < 1 m (measured: wid_trial08 0.02 m, wid_trial02 0.06 m, gnssimu 0.78 m,
    limited by that IMU's noise: 2.5 deg/s per sample on one gyro axis), the jumpy WID drives
    RMS < 10 m (measured 0.4-3.6 m: limited by RTK excursions lasting seconds, which the gate
    refuses while the INS/NHC drifts, and by the resets onto GNSS that follow; a weakness)."""
    rows = []
    for name, (d, setup, r) in all_gnss.items():
        assert r.t_s.size > 0, f"{name}: never initialised"
        ok = consistent_fixes(d)
        tf, eh = replay.horizontal_errors(r, d)
        keep = np.isin(d.gnss.t_s, tf) & ok
        e_ok = eh[np.isin(tf, d.gnss.t_s[keep])]
        rms_ok = float(np.sqrt(np.mean(e_ok**2)))
        rms_all = float(np.sqrt(np.mean(eh**2)))
        rows.append((name, rms_ok, rms_all, int((~ok).sum())))
        print(f"\n{name}: horizontal RMS vs consistent fixes {rms_ok:.3f} m (vs all fixes {rms_all:.3f} m, {int((~ok).sum())} inconsistent fixes)")
        assert rms_ok < (1.0 if name in CLEAN else 10.0), name
    assert len(rows) >= 7 or len(rows) == len(all_gnss)


def test_gnssimu_mounting_agrees_with_publisher(all_gnss):
    """gnssimu_drive0708a: the publisher's C_bv is roll/pitch/yaw 180/0/180 deg composed with a
    misalignment of 0/-6.79/5.35 deg as ``C_bv = euler(misalignment) @ euler(orientation)``
    (odonetlab.nav.mounting.mounting_from_meta; the other order, or the transposes, disagree with the
    data by several degrees). After the drive, the online-refined mounting agrees with it within
    1 deg in pitch and heading (the vehicle y and z components of the error rotation); roll, which
    NHC cannot observe, within 2 deg. Measured: see the printout."""
    if "gnssimu_drive0708a" not in all_gnss:
        pytest.skip("gnssimu_drive0708a not in the drives folder")
    d, setup, r = all_gnss["gnssimu_drive0708a"]
    C_pub = mounting_from_meta(d.meta)
    nav = r.navigator
    err_online = quat_to_rotvec(dcm_to_quat(nav.C_bv @ C_pub.T))
    err_offline = quat_to_rotvec(dcm_to_quat(setup.C_bv @ C_pub.T))
    print(f"\ngnssimu mounting error vs publisher (roll, pitch, yaw about vehicle axes): offline {np.degrees(err_offline).round(2)} deg, online-refined {np.degrees(err_online).round(2)} deg, status {nav.solution.mounting_status}")
    assert abs(err_online[1]) < 1.0 * DEG and abs(err_online[2]) < 1.0 * DEG
    assert abs(err_online[0]) < 2.0 * DEG


def test_health_on_real_drives(all_gnss):
    """Every drive aligns from its own data (stationary start or in motion), and no NaN reaches
    the solution; gating, steps and resets are reported."""
    for name, (d, setup, r) in all_gnss.items():
        assert np.isfinite(r.antenna_llh).all(), name
        h = r.navigator.health
        assert h["gnss"].accepted > 100, name
        assert h["nhc"].accepted > 100, name


@pytest.mark.skipif(not os.environ.get("ODONETD_SLOW"), reason="set ODONETD_SLOW=1 (about 1 min)")
@pytest.mark.parametrize("name", ["gnssimu_drive0708a", "wid_trial08"])
def test_outage_reference_speed_as_odometer_beats_nhc(drives_dir, name):
    """One 60 s outage 30 s after alignment: the reference speed as a 0.1 m/s wheel odometer keeps
    the maximum horizontal error below half of NHC only's, and NHC only below 50 m."""
    path = drives_dir / name
    if not path.is_dir():
        pytest.skip(f"{name} absent")
    d = load_drive(path)
    setup = replay.drive_setup(d)
    r0 = replay.replay_drive(d, setup.cfg, C_bv=setup.C_bv, mounting_sd_rad=setup.mounting_sd_rad, stationary=setup.stationary)
    (a, b), = replay.outage_windows(r0.t_aided_s, d.t_span_s[1], 30.0)[:1]
    errs = {}
    for mode in (None, "wheel"):
        r = replay.replay_drive(
            d, setup.cfg, C_bv=setup.C_bv, mounting_sd_rad=setup.mounting_sd_rad, stationary=setup.stationary,
            outages=((a, b),), speed_source=mode, speed_sigma_mps=0.1,
        )  # fmt: skip
        _, eh = replay.horizontal_errors(r, d, a, b)
        errs[mode] = float(eh.max())
    print(f"\n{name} outage {a - d.t_span_s[0]:.0f}-{b - d.t_span_s[0]:.0f} s: NHC only {errs[None]:.2f} m, reference speed {errs['wheel']:.2f} m")
    assert errs[None] < 50.0
    assert errs["wheel"] < 0.5 * errs[None]
