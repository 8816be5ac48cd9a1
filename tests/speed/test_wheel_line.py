"""The wheel-rotation line (odonetd.speed.wheel_line) and the navigator's speed track it rides on.

Synthetic IMU: white noise on all six channels plus a wheel line at k v(t) and its second harmonic
on each (a known k and speed; the real drives show the line on every axis), a speed track with an arbitrary offset and a drift, and a
"filter speed" that is wrong in the outage. Then the navigator's track on a simulated drive, and
the core on a real drive (skipped without ../shared/data).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from odonetd.nav.navigator import Navigator, SpeedTrack
from odonetd.speed.config import WheelLineConfig
from odonetd.speed.wheel_line import WheelLine

RATE = 50.0
K_TRUE = 0.55  # Hz per m/s
AIDED_S = 60.0  # GNSS-aided first, then the outage


def _drive(line_amp: float, seconds: float = 140.0, seed: int = 3):
    """(t, speed, imu (N, 6)): speed 3-8 m/s, noise 0.05 per channel, the line on every channel."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / RATE)
    v = 5.5 + 2.0 * np.sin(2 * np.pi * t / 37.0) + 0.5 * np.sin(2 * np.pi * t / 11.0)
    phase = 2 * np.pi * np.cumsum(K_TRUE * v) / RATE
    imu = 0.05 * rng.standard_normal((t.size, 6))
    for ch, a in ((0, 0.5), (1, 1.0), (2, 0.7), (3, 0.6), (4, 0.9), (5, 0.8)):
        imu[:, ch] += line_amp * a * (np.sin(phase + ch) + 0.7 * np.sin(2 * phase + 2 * ch))
    return t, v, imu


def _run(wl: WheelLine, t, v, imu, *, track_offset=3.0, drift_mps2=0.01, fused_error=0.5, aided_s=AIDED_S, busy_every=0):
    """Feed the samples; the track is the speed + an offset (+ a drift in the outage, from ``aided_s``);
    every ``busy_every``-th sample is a busy one (a GNSS fix's, 0: none)."""
    out = []
    for i in range(t.size):
        aided = t[i] < aided_s
        drift = 0.0 if aided else drift_mps2 * (t[i] - aided_s)
        track = SpeedTrack(1, v[i] + track_offset + drift, v[i] + (0.0 if aided else fused_error), aided)
        m = wl.push(t[i], imu[i, :3], imu[i, 3:], track, busy=busy_every > 0 and i % busy_every == 0)
        if m is not None:
            out.append((t[i], v[i], m))
    return out


def test_learns_k_with_gnss_and_measures_the_speed_along_a_drifting_track():
    t, v, imu = _drive(line_amp=0.06)
    wl = WheelLine(WheelLineConfig(enabled=True), RATE)
    out = _run(wl, t, v, imu)
    assert wl.k_known and abs(wl.k_hz_per_mps - K_TRUE) <= 0.005, wl.k_hz_per_mps
    # measurements only in the outage, one every update_every_s once a segment is in
    assert out and all(tt >= AIDED_S for tt, _, _ in out)
    assert len(out) >= 0.8 * (t[-1] - AIDED_S - 1.0) / wl.cfg.update_every_s
    err = np.array([m.speed_mps - vv for _, vv, m in out])
    # the filter speed was 0.5 m/s off: the line puts it right to a few cm/s
    assert np.median(np.abs(err)) < 0.05 and np.max(np.abs(err)) < 0.15, err


def test_no_line_no_k_and_no_measurement():
    t, v, imu = _drive(line_amp=0.0)
    wl = WheelLine(WheelLineConfig(enabled=True), RATE)
    assert not _run(wl, t, v, imu) and not wl.k_known
    # with k given, the noise alone never stands out
    wl = WheelLine(WheelLineConfig(enabled=True, k_hz_per_mps=K_TRUE), RATE)
    assert not _run(wl, t, v, imu)
    assert wl.counters.refused_contrast > 0 and wl.counters.measurements == 0


