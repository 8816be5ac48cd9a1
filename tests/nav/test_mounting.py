"""Offline mounting estimation and the IMU-only stationary detector (odonetlab.nav.mounting).

On the simulator the true mounting is known; on gnssimu_drive0708a the publisher's values are
the reference; on the WID drives (one car, one sensor, mount unknown) the estimates are compared
with each other. Run with ``-s`` to see the measured figures.
"""

from __future__ import annotations

import numpy as np
import pytest

from odonetd.data.drive import load_drive
from odonetlab.nav.mounting import (
    estimate_mounting,
    gnss_velocity,
    mounting_from_meta,
    rotation_error,
    stationary_mask,
)
from odonetd.nav.rotation import dcm_to_euler, euler_to_dcm
from odonetd.sim import GnssConfig, ImuErrors, random_drive, simulate, urban_loop

# (roll, pitch, yaw) of the IMU in the vehicle frame, degrees: level, upside down, upside down
# and turned 90 deg, arbitrary, on its side, nose down
MOUNTINGS_DEG = [(0, 0, 0), (180, 0, 0), (180, 0, 90), (180, 0, 180), (10, -5, 30), (90, 0, 45), (-30, 60, -150)]
TOL_DEG = {"roll": 1.0, "pitch": 0.5, "yaw": 0.5}


def _fixes(res):
    t = np.array([fx.t_s for fx in res.gnss])
    llh = np.array([fx.llh for fx in res.gnss])
    v = np.array([fx.v_n for fx in res.gnss])
    return t, llh, v


def _estimate_sim(res):
    t, llh, v = _fixes(res)
    v2, ok = gnss_velocity(t, llh, v)
    return estimate_mounting(res.imu.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, t[ok], v2[ok], llh_gnss=llh)


def _check(err_deg, est):
    for k, name in enumerate(("roll", "pitch", "yaw")):
        assert abs(err_deg[k]) < TOL_DEG[name], f"{name} error {err_deg[k]:.2f} deg (estimate {est.euler_bv_deg.round(2)})"


@pytest.mark.parametrize("mount_deg", MOUNTINGS_DEG)
def test_simulated_mounting_with_rtk_velocity(mount_deg):
    res = simulate(urban_loop(), ImuErrors.consumer_mems(), GnssConfig(), mounting=np.radians(mount_deg), seed=3)
    est = _estimate_sim(res)
    err = np.degrees(rotation_error(est.C_bv, res.C_bv))
    print(f"\nsim urban_loop mount {mount_deg}: error roll/pitch/yaw {err.round(3)} deg, sigma {np.degrees(est.sigma_rad).round(3)}")
    _check(err, est)
    # the planted accelerometer bias is found (in the IMU axes) to about 0.1 m/s^2
    assert np.abs(est.accel_bias_b - res.accel_bias_b.mean(axis=0)).max() < 0.15


@pytest.mark.parametrize("mount_deg", [(180, 0, 90), (0, 0, -90), (10, -5, 30)])
def test_simulated_mounting_from_positions_only_with_jumps(mount_deg):
    """WID-like GNSS: positions only (no velocity, no sd), 5 Hz, some 1 m jumps."""
    cfg = GnssConfig.wid_like(jumps=((60.0, 60.5, (1.0, 0.5, 0.8)), (120.0, 121.0, (-0.8, 0.0, 0.0))), outlier_prob=0.01)
    res = simulate(random_drive(7, 400.0), ImuErrors.consumer_mems(), cfg, mounting=np.radians(mount_deg), seed=8)
    est = _estimate_sim(res)
    err = np.degrees(rotation_error(est.C_bv, res.C_bv))
    print(f"\nsim random_drive, positions only, mount {mount_deg}: error {err.round(3)} deg, sigma {np.degrees(est.sigma_rad).round(3)}")
    _check(err, est)


