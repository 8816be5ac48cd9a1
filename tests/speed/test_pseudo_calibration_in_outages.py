"""The learned pseudo-odometer's scale/offset in a GNSS outage (nav.odometer.pseudo_calibration_in_outages).

The network's errors on real drives are segment-long offsets (issue 6 diagnosis): what the
filter's scale/offset fit while GNSS is good is the last segment's error, not a calibration that
holds in the outage; on an unfamiliar car or a simulated IMU the error is a stable offset, and the
calibration is what makes the speed right. Simulated (a 30 s outage at 50 s), three networks:

- "jump": +0.8 m/s high before the outage and right inside it: applying the learned offset
  ("always") makes the outage speed ~0.8 m/s low; "never" uses the network as it is;
- "stable": +0.8 m/s high all along: "never" carries the whole error into the outage, "always"
  removes it;
- "segments": an offset of +-0.8 m/s that flips every 8 s: a fit of the past is wrong later on.

"auto" (default) must choose like the better of the two in the "stable" and "segments" cases: the
calibration of 30 s earlier predicts a stable error and fails on a segment-long one
(:mod:`odonetd.nav.odo_calibration`). These run without the outage error model
(``outage_error_tau_s = 0``); the last tests are about that model: in the outage the network's
remaining error is estimated from the INS velocity the fixes left (a Gauss-Markov state).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from odonetd.nav.config import LeverArmConfig, MountingConfig, NavConfig, OdometerConfig
from odonetd.nav.navigator import Navigator
from odonetd.nav.rotation import dcm_to_euler
from odonetd.sim import GnssConfig, ImuErrors, Scenario, accelerate, brake, cruise, simulate, stop, turn

A, L = 50.0, 30.0  # outage start and length (s)
OFFSET_BEFORE = 0.8  # m/s, the network's error before the outage (none inside)


@pytest.fixture(scope="module")
def sim():
    segs = (stop(5.0), accelerate(8.0, 2.0), cruise(20.0), turn(90, radius_m=30.0), cruise(30.0), turn(-90, radius_m=30.0),
            cruise(15.0), brake(0.0, 2.0), stop(3.0))  # fmt: skip
    return simulate(Scenario("calib", segs), ImuErrors.consumer_mems(), GnssConfig(outages=((A, A + L),)),
                    mounting=np.radians([0.0, 2.0, -3.0]), rate_hz=50.0, seed=7)  # fmt: skip


def _error(kind: str, t: float) -> float:
    if kind == "jump":
        return OFFSET_BEFORE if t < A else 0.0
    if kind == "stable":
        return OFFSET_BEFORE
    if kind == "biased":  # a network far out of its depth: 2.5 m/s low all along (an unseen car at speed)
        return -2.5
    return OFFSET_BEFORE if int(t // 8.0) % 2 == 0 else -OFFSET_BEFORE  # "segments"


def _run(res, apply_in_outages: str, kind: str = "jump", outage_error_tau_s: float = 0.0, probe=None, nav_out=None, **odometer):
    la = res.lever_arms
    cfg = NavConfig(
        lever_arms=LeverArmConfig(gnss_antenna_v_m=la.antenna_from_imu_v, wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))),
        mounting=MountingConfig(euler_deg=tuple(np.degrees(dcm_to_euler(res.C_bv))), status="coarse"),
        # the check's lag and evidence shortened to fit the 45 s of driving before this outage
        odometer=OdometerConfig(**{"pseudo_calibration_in_outages": apply_in_outages, "calibration_check_lag_s": 10.0,
                                   "calibration_check_min_s": 10.0, "outage_error_tau_s": outage_error_tau_s, **odometer}),
    )
    nav = Navigator(cfg)
    if nav_out is not None:
        nav_out.append(nav)
    t, W, F, v = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
    rng = np.random.default_rng(3)
    gi = 0
    speed_err, offsets = [], []
    for k in range(t.size):
        while gi < len(res.gnss) and res.gnss[gi].t_s <= t[k]:
            nav.add_gnss(res.gnss[gi])
            gi += 1
        nav.set_stationary(t[k], bool(v[k] < 0.01))
        if v[k] > 0.01:
            err = _error(kind, t[k])
            nav.add_speed(t[k], v[k] + err + rng.normal(0.0, 0.2), 1.0, "pseudo")
        nav.add_imu(t[k], W[k], F[k])
        s = nav.solution
        if A + 5.0 <= t[k] < A + L and s is not None and s.initialised:
            speed_err.append(s.speed_mps - v[k])
        if abs(t[k] - (A - 0.02)) < 0.011:
            offsets.append(s.odo_offset_mps + s.odo_scale * v[k])
        if probe is not None:
            probe(t[k], nav)
    return float(np.mean(speed_err)), offsets[0]


def test_learned_offset_is_applied_in_the_outage_only_when_told(sim):
    bias_old, learned = _run(sim, "always")
    bias_new, learned_new = _run(sim, "never")
    print(f"\nlearned before the outage {learned:+.2f} m/s; speed error in the outage: applied {bias_old:+.2f}, "
          f"not applied {bias_new:+.2f} m/s")  # fmt: skip
    # the calibration states learn the pre-outage error either way (they are still estimated with GNSS)
    assert learned == pytest.approx(OFFSET_BEFORE, abs=0.25) and learned_new == pytest.approx(learned, abs=1e-6)
    assert bias_old < -0.4  # the stale offset is subtracted from a network that is now right
    assert abs(bias_new) < 0.2


def test_auto_applies_a_calibration_that_predicts_and_not_one_that_does_not(sim):
    stable = {m: _run(sim, m, "stable")[0] for m in ("always", "never", "auto")}
    segments = {m: _run(sim, m, "segments")[0] for m in ("always", "never", "auto")}
    print(f"\nmean speed error in the outage: stable offset {stable}, flipping offset {segments}")
    assert abs(stable["always"]) < 0.3 < abs(stable["never"])  # the setting matters in this case
    assert stable["auto"] == pytest.approx(stable["always"], abs=1e-9)
    assert segments["auto"] == pytest.approx(segments["never"], abs=1e-9)


def test_outage_error_model_catches_the_error_the_fixes_left(sim):
    """'never' takes the network as it is in the outage; with the outage error model the filter sees,
    from the velocity GNSS left it, that the network reads high, and keeps it out of the speed."""
    white = _run(sim, "never", "stable", outage_error_tau_s=0.0)[0]
    markov = _run(sim, "never", "stable", outage_error_tau_s=5.0)[0]
    print(f"\nstable +0.8 m/s network error, mean speed error in the outage: white {white:+.2f}, Gauss-Markov {markov:+.2f}")
    assert white > 0.5  # the whole error goes into the speed without the model
    assert abs(markov) < 0.5 * white


def test_outage_error_model_starts_at_zero_not_at_the_last_stretch(sim):
    """The error learned before the outage ('jump': gone when the outage starts) is not carried in."""
    bias, _ = _run(sim, "never", "jump", outage_error_tau_s=5.0)
    print(f"\nnetwork right inside the outage, mean speed error there with the model: {bias:+.2f} m/s")
    assert abs(bias) < 0.2


def test_learned_offset_is_restored_and_persisted_across_the_outage(sim):
    """Inside the outage the offset state holds the network's current error (the solution reports it
    apart); the offset reported, persisted, and held once the fixes are back is the one learned with GNSS."""
    seen: dict[str, float] = {}

    def probe(t: float, nav: Navigator) -> None:
        s = nav.solution
        if s is None or not s.initialised:
            return
        if abs(t - (A - 0.02)) < 0.011:
            seen["before"] = s.odo_offset_mps
        if abs(t - (A + L - 1.0)) < 0.011:
            seen["inside"] = s.odo_offset_mps
            seen["inside_error"] = s.outage_speed_error_mps
            seen["inside_persisted"] = nav.persisted().odo_offset_mps
        if abs(t - (A + L + 1.5)) < 0.011:
            seen["after"] = s.odo_offset_mps

    _run(sim, "never", "stable", outage_error_tau_s=5.0, probe=probe)
    print(f"\noffset state: {seen}")
    assert seen["before"] == pytest.approx(OFFSET_BEFORE, abs=0.3)
    # (the learned offset is still updated up to hold_after_gnss_s after the last fix)
    assert seen["inside"] == pytest.approx(seen["before"], abs=0.01)
    assert seen["inside_persisted"] == seen["inside"]
    assert abs(seen["inside_error"]) > 0.05  # the state held the outage error meanwhile
    assert seen["after"] == pytest.approx(seen["before"], abs=0.1)  # back, then tracked with GNSS again


class _Ramp:
    """A stand-in network: the speed is the mean forward specific force of the window (known exactly)."""

    def predict(self, window: np.ndarray) -> float:
        return float(np.mean(window[:, 3])) - 0.5


def test_the_navigators_measurement_is_the_filtered_speed_at_its_own_instant():
    """The pseudo-odometer measurement is the post-filtered speed at the instant it refers to (a study
    filter with a delay, the paper's FIR, shifts it back by its group delay); the standstill flag is
    the filtered speed's."""
    from odonetlab.training.postfilters import make_study_postfilter
    from odonetd.speed.config import SpeedConfig
    from odonetd.speed.pseudo_odometer import PseudoOdometer

    cfg = dataclasses.replace(SpeedConfig(), network_stride=1)  # a study filter: the network on every sample
    for kind, delay_s in (("kalman_imu", 0.0), ("fir64", 0.64)):
        po = PseudoOdometer(_Ramp(), cfg, postfilter=make_study_postfilter(kind, cfg))
        outs = []
        for k in range(200):
            o = po.push(k * 0.02, np.zeros(3), np.array([np.sin(0.1 * k) + 0.6, 0.0, -9.8]))
            if o is not None:
                outs.append(o)
        assert len(outs) == 200 - (cfg.model.window - 1)  # one output per sample once the window is full
        for o in outs:
            assert o.measurement_t_s == pytest.approx(o.t_s - delay_s) and o.measurement_mps == o.speed_filtered_mps
            assert o.zero_velocity == (o.speed_filtered_mps < cfg.zero_velocity_mps)
        assert any(o.speed_raw_mps < 0.0 for o in outs) and any(o.speed_raw_mps != o.speed_filtered_mps for o in outs)


def test_a_network_far_off_before_the_outage_is_refused_in_it(sim):
    """A network 2.5 m/s low while GNSS is good (its mean error against the GNSS-aided speed): with
    outage_refuse_above_mps (the default, 1 m/s) it is not used in the outage (counted), and the
    outage speed is what NHC alone gives; taken as the outage error model says, it pulls the speed;
    with its std raised to the measured RMS (outage_error_from_recent) it pulls less."""
    navs: list = []
    used = _run(sim, "never", "biased", outage_error_tau_s=5.0, outage_error_from_recent=False, outage_refuse_above_mps=0.0)[0]
    raised = _run(sim, "never", "biased", outage_error_tau_s=5.0, outage_error_from_recent=True, outage_refuse_above_mps=0.0,
                  nav_out=navs)[0]  # fmt: skip
    refused = _run(sim, "never", "biased", outage_error_tau_s=5.0, outage_error_from_recent=True,
                   outage_refuse_above_mps=1.0, nav_out=navs)[0]  # fmt: skip
    print(f"\nnetwork 2.5 m/s low, mean speed error in the outage: used {used:+.2f}, std raised {raised:+.2f}, refused {refused:+.2f}")
    c_raised, c_refused = navs[0].health.counters, navs[1].health.counters
    assert c_raised["pseudo_odo_outage_sd_raised"] == 1 and c_raised["pseudo_odo_refused_in_outage"] == 0
    assert c_refused["pseudo_odo_refused_in_outage"] == 1
    assert used < -0.5  # the setting matters: the biased network drags the speed down
    assert abs(raised) < abs(used)
    assert abs(refused) < 0.3


def test_a_network_not_yet_checked_on_this_drive_is_not_used_in_an_outage(sim):
    """The same network 2.5 m/s low, but the outage comes before its error has been measured for
    calibration_check_min_s (here 120 s, the outage at 50 s): with outage_refuse_unverified (the
    default) it is not used in the outage (counted as unverified, not as refused for its bias), and
    the outage speed is what NHC alone gives; without the rule, nothing stops it and it drags the
    speed down."""
    navs: list = []
    unchecked = _run(sim, "never", "biased", outage_error_tau_s=5.0, calibration_check_min_s=120.0, nav_out=navs)[0]
    trusted = _run(sim, "never", "biased", outage_error_tau_s=5.0, calibration_check_min_s=120.0,
                   outage_refuse_unverified=False, nav_out=navs)[0]  # fmt: skip
    print(f"\nnetwork 2.5 m/s low, never checked: mean speed error in the outage {unchecked:+.2f} refused, {trusted:+.2f} used")
    c, c_trusted = navs[0].health.counters, navs[1].health.counters
    assert c["pseudo_odo_unverified_in_outage"] == 1 and c["pseudo_odo_refused_in_outage"] == 0
    assert c_trusted["pseudo_odo_unverified_in_outage"] == 0 and c_trusted["pseudo_odo_refused_in_outage"] == 0
    assert trusted < -0.5
    assert abs(unchecked) < 0.3
