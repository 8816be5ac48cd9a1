"""Resampling with anti-aliasing, bias and mounting compensation, and the cleaning of a real drive."""

from __future__ import annotations

import numpy as np
import pytest

from odonetd.nav.rotation import dcm_to_euler, euler_to_dcm
from odonetd.speed.cleaning import (
    CHANNELS,
    CleaningError,
    compensate,
    compensate_sample,
    resample,
    resample_response,
    stack_channels,
    strip_roll,
)


def _sine(rate_hz: float, f_hz: float, t_end: float = 20.0, jitter: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, t_end, 1.0 / rate_hz)
    t = t + rng.uniform(-jitter, jitter, t.size) / rate_hz
    return t, np.sin(2 * np.pi * f_hz * t)


@pytest.mark.parametrize("rate_hz", [100.0, 120.0])
def test_passband_sine_keeps_amplitude_and_phase(rate_hz):
    t, x = _sine(rate_hz, 3.0)
    t_out, y = resample(t, x)
    assert np.allclose(np.diff(t_out), 0.02)
    assert np.allclose(t_out * 50.0, np.round(t_out * 50.0))  # the grid is tied to the time base
    mid = (t_out > 1.0) & (t_out < t_out[-1] - 1.0)
    truth = np.sin(2 * np.pi * 3.0 * t_out)
    assert np.max(np.abs(y[mid] - truth[mid])) < 2e-3  # zero phase, unit gain


def test_jittered_stamps_are_handled():
    t, x = _sine(120.0, 2.0, jitter=0.2)
    t_out, y = resample(t, x)
    mid = (t_out > 1.0) & (t_out < t_out[-1] - 1.0)
    assert np.max(np.abs(y[mid] - np.sin(2 * np.pi * 2.0 * t_out[mid]))) < 1e-2


@pytest.mark.parametrize("f_hz", [30.0, 35.0, 45.0])
def test_above_output_nyquist_is_removed_not_aliased(f_hz):
    # a 35 Hz vibration sampled at 50 Hz without filtering would alias to 15 Hz at full amplitude
    t, x = _sine(120.0, f_hz)
    t_out, y = resample(t, x)
    mid = (t_out > 1.0) & (t_out < t_out[-1] - 1.0)
    assert np.max(np.abs(y[mid])) < 2e-3
    naive = np.interp(t_out, t, x)
    assert np.max(np.abs(naive[mid])) > 0.5  # what the filter saved us from


def test_response_figures_in_the_docstring():
    a = resample_response(np.array([0.0, 15.0, 20.0, 25.0, 30.0]))
    assert a[0] == pytest.approx(1.0, abs=1e-9)
    assert a[1] > 0.98  # flat to about 15 Hz
    assert 0.4 < a[2] < 0.6  # -6 dB at the 20 Hz cut-off
    assert a[3] < 3e-3 and a[4] < 3e-4  # stop band from the 25 Hz Nyquist


def test_gap_gives_nan_and_bad_input_is_refused():
    t, x = _sine(100.0, 1.0, t_end=10.0)
    keep = (t < 4.0) | (t > 5.0)
    t_out, y = resample(t[keep], np.column_stack([x, x])[keep])
    gap = (t_out > 4.1) & (t_out < 4.9)
    assert np.all(np.isnan(y[gap])) and np.all(np.isfinite(y[~gap & (t_out < 3.9)]))
    with pytest.raises(CleaningError):
        resample(t[::-1], x)
    with pytest.raises(CleaningError):
        resample(t, x[:-1])


def test_compensate_recovers_vehicle_frame_vectors():
    rng = np.random.default_rng(1)
    C_bv = euler_to_dcm(np.radians([180.0, -6.8, 185.4]))
    w_v = rng.normal(size=(200, 3)) * 0.1
    f_v = rng.normal(size=(200, 3)) + np.array([0, 0, -9.8])
    bg, ba = np.array([0.01, -0.02, 0.005]), np.array([0.1, 0.0, -0.2])
    w_b = w_v @ C_bv + bg  # x_b = C_bv^T x_v
    f_b = f_v @ C_bv + ba
    w2, f2 = compensate(w_b, f_b, bg, ba, C_bv)
    assert np.allclose(w2, w_v) and np.allclose(f2, f_v)
    w1, f1 = compensate(w_b[0], f_b[0], bg, ba, C_bv)  # one sample
    assert np.allclose(w1, w_v[0]) and np.allclose(f1, f_v[0])
    x = stack_channels(w2, f2)
    assert x.shape == (200, len(CHANNELS)) and x.dtype == np.float32
    with pytest.raises(CleaningError):
        compensate(w_b, f_b, bg, ba, np.eye(2))


