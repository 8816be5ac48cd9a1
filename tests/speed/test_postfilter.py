"""Post-filters of the 50 Hz speed: the shipped kalman_imu, the studied ones beside it (the paper's FIR:
what 64 taps really do; the speed-only Kalman filter), zero velocity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from odonetlab.training.postfilters import (
    FirFilter,
    KalmanSpeed,
    design_fir_lowpass,
    fir_response,
    make_study_postfilter,
    response_edges,
    zero_velocity_from,
)
from odonetd.params import ConfigError, build
from odonetd.speed.config import SpeedConfig
from odonetd.speed.postfilter import KalmanImuSpeed, PassThrough, filter_series, make_postfilter, zero_velocity_flag

RATE = 50.0


def test_fir64_cannot_realise_0p1_hz():
    taps = design_fir_lowpass(64, 0.1, RATE)
    assert len(taps) == 65 and taps.sum() == pytest.approx(1.0)
    assert np.allclose(taps, taps[::-1])  # linear phase
    e = response_edges(taps, RATE)
    assert e["delay_s"] == pytest.approx(0.64)
    # measured: the -3 dB point is at 0.51 Hz, not 0.1 Hz, and -20 dB is reached only at 1.2 Hz
    assert 0.45 < e["f_3db_hz"] < 0.6
    assert 1.0 < e["f_20db_hz"] < 1.4
    assert fir_response(taps, RATE, np.array([0.1]))[0] > 0.85  # 0.1 Hz passes almost untouched


def test_fir_step_delay_is_half_the_order():
    f = FirFilter(design_fir_lowpass(64, 0.1, RATE), RATE)
    x = np.r_[np.zeros(100), np.full(200, 5.0)]
    y = filter_series(f, x)
    assert y[0] == 0.0 and y[-1] == pytest.approx(5.0)
    half = int(np.argmax(y >= 2.5))
    assert half - 100 == 32  # 50 % of the step after 32 samples = 0.64 s


def test_fir_starts_without_ramp():
    f = FirFilter(design_fir_lowpass(24, 0.1, RATE), RATE)
    assert f.step(3.0) == pytest.approx(3.0)


def test_kalman_smooths_noise_without_bias():
    rng = np.random.default_rng(0)
    truth = np.r_[np.full(500, 5.0), np.linspace(5, 10, 500), np.full(500, 10.0)]
    z = truth + rng.normal(0, 0.5, truth.size)
    y = filter_series(KalmanSpeed(RATE, 0.5, 0.5), z)
    assert np.sqrt(np.mean((y[100:] - truth[100:]) ** 2)) < 0.2
    assert abs(np.mean(y[-300:] - 10.0)) < 0.1


def test_kalman_imu_tracks_acceleration_without_lag():
    """With the forward specific force as input the filter follows a ramp with no delay."""
    rng = np.random.default_rng(1)
    n = 1500
    a = np.zeros(n)
    a[500:1000] = 1.0  # 1 m/s^2 for 10 s
    truth = np.cumsum(a) / RATE + 2.0
    slope_g = 0.3  # road slope / pitch error seen by the accelerometer
    fx = a + slope_g + rng.normal(0, 0.05, n)
    z = truth + rng.normal(0, 0.5, n)
    y_imu = filter_series(KalmanImuSpeed(RATE, 0.5, 0.3, 0.01), z, fx)
    y_fir = filter_series(FirFilter(design_fir_lowpass(64, 0.1, RATE), RATE), z)
    ramp = slice(600, 1000)
    assert np.sqrt(np.mean((y_imu[ramp] - truth[ramp]) ** 2)) < 0.15
    # the FIR lags the ramp by 0.64 s: 0.64 m/s of error on top of its noise
    assert np.mean(truth[ramp] - y_fir[ramp]) > 0.5
    assert abs(np.mean(truth[ramp] - y_imu[ramp])) < 0.1


@pytest.mark.parametrize("kind", ["none", "fir64", "fir_short", "kalman", "kalman_imu"])
def test_factory_and_clamp(kind):
    f = make_study_postfilter(kind)
    out = [f.step(-1.0, 0.0) for _ in range(100)]
    assert min(out) >= 0.0
    f.reset()
    assert f.step(4.0, 0.0) == pytest.approx(4.0)
    assert f.delay_s == pytest.approx({"fir64": 0.64, "fir_short": 0.24}.get(kind, 0.0))


def test_the_daemon_offers_the_shipped_filter_and_none_only():
    assert isinstance(make_postfilter(SpeedConfig()), KalmanImuSpeed)
    assert isinstance(make_postfilter(dataclasses.replace(SpeedConfig(), postfilter="none")), PassThrough)
    with pytest.raises(ConfigError, match="speed.postfilter.*'fir64'"):
        build(SpeedConfig, {"postfilter": "fir64"}, source="odonetd.yaml", prefix="speed")


def test_zero_velocity_threshold():
    def zv(v):
        return zero_velocity_flag(v, 0.1)

    assert zv(0.0) and zv(0.099) and not zv(0.1) and not zv(3.0) and not zv(float("nan"))


def test_zero_velocity_flag_from_each_source():
    """The standstill sources the studies compare (the daemon's is ``filtered``), on series as the
    offline evaluation calls it and on floats as per sample; nan is never standstill."""
    raw = np.array([0.0, 0.0, 0.05, 0.5, np.nan, 0.0])
    filt = np.array([0.05, 0.2, 0.4, 0.05, 0.0, np.nan])
    flags = {src: list(zero_velocity_from(raw, filt, src, 0.1, 0.3)) for src in ("filtered", "raw", "raw_unless_filtered_moving")}
    assert flags["filtered"] == [True, False, False, True, True, False] == list(zero_velocity_flag(filt, 0.1))
    assert flags["raw"] == [True, True, True, False, False, True]
    # the network says zero, and the filtered speed (which follows the IMU) is not yet moving
    assert flags["raw_unless_filtered_moving"] == [True, True, False, False, False, False]
    one = zero_velocity_from(0.0, 0.2, "raw_unless_filtered_moving", 0.1, 0.3)
    assert isinstance(one, bool) and one
    assert zero_velocity_from(0.0, 0.3, "raw_unless_filtered_moving", 0.1, 0.3) is False
    with pytest.raises(ValueError, match="zero-velocity source 'fast'"):
        zero_velocity_from(0.0, 0.0, "fast", 0.1, 0.3)