def test_a_line_on_one_channel_is_found_by_weighting_the_channels():
    """The line on gz only (the other five channels noise): averaged, the six channels bury it;
    weighted by the evidence learned with GNSS, the weights go to gz and the line measures."""
    t, v, imu = _gz_only_drive()
    averaged = WheelLine(WheelLineConfig(enabled=True, weight_channels=False), RATE)
    assert not _run(averaged, t, v, imu) and averaged.counters.refused_contrast > 0
    wl = WheelLine(WheelLineConfig(enabled=True), RATE)
    out = _run(wl, t, v, imu)
    assert abs(wl.k_hz_per_mps - K_TRUE) <= 0.005, wl.k_hz_per_mps
    assert wl.channel_weights[2] > 0.9 and abs(wl.channel_weights.sum() - 1.0) < 1e-9, wl.channel_weights
    assert len(out) >= 0.8 * (t[-1] - AIDED_S - 1.0) / wl.cfg.update_every_s
    err = np.array([m.speed_mps - vv for _, vv, m in out])
    assert np.median(np.abs(err)) < 0.05, err


def _gz_only_drive():
    t, v, imu = _drive(line_amp=0.0)
    phase = 2 * np.pi * np.cumsum(K_TRUE * v) / RATE
    imu[:, 2] += 0.06 * (np.sin(phase) + 0.7 * np.sin(2 * phase))
    return t, v, imu


def test_a_box_that_starts_without_gnss_measures_with_the_saved_k_and_weights():
    """The gz-only line again, and a start in a garage (no GNSS from the first sample): with k and
    the channel weights saved by an earlier drive the line measures from its first full segment;
    with k alone (the six channels averaged) it does not."""
    t, v, imu = _gz_only_drive()
    earlier = WheelLine(WheelLineConfig(enabled=True), RATE)
    _run(earlier, t, v, imu)
    assert earlier.weights_learned and earlier.channel_weights[2] > 0.9
    k, w = earlier.k_hz_per_mps, earlier.channel_weights
    cfg = WheelLineConfig(enabled=True)
    k_only = WheelLine(cfg, RATE, k)
    assert not k_only.weights_learned and not _run(k_only, t, v, imu, aided_s=0.0)
    assert k_only.counters.refused_contrast > 0
    restored = WheelLine(cfg, RATE, k, w)
    assert restored.weights_learned and np.allclose(restored.channel_weights, w)
    out = _run(restored, t, v, imu, aided_s=0.0)
    assert len(out) >= 0.8 * (t[-1] - cfg.segment_s - 5.0) / cfg.update_every_s, len(out)
    err = np.array([m.speed_mps - vv for _, vv, m in out])
    assert np.median(np.abs(err)) < 0.05, err
    with pytest.raises(ValueError, match="channel_weights"):
        WheelLine(cfg, RATE, k, [0.5, 0.5, 0.0])


def test_a_measurement_is_made_only_when_the_segment_before_agrees():
    """confirm_mps: a segment that passes is given only if the one before passed too and agrees; the
    first of the outage (nothing before it) and the first after a refused one are held back."""
    t, v, imu = _drive(line_amp=0.06)
    unconfirmed = WheelLine(WheelLineConfig(enabled=True, k_hz_per_mps=K_TRUE, confirm_mps=0.0), RATE)
    confirmed = WheelLine(WheelLineConfig(enabled=True, k_hz_per_mps=K_TRUE), RATE)
    a, b = [tt for tt, _, _ in _run(unconfirmed, t, v, imu)], [tt for tt, _, _ in _run(confirmed, t, v, imu)]
    every = confirmed.cfg.update_every_s
    held = [x for i, x in enumerate(a) if i == 0 or x - a[i - 1] > 1.5 * every]  # no passing segment just before
    assert held and a[0] in held and unconfirmed.counters.refused_unconfirmed == 0
    assert b == [x for x in a if x not in held] and confirmed.counters.refused_unconfirmed == len(held)