def test_one_sample_on_floats_is_the_compensation_of_the_arrays():
    """compensate_sample (the daemon's per-sample path) computes compensate's vectors on floats."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        C_bv = euler_to_dcm(rng.uniform(-np.pi, np.pi, 3))
        w_b, f_b, bg, ba = rng.normal(size=3), rng.normal(size=3) * 9.8, rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1
        w, f = compensate(w_b, f_b, bg, ba, C_bv)
        ws, fs = compensate_sample(tuple(w_b.tolist()), tuple(f_b.tolist()), bg.tolist(), ba.tolist(), C_bv.tolist())
        assert np.allclose(ws, w, rtol=0, atol=1e-15) and np.allclose(fs, f, rtol=0, atol=1e-14)


def test_without_roll_only_pitch_and_heading_are_applied():
    C = euler_to_dcm(np.radians([30.0, 4.0, 100.0]))
    C0 = strip_roll(C)
    e = np.degrees(dcm_to_euler(C0))
    assert e == pytest.approx([0.0, 4.0, 100.0], abs=1e-9)
    w, f = compensate(np.array([1.0, 0, 0]), np.array([0, 0, -9.8]), np.zeros(3), np.zeros(3), C, apply_roll=False)
    assert np.allclose(w, C0 @ np.array([1.0, 0, 0]))
    # the forward axis is still found; gravity is rolled by 30 deg about it
    f_true = C @ np.array([0, 0, -9.8])
    _, f_full = compensate(np.zeros(3), np.array([0, 0, -9.8]), np.zeros(3), np.zeros(3), C)
    assert np.allclose(f_full, f_true)


def test_real_drive_is_cleaned_into_the_vehicle_frame(car2_clean):
    """gnssimu_drive0708a: the IMU is upside down and yawed; the cleaning must find z down, x forward."""
    cd = car2_clean
    assert np.allclose(np.diff(cd.t_s), 0.02, rtol=0, atol=1e-6)
    f = cd.x[:, 3:].astype(float)
    assert np.mean(f[:, 2]) < -9.5 and abs(np.mean(f[:, 0])) < 0.3 and abs(np.mean(f[:, 1])) < 0.3
    # forward specific force follows the reference's acceleration (sign and axis right)
    k = np.ones(25) / 25
    fx = np.convolve(f[:, 0], k, "same")
    acc = np.gradient(np.nan_to_num(cd.speed_label), cd.t_s)
    ok = np.isfinite(cd.speed_label)
    assert np.corrcoef(fx[ok], acc[ok])[0, 1] > 0.8
    # the yaw rate about z-down has the sign of a right turn giving rightward acceleration
    fy = np.convolve(f[:, 1], k, "same")
    lat = np.nan_to_num(cd.speed_label) * np.convolve(cd.x[:, 2].astype(float), k, "same")
    assert np.corrcoef(fy[ok], lat[ok])[0, 1] > 0.8


def test_reference_spikes_are_cleaned(drives_dir):
    """WID's speed_ref has RTK-jump spikes of several m/s; the label must not (README of the data)."""
    from odonetd.data.drive import load_drive
    from odonetlab.speed.dataset import clean_reference, label_speed

    d = load_drive(drives_dir / "wid_trial07")
    t = np.arange(d.speed_ref.t_s[0], d.speed_ref.t_s[-1], 0.02)
    ref = d.speed_ref.at(t)
    lab = label_speed(d, t)
    spike = (t > 121.0) & (t < 123.0)
    assert np.nanmax(ref[spike]) > 8.5  # the spike is in the reference
    assert np.nanmax(lab[spike]) < 7.0  # and not in the label
    pair = np.isfinite(lab[1:]) & np.isfinite(lab[:-1])
    acc = np.abs(np.diff(lab))[pair] / 0.02
    assert np.max(acc) < 6.0 and np.percentile(acc, 99) < 2.0  # no impossible accelerations left
    # the Hampel cleaner alone on a synthetic spike
    tt = np.arange(0, 20, 0.2)
    v = np.full(tt.size, 5.0)
    v[50:54] = 9.0  # a 0.8 s plateau from one position jump
    c, rej = clean_reference(tt, v)
    assert rej[50:54].all() and np.allclose(c, 5.0)


def test_a_gap_wider_than_the_kernels_main_lobe_gives_nan_not_a_blown_up_sum():
    """At the edge of a gap the windowed sinc sees only part of its weight; where that part is
    small, the normalised sum blows up (a KITTI cut gave 500 m/s^2 from a 10 m/s^2 signal, and the
    navigator integrated it; here a 0.31 s gap gave 2.4 m/s^2 of error on a 1 m/s^2 sine). Such
    instants are nan now; beside a gap what is left is the kernel's one-sided edge bias, below half
    the sine's amplitude."""
    from odonetd.speed.cleaning import resample

    t = np.arange(0.0, 10.0, 0.01)
    x = 9.8 + np.sin(2 * np.pi * 1.5 * t)
    for gap in (0.04, 0.07, 0.13, 0.31):
        keep = (t < 5.0) | (t >= 5.0 + gap)
        t_out, y = resample(t[keep], x[keep])
        ok = np.isfinite(y)
        assert (~ok).any() and np.all(np.abs(t_out[~ok] - 5.0 - 0.5 * gap) < 0.5 * gap + 0.05)
        inner = ok & (t_out > 0.2) & (t_out < 9.8)  # the record's own ends aside
        assert np.all(np.abs(y[inner] - (9.8 + np.sin(2 * np.pi * 1.5 * t_out[inner]))) < 0.6), gap
