"""The IMU-only standstill detector (odonetd.nav.standstill_detector): a standstill found in any
sensor orientation, driving never flagged, the streaming form equal to its definition."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from odonetd.nav.standstill_detector import ImuStandstillDetector


def _flags(t, W, F) -> np.ndarray:
    det = ImuStandstillDetector(50.0)
    out = [det.push(float(t[k]), W[k], F[k]) for k in range(len(t))]
    return np.array([-1 if x is None else int(x) for x in out])


def _by_definition(t, W, F, n_lp=12, n_win=50, w_max=0.004, f_max=0.05) -> np.ndarray:
    """Trailing boxcar of n_lp samples, then the rms deviation over the trailing n_win low-passed
    samples (square root of the trace of the covariance), computed on whole arrays."""
    X = np.column_stack([W, F])
    c = np.cumsum(np.vstack([np.zeros(6), X]), axis=0)
    lp = (c[n_lp:] - c[:-n_lp]) / n_lp  # lp[j] ends at sample j + n_lp - 1
    out = np.full(len(t), -1)
    for j in range(n_win - 1, len(lp)):
        win = lp[j - n_win + 1 : j + 1]
        var = win.var(axis=0)
        out[j + n_lp - 1] = int(var[:3].sum() < w_max**2 and var[3:].sum() < f_max**2)
    return out


@pytest.mark.parametrize("mounting_deg", [(0.0, 0.0, 0.0), (180.0, 0.0, 180.0), (180.0, -6.8, 185.4), (37.0, 61.0, -120.0)])
def test_a_standstill_is_found_in_any_orientation_and_driving_is_not(mounting_deg):
    """A simulated drive (consumer MEMS noise and biases, and road vibration of the level the real
    drives show, 0.5 m/s^2 rms at 10 m/s, scaling with the speed) with three standstills, the IMU
    mounted level, upside down as the gnssimu car's, and at an arbitrary angle: after the windows
    fill, every sample of a standstill that began 1.25 s earlier is flagged and no sample above
    2 m/s is (below, the simulator's vibration fades to nothing: the detector's creep limit)."""
    import dataclasses

    from odonetd.sim import GnssConfig, ImuErrors, Scenario, accelerate, cruise, simulate, stop, turn

    errors = dataclasses.replace(ImuErrors.consumer_mems(), vibration_accel_rms_mps2=0.5, vibration_gyro_rms_rad_s=0.03)

    res = simulate(Scenario("stops", (stop(8.0), accelerate(10.0, 2.0), cruise(10.0), turn(90, radius_m=40.0),
                                      accelerate(0.0, 2.0), stop(6.0), accelerate(5.0, 1.0), cruise(5.0),
                                      accelerate(0.0, 1.0), stop(6.0))),
                   errors, GnssConfig(), mounting=np.radians(mounting_deg), rate_hz=50.0, seed=3)  # fmt: skip
    t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
    flags = _flags(t, W, F)
    assert np.array_equal(flags, _by_definition(t, W, F))
    still = v < 1e-6
    # a standstill is judged on the 1.25 s of samples before: the first 1.25 s of each is not asked
    settled = np.array([k >= 63 and still[k - 63 : k + 1].all() for k in range(t.size)])
    assert settled.sum() > 500
    assert (flags[settled] == 1).all()
    assert (flags[v > 2.0] != 1).all()


def test_gaps_and_time_going_back_restart_the_windows():
    det = ImuStandstillDetector(50.0)
    w, f = (0.0, 0.0, 0.0), (0.0, 0.0, -9.81)
    got = [det.push(k * 0.02, w, f) for k in range(70)]
    assert got[60] is True and got[61] is True
    assert det.push(69 * 0.02 + 0.5, w, f) is None  # a 0.5 s gap
    assert det.push(69 * 0.02 + 0.4, w, f) is None  # back in time
    with pytest.raises(ValueError, match="sample_rate_hz"):
        ImuStandstillDetector(0.0)


# real drives: (name, has standstills with a clean reference)
REAL = [("gnssimu_drive0708a", True), ("wid_trial02", True), ("kitti_0926_0087", False), ("kitti_0930_0028", False),
        ("kitti_0926_0022", False)]


@pytest.mark.parametrize("name,still_ref", REAL)
def test_real_drives_standstills_found_and_driving_never_flagged(drives_dir: Path, name: str, still_ref: bool):
    """Against speed_ref (still below 0.1 m/s) on the 50 Hz samples of the daemon's rate: the
    gnssimu car's IMU mounted 180/0/180 deg (and -6.8 deg pitch, 5.4 deg yaw), the WID car's
    consumer MEMS, and KITTI drives without a standstill. No sample above 1 m/s is flagged; where
    the drive stands still, precision >= 95 % and recall >= 80 %."""
    from odonetd.data.drive import load_drive
    from odonetd.speed.cleaning import resample

    path = drives_dir / name
    if not path.is_dir():
        pytest.skip(f"no drive {path}")
    d = load_drive(path)
    t, x = resample(d.imu.t_s, np.column_stack([d.imu.omega_ib_b, d.imu.f_ib_b]))
    ok = np.all(np.isfinite(x), axis=1)
    t, x = t[ok], x[ok]
    flags = _flags(t, x[:, :3], x[:, 3:])
    v = np.interp(t, d.speed_ref.t_s, d.speed_ref.speed_mps)
    judged = flags >= 0
    still, moving = v < 0.1, v > 1.0
    tp = int(np.sum((flags == 1) & still & judged))
    n_flag, n_still = int(np.sum((flags == 1) & judged)), int(np.sum(still & judged))
    wrong = int(np.sum((flags == 1) & moving))
    print(f"\n{name}: flagged {n_flag}, of them still {tp}; still {n_still}; flagged above 1 m/s {wrong} of "
          f"{int(np.sum(moving & judged))}" + (f"; precision {tp / n_flag:.3f}, recall {tp / n_still:.3f}" if still_ref else ""))
    assert wrong == 0
    if still_ref:
        assert tp / n_flag >= 0.95 and tp / n_still >= 0.80