def test_the_search_spread_over_samples_decides_as_the_search_at_once(monkeypatch):
    """A column's search done in blocks over the following samples makes the same decisions as the
    whole search on one sample, and its measurements, carried to the sample that ends the search,
    are as good."""
    import odonetd.speed.wheel_line as wl_mod

    t, v, imu = _drive(line_amp=0.06)
    cfg = WheelLineConfig(enabled=True, k_hz_per_mps=K_TRUE)
    spread = WheelLine(cfg, RATE)
    out_spread = _run(spread, t, v, imu)
    n_blocks = math.ceil(spread._d_grid.size / wl_mod.SEARCH_BLOCK)
    monkeypatch.setattr(wl_mod, "SEARCH_BLOCK", 10**9)  # one block: the search on the column's own sample
    at_once = WheelLine(cfg, RATE)
    out_once = _run(at_once, t, v, imu)
    assert out_spread and dataclasses.asdict(spread.counters) == dataclasses.asdict(at_once.counters)
    assert 1 < n_blocks < cfg.hop_samples
    for (ts, vs, ms), (to, vo, mo) in zip(out_spread, out_once):
        assert 0.0 < ts - to <= cfg.hop_samples / RATE
        assert abs(ms.contrast - mo.contrast) < 1e-12
        assert abs(ms.speed_mps - vs) < 0.15 and abs(mo.speed_mps - vo) < 0.15


def test_a_busy_sample_lets_the_column_wait_and_decides_the_same():
    """A sample that already carries a GNSS fix's update (``busy``) does not also carry a step of the
    line's work: the step waits a sample. k, the channel weights, their evidence and every decision
    are those of the line that never waited; its measurements come at most a few samples later."""
    t, v, imu = _drive(line_amp=0.06)
    cfg = WheelLineConfig(enabled=True)
    plain, waiting = WheelLine(cfg, RATE), WheelLine(cfg, RATE)
    out_plain = _run(plain, t, v, imu)
    out_wait = _run(waiting, t, v, imu, busy_every=7)  # fixes at ~7 Hz (not a divisor of the hop), outage too
    assert waiting.k_hz_per_mps == plain.k_hz_per_mps and waiting.k_known
    assert np.array_equal(waiting._k_score, plain._k_score)
    assert np.array_equal(waiting.channel_weights, plain.channel_weights)
    assert out_plain and dataclasses.asdict(waiting.counters) == dataclasses.asdict(plain.counters)
    assert len(out_wait) == len(out_plain)
    assert any(tw > tp for (tw, _, _), (tp, _, _) in zip(out_wait, out_plain))  # some did wait
    for (tw, vw, mw), (tp, vp, mp) in zip(out_wait, out_plain):
        assert 0.0 <= tw - tp <= 5 / RATE
        assert mw.contrast == mp.contrast
        assert abs(mw.speed_mps - vw) < 0.15


def test_a_gap_or_a_navigator_restart_starts_the_segment_again():
    t, v, imu = _drive(line_amp=0.06)
    cfg = WheelLineConfig(enabled=True, k_hz_per_mps=K_TRUE)
    wl = WheelLine(cfg, RATE)
    out_all = _run(wl, t, v, imu)
    wl = WheelLine(cfg, RATE)
    keep = (t < 90.0) | (t > 90.5)  # half a second missing
    out_gap = _run(wl, t[keep], v[keep], imu[keep])
    assert wl.counters.restarts == 1
    # nothing from 90 s until a whole segment has been seen again
    assert not [tt for tt, _, _ in out_gap if 90.0 < tt < 90.5 + cfg.segment_s]
    assert len(out_gap) < len(out_all)