def test_gnss_velocity_from_positions_rejects_jumps():
    cfg = GnssConfig.wid_like(jumps=((50.0, 50.2, (1.0, 0.0, 0.0)), (90.0, 92.0, (0.0, 1.2, 0.3))))
    res = simulate(urban_loop(), gnss_cfg=cfg, seed=2)
    t, llh, _ = _fixes(res)
    long_jump = (t > 89.0) & (t < 93.0)
    for strict in (False, True):
        v, ok = gnss_velocity(t, llh, invalidate_near_rejected=strict)
        err = np.linalg.norm(v - res.gnss_truth_v_n, axis=1)
        rms = np.sqrt(np.mean(err[ok & ~long_jump] ** 2))
        print(
            f"\ngnss_velocity from positions (strict={strict}): valid {ok.mean():.3f}, rms {rms:.3f} m/s "
            f"(outside the 2 s offset), max {err[ok & ~long_jump].max():.3f} m/s, max at the offset "
            f"{err[ok & long_jump].max():.3f} m/s"
        )
        assert ok.mean() > 0.97
        assert rms < 0.12  # 2 cm position noise at 5 Hz, turns of 3 m/s^2
        # the single-fix 1 m jump at 50 s is rejected (a central difference gives 2.5 m/s there)
        assert err[ok & (t > 49.0) & (t < 51.5)].max() < 0.35
        if strict:  # the edges of a 2 s, 1.2 m offset are dropped rather than differenced
            assert err[ok & long_jump].max() < 0.35
    # receiver velocities are passed through untouched
    v_rx = res.gnss_truth_v_n + 0.01
    v2, ok2 = gnss_velocity(t, llh, v_rx)
    assert ok2.all() and np.array_equal(v2, v_rx)


def test_stationary_mask_on_the_simulator():
    err = ImuErrors.consumer_mems(vibration_accel_rms_mps2=0.3, vibration_gyro_rms_rad_s=0.015)
    res = simulate(random_drive(3, 600.0), err, seed=2)
    m = stationary_mask(res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b)
    truth = res.truth.speed_mps < 0.1
    tp, fp, fn = np.sum(m & truth), np.sum(m & ~truth), np.sum(~m & truth)
    print(f"\nsim stationary detector: precision {tp / (tp + fp):.3f} recall {tp / (tp + fn):.3f}")
    assert tp / (tp + fp) > 0.9 and tp / (tp + fn) > 0.9
    assert np.all(res.truth.speed_mps[m] < 2.0)
    with pytest.raises(ValueError, match="shapes"):
        stationary_mask(res.t_s, res.imu.omega_ib_b[:-1], res.imu.f_ib_b)


def test_estimate_refuses_too_little_driving():
    from odonetd.sim import stationary

    res = simulate(stationary(60.0), ImuErrors.consumer_mems())
    t, llh, v = _fixes(res)
    with pytest.raises(ValueError, match="epochs faster than"):
        estimate_mounting(res.imu.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, t, v)
    with pytest.raises(ValueError, match="GNSS velocity shape"):
        estimate_mounting(res.imu.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, t, v[:-1])


# ----------------------------------------------------------------------------------------------
# real drives
# ----------------------------------------------------------------------------------------------
def _estimate_drive(d):
    v, ok = gnss_velocity(d.gnss.t_s, d.gnss.llh_rad, d.gnss.v_n)
    return estimate_mounting(d.imu.t_s, d.imu.omega_ib_b, d.imu.f_ib_b, d.gnss.t_s[ok], v[ok], llh_gnss=d.gnss.llh_rad)


def test_gnssimu_drive0708a_agrees_with_the_publisher(drives_dir):
    path = drives_dir / "gnssimu_drive0708a"
    if not path.is_dir():
        pytest.skip(f"{path} not found")
    d = load_drive(path)
    est = _estimate_drive(d)
    C_pub = mounting_from_meta(d.meta)
    err = np.degrees(rotation_error(est.C_bv, C_pub))
    print(
        f"\ngnssimu_drive0708a: estimate {est.euler_bv_deg.round(2)} deg, publisher "
        f"{np.degrees(dcm_to_euler(C_pub)).round(2)} deg; difference roll/pitch/yaw {err.round(2)} deg, "
        f"sigma {np.degrees(est.sigma_rad).round(2)}, accel bias {est.accel_bias_b.round(3)}, {est.n_used} epochs"
    )
    assert np.all(np.abs(err) < 1.0)
    # the composition: misalignment applied after the orientation; the other readings are far off
    o, m = np.radians([180, 0, 180]), np.radians([0, -6.79, 5.35])
    others = {
        "orientation @ misalignment": euler_to_dcm(o) @ euler_to_dcm(m),
        "angles added": euler_to_dcm(o + m),
        "misalignment transposed": euler_to_dcm(m).T @ euler_to_dcm(o),
    }
    for name, C in others.items():
        off = np.degrees(np.linalg.norm(rotation_error(est.C_bv, C)))
        assert off > 5.0, f"composition '{name}' is only {off:.1f} deg from the estimate"
    np.testing.assert_allclose(C_pub, euler_to_dcm(m) @ euler_to_dcm(o))


