"""The causal IMU-only standstill test (odonetd.nav.imu_standstill), on a synthetic IMU and on real drives."""

from __future__ import annotations

import numpy as np
import pytest

from odonetd.nav.imu_standstill import ImuStandstill

RATE_HZ = 50.0


def _feed(det: ImuStandstill, t0: float, n: int, rng, f_mean, accel_noise: float, gyro_noise: float, accel_fwd=0.0):
    """n samples from t0; returns the test's answer after each."""
    out = []
    for k in range(n):
        t = t0 + k / RATE_HZ
        f = np.array(f_mean) + rng.normal(0.0, accel_noise, 3) + np.array((accel_fwd, 0.0, 0.0))
        w = rng.normal(0.0, gyro_noise, 3)
        det.add(t, w, f)
        out.append(det.stationary())
    return out


def test_rest_then_a_start():
    rng = np.random.default_rng(3)
    det = ImuStandstill()
    g = (0.3, -0.2, -9.79)  # any orientation: a tilted sensor
    rest = _feed(det, 0.0, 150, rng, g, accel_noise=0.05, gyro_noise=0.005)  # idle vibration, 3 s
    assert all(r is None for r in rest[:55])  # not before the low-pass and the window are filled
    assert all(r is True for r in rest[70:])
    start = _feed(det, 3.0, 50, rng, g, accel_noise=0.05, gyro_noise=0.005, accel_fwd=1.5)  # 1.5 m/s^2 forward
    first_moving = next(i for i, r in enumerate(start) if r is False)
    assert first_moving / RATE_HZ <= 0.2, f"the start seen after {first_moving / RATE_HZ:.2f} s"
    drive = _feed(det, 4.0, 100, rng, g, accel_noise=0.4, gyro_noise=0.02)  # road vibration at a steady speed
    assert not any(drive)


@pytest.mark.parametrize("name", ["gnssimu_drive0708a", "wid_trial02"])
def test_on_real_drives_few_false_standstills(drives_dir, name):
    """At most 5 % of the samples flagged still have a reference speed above 0.3 m/s, and at least
    80 % of the standstill time (reference below 0.05 m/s) is found."""
    from odonetd.data.drive import load_drive

    d = load_drive(drives_dir / name)
    t, w, f = d.imu.t_s, d.imu.omega_ib_b, d.imu.f_ib_b
    det, at, flags = ImuStandstill(), [], []
    for k in range(len(t)):
        det.add(float(t[k]), w[k], f[k])
        if k % 10 == 0:
            at.append(t[k])
            flags.append(det.stationary() is True)
    s, v = np.array(flags), d.speed_ref.at(np.array(at))
    ok = np.isfinite(v)
    s, v = s[ok], v[ok]
    precision = (s & (v < 0.3)).sum() / max(s.sum(), 1)
    recall = (s & (v < 0.05)).sum() / max((v < 0.05).sum(), 1)
    print(f"\n{name}: flagged {s.mean():.1%}, precision {precision:.1%}, recall {recall:.1%}")
    assert precision >= 0.95 and recall >= 0.8