def test_the_navigator_track_leaves_the_corrections_out():
    """Simulated drive, GNSS all along: the filter's speed is corrected at every fix, the track is not.
    track - truth then changes smoothly (no steps at the fixes, a drift within the wheel line's
    drift search over 20 s), while the filter's speed steps at each correction."""
    from odonetd.sim import GnssConfig, ImuErrors, Scenario, accelerate, cruise, simulate, stop, turn
    from tests.nav.nav_simrun import config_for

    res = simulate(Scenario("track", (stop(5.0), accelerate(8.0, 2.0), cruise(20.0), turn(90, radius_m=30.0),
                                      cruise(30.0))), ImuErrors.consumer_mems(), GnssConfig(),
                   rate_hz=RATE, seed=5)  # fmt: skip
    nav = Navigator(config_for(res))
    fixes = sorted(res.gnss, key=lambda f: f.t_s)
    j = 0
    rows = []
    for k, ts in enumerate(res.t_s):
        while j < len(fixes) and fixes[j].t_s <= ts:
            nav.add_gnss(fixes[j])
            j += 1
        nav.add_imu(ts, res.imu.omega_ib_b[k], res.imu.f_ib_b[k])
        tr = nav.speed_track()
        if tr is not None:
            v_true = float((nav.solution.C_bn @ nav.C_bv[0]) @ res.truth.v_n[k])
            rows.append((ts, tr.epoch, tr.track_mps, tr.fused_mps, v_true))
    r = np.array(rows)
    assert r.shape[0] > 40 * RATE and np.all(r[:, 1] == r[0, 1])  # one filter run, one track
    seg = (r[:, 0] > r[0, 0] + 20.0) & (r[:, 0] <= r[0, 0] + 40.0)
    d_track, d_fused = r[seg, 2] - r[seg, 4], r[seg, 3] - r[seg, 4]
    step_track, step_fused = np.abs(np.diff(d_track)).max(), np.abs(np.diff(d_fused)).max()
    assert step_fused > 5.0 * step_track, (step_fused, step_track)
    slope = np.polyfit(r[seg, 0], d_track, 1)[0]
    assert abs(slope) < WheelLineConfig().drift_range_mps2, slope
    assert np.sqrt(np.mean(d_fused**2)) < 0.05  # the filter's speed is right; the track has its own offset


DRIVES = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "drives"


@pytest.mark.skipif(not (DRIVES / "wid_trial02").is_dir(), reason=f"no real drives at {DRIVES}")
def test_core_on_a_real_drive_learns_k_and_feeds_the_navigator():
    """wid_trial02 through the daemon's core (evaluation runner), wheel line on, GNSS out 60-120 s:
    k is learned from the drive's own GNSS-aided driving (the WID car: 0.55 Hz per m/s, tools/
    wheel_line_report.py), the navigator takes the line's measurements in the outage, and the bus
    speed there is better than without the line. The network's measurement is given a 100 m/s sigma
    in both runs, so that the comparison is the line's alone: with the model of 2026-12-18 the network
    by itself reads this outage well (bus RMSE 0.10 m/s, line-aided 0.16), with the one before badly
    (0.37); line only / neither: 0.167 / 0.356 m/s with either model."""
    from odonetd.data.drive import load_drive
    from odonetlab.evaluation.runner import run_drive
    from odonetlab.evaluation.schedule import drive_outages, gnss_keep_mask, sequence_outages

    drive = load_drive(DRIVES / "wid_trial02")
    outages = sequence_outages(drive_outages(drive, 60.0, 180.0, [60.0]), 1)
    keep = gnss_keep_mask(drive.gnss.t_s, outages)
    model = Path(__file__).resolve().parents[2] / "models" / "odonet.onnx"
    overrides = {"speed": {"wheel_line": {"enabled": True}, "pseudo_odo_sd_mps": 100.0}}
    # the baseline first, with the same overrides: it runs without the wheel line and leaves them as they were
    baseline = run_drive(drive, "nhc", keep_fix=keep, overrides=overrides)
    assert "speed.wheel_line.measurements" not in baseline.counters
    assert overrides == {"speed": {"wheel_line": {"enabled": True}, "pseudo_odo_sd_mps": 100.0}}
    trace = run_drive(drive, "pseudo_odo", keep_fix=keep, model_path=model, overrides=overrides)
    c = trace.counters
    assert c["speed.wheel_line.k_columns"] > 0
    assert c["speed.wheel_line.measurements"] >= 10  # at most one every 2 s in a 60 s outage
    assert c["nav.accepted.wheel_line"] >= 0.5 * c["speed.wheel_line.measurements"]
    # and the speed on the bus in the outage is better for it
    off = run_drive(drive, "pseudo_odo", keep_fix=keep, model_path=model,
                    overrides={"speed": {"wheel_line": {"enabled": False}, "pseudo_odo_sd_mps": 100.0}})  # fmt: skip
    (o,) = outages

    def bus_rmse(tr) -> float:
        m = (tr.t_bus_s >= o.start_s) & (tr.t_bus_s <= o.end_s) & np.isfinite(tr.bus_speed_mps)
        return float(np.sqrt(np.mean((tr.bus_speed_mps[m] - drive.speed_ref.at(tr.t_bus_s[m])) ** 2)))

    assert bus_rmse(trace) < 0.7 * bus_rmse(off), (bus_rmse(trace), bus_rmse(off))