def test_mounting_from_meta_refuses_text_without_angles():
    with pytest.raises(ValueError, match="misalignment"):
        mounting_from_meta({"imu": "a MEMS IMU, orientation unknown"})


def _mean_rotation(Cs, weights):
    """Chordal L2 mean of rotation matrices (projection of the weighted sum onto SO(3))."""
    u, _, vt = np.linalg.svd(sum(w * C for w, C in zip(weights, Cs)))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def test_wid_drives_agree_with_each_other(drive_paths):
    """One car and one Xsens DOT (its gravity direction at the shared parking spots of
    trials 03/04 and 06/07 is identical), mount unknown: the estimates should agree."""
    wid = [p for p in drive_paths if p.name.startswith("wid_")]
    if len(wid) < 2:
        pytest.skip("fewer than two WID drives")
    ests = {p.name: _estimate_drive(load_drive(p)) for p in wid}
    sig = np.array([np.degrees(e.sigma_rad) for e in ests.values()])
    good = sig[:, 2] < 10.0
    C_ref = _mean_rotation([e.C_bv for e in ests.values()], good / np.maximum(sig[:, 2], 1.0) ** 2)
    devs = np.array([np.degrees(rotation_error(e.C_bv, C_ref)) for e in ests.values()])
    print(f"\nWID mounting estimates (roll, pitch, yaw deg); weighted mean {np.degrees(dcm_to_euler(C_ref)).round(2)}:")
    for (name, e), s_, dev in zip(ests.items(), sig, devs):
        print(f"  {name}: {e.euler_bv_deg.round(2)} sigma {s_.round(2)} difference to the mean {dev.round(2)} epochs {e.n_used}")
    spread = np.ptp(devs[good], axis=0)
    print(f"  spread (max - min) over the {good.sum()} drives with yaw sigma < 10 deg: {spread.round(2)} deg")
    for (name, _), s_, dev in zip(ests.items(), sig, devs):
        # every drive agrees with the mean within 3 sigma plus 3 deg, or says it cannot tell
        assert np.all(np.abs(dev[1:]) < 3.0 * s_[1:] + 3.0), f"{name}: {dev.round(2)} vs sigma {s_.round(2)}"
    assert good.sum() >= len(wid) - 1
    assert spread[2] < 12.0 and spread[1] < 8.0


def test_stationary_detector_on_the_real_drives(drive_paths):
    """Precision / recall of the IMU-only detector against speed_ref < 0.1 m/s (the WID reference
    comes from differenced RTK positions and itself reads 0.1-0.5 m/s, with spikes, while parked)."""
    tot = np.zeros(3)
    print("\nstationary detector vs speed_ref < 0.1 m/s:")
    for p in drive_paths:
        d = load_drive(p)
        m = stationary_mask(d.imu.t_s, d.imu.omega_ib_b, d.imu.f_ib_b)
        sp = d.speed_ref.at(d.imu.t_s)
        ok = np.isfinite(sp)
        truth = sp < 0.1
        tp, fp, fn = np.sum(m & truth & ok), np.sum(m & ~truth & ok), np.sum(~m & truth & ok)
        tot += (tp, fp, fn)
        fast = np.sum(m & ok & (sp > 1.0))
        print(f"  {p.name}: precision {tp / max(tp + fp, 1):.3f} recall {tp / max(tp + fn, 1):.3f} (detections at > 1 m/s: {fast})")
    tp, fp, fn = tot
    print(f"  all drives: precision {tp / (tp + fp):.3f} recall {tp / (tp + fn):.3f}")
    assert tp / (tp + fn) > 0.9
    assert tp / (tp + fp) > 0.7