def test_k_is_kept_in_the_persisted_state():
    """k learned on one drive is saved with the navigation state and is where the next start begins;
    a state file written before the field existed still loads (k 0: learn it again)."""
    from odonetd.config import Config
    from odonetd.core import ProcessingCore
    from odonetd.nav.navigator import PersistedNavState

    state = Navigator().persisted()
    d = dataclasses.replace(state, wheel_line_k_hz_per_mps=K_TRUE).to_dict()
    assert PersistedNavState.from_dict(d).wheel_line_k_hz_per_mps == K_TRUE
    old = {k: v for k, v in d.items() if k != "wheel_line_k_hz_per_mps"}
    assert PersistedNavState.from_dict(old).wheel_line_k_hz_per_mps == 0.0
    with pytest.raises(ValueError, match="wheel_line_k_hz_per_mps"):
        PersistedNavState.from_dict({**d, "wheel_line_k_hz_per_mps": -0.5})
    core = ProcessingCore(Config(), None, saved=PersistedNavState.from_dict(d))
    assert core.wheel_line.k_hz_per_mps == K_TRUE
    assert core.persisted()["wheel_line_k_hz_per_mps"] == K_TRUE
    assert core.persisted()["wheel_line_channel_weights"] == []  # k restored, the weights not learned yet


def test_the_channel_weights_are_kept_in_the_persisted_state():
    """The weights go with k into the state file and come back at the next start; a file without them
    loads with none (equal weights until learned again); bad ones are refused naming the field."""
    from odonetd.config import Config
    from odonetd.core import ProcessingCore
    from odonetd.nav.navigator import PersistedNavState

    w = (0.3, 0.0, 0.4, 0.1, 0.2, 0.0)
    state = dataclasses.replace(Navigator().persisted(), wheel_line_k_hz_per_mps=K_TRUE, wheel_line_channel_weights=w)
    d = state.to_dict()
    assert PersistedNavState.from_dict(d) == state
    old = {k: v for k, v in d.items() if k != "wheel_line_channel_weights"}
    assert PersistedNavState.from_dict(old).wheel_line_channel_weights == ()
    for bad in ([0.5, 0.5], [0.5, -0.1, 0.2, 0.2, 0.1, 0.1], [0.0] * 6, [0.1, float("nan"), 0.2, 0.2, 0.3, 0.2]):
        with pytest.raises(ValueError, match="wheel_line_channel_weights"):
            PersistedNavState.from_dict({**d, "wheel_line_channel_weights": bad})
    core = ProcessingCore(Config(), None, saved=state)
    assert core.wheel_line.weights_learned and np.allclose(core.wheel_line.channel_weights, w)
    assert core.persisted()["wheel_line_channel_weights"] == pytest.approx(list(w))
    # weights without k are not used (they belong to the k they were learned at)
    core = ProcessingCore(Config(), None, saved=dataclasses.replace(state, wheel_line_k_hz_per_mps=0.0))
    assert not core.wheel_line.weights_learned


@pytest.mark.skipif(not (DRIVES / "wid_trial02").is_dir(), reason=f"no real drives at {DRIVES}")
def test_the_line_on_a_real_drive():
    """tools/wheel_line_report.py on wid_trial02: k learned from the first half is the WID car's
    0.55 Hz per m/s, and along a track 0.6 m/s off (0.01 m/s^2 drift) the line's speed is right
    to a few cm/s (median) in the second half."""
    from odonetlab.studies.wheel_line_report import drive_report

    r = drive_report(DRIVES / "wid_trial02", 0.6, 0.01)
    assert 0.54 <= r["k_hz_per_mps"] <= 0.56, r
    assert r["measurements"] >= 10 and r["median_abs"] < 0.1, r
