"""The filter consistency (integrity) monitor: odonetd.nav.integrity on its own, and in the
Navigator against the simulator (odonetd.sim) with a gyro bias step the gating does not catch.

Measured on this machine (``-s`` prints it): a 1 deg/s step of the gyro axis nearest the vertical
at 30 s of a 95 s drive with turns leaves the filter without the monitor 2.2 m/s off in speed
with a speed std of ~0.02 m/s (125 of the 10 Hz samples silently wrong); with the monitor the
alarm is raised, the covariance inflated once, the speed error stays below 0.4 m/s and the alarm
clears once GNSS confirms the filter.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from odonetd.nav.config import IntegrityConfig, NavConfig
from odonetd.nav.integrity import IntegrityMonitor, WindowMean
from odonetd.nav.navigator import Navigator
from odonetd.sim import GnssConfig, ImuErrors, ImuFault, Scenario, accelerate, brake, cruise, simulate, stop, turn

from nav_simrun import MOUNT, config_for

# ------------------------------------------------------------------------- the monitor alone


def _feed(mon: IntegrityMonitor, t0: float, t1: float, nis, fixes_whole: bool | None = None, rate_hz: float = 10.0):
    """NHC updates at ``rate_hz`` with NIS ``nis(t)`` (lateral, vertical) and a fix at 5 Hz;
    returns the events."""
    evs = []
    n = int(round((t1 - t0) * rate_hz))
    for i in range(n):
        t = t0 + i / rate_hz
        mon.add_nhc(t, nis(t))
        evs.append((t, mon.evaluate(t)))
        if fixes_whole is not None and i % 2 == 0:
            mon.add_gnss(t, fixes_whole)
            evs.append((t, mon.evaluate(t)))
    return evs


def test_window_mean_is_the_mean_over_the_window():
    w = WindowMean(1.0, 2)
    for i in range(30):
        w.add(0.1 * i, (float(i), 1.0))
    # the samples of (1.9, 2.9]: i = 20..29
    assert len(w) == 10
    assert w.means() == pytest.approx([24.5, 1.0])
    w.trim(10.0)
    assert len(w) == 0 and all(math.isnan(m) for m in w.means())


def test_a_consistent_filter_raises_no_alarm():
    """Chi-square 1 dof NIS (a consistent filter), an hour at 10 Hz: never an alarm."""
    rng = np.random.default_rng(1)
    mon = IntegrityMonitor(IntegrityConfig())
    evs = _feed(mon, 0.0, 3600.0, lambda t: rng.standard_normal(2) ** 2, fixes_whole=True)
    assert all(e.level == "ok" and not e.inflate for _, e in evs)
    assert max(e.ratio for _, e in evs if not math.isnan(e.ratio)) < 0.2


def test_persistent_inconsistency_alarms_inflates_and_clears_only_with_gnss():
    cfg = IntegrityConfig()  # lateral bound 50, vertical 200, clear after 3 s with 5 whole fixes
    mon = IntegrityMonitor(cfg)
    evs = _feed(mon, 0.0, 10.0, lambda t: (1.0, 1.0), fixes_whole=True)
    assert all(e.level == "ok" for _, e in evs)
    # lateral NIS 100 (twice its bound) for 12 s: the window mean passes 50 about 1 s in
    evs = _feed(mon, 10.0, 22.0, lambda t: (100.0, 1.0), fixes_whole=False)
    onset = [t for t, e in evs if e.onset]
    assert len(onset) == 1 and 10.5 < onset[0] < 11.5
    assert all(e.level == "inconsistent" for t, e in evs if t > onset[0])
    inflate = [t for t, e in evs if e.inflate]
    assert inflate[0] == onset[0] and np.allclose(np.diff(inflate), cfg.recover_every_s, atol=0.11)
    # consistent NHC again but no GNSS: stays latched (nothing confirms the filter)
    evs = _feed(mon, 22.0, 40.0, lambda t: (1.0, 1.0), fixes_whole=None)
    assert all(e.level == "inconsistent" and not e.inflate for _, e in evs)
    # fixes taken whole again (5 Hz): cleared with the clear_fixes-th one
    evs = _feed(mon, 40.0, 50.0, lambda t: (1.0, 1.0), fixes_whole=True)
    cleared = [t for t, e in evs if e.level == "ok"]
    assert cleared and cleared[0] == pytest.approx(40.0 + 0.2 * (cfg.clear_fixes - 1))
    # a second episode with GNSS taken whole throughout: latched until the NHC window means have
    # been within their bounds for clear_s (the window mean falls below 50 about 1 s after the NIS)
    evs = _feed(mon, 50.0, 55.0, lambda t: (100.0, 1.0), fixes_whole=True)
    assert evs[-1][1].level == "inconsistent"
    evs = _feed(mon, 55.0, 65.0, lambda t: (1.0, 1.0), fixes_whole=True)
    cleared = [t for t, e in evs if e.level == "ok"]
    assert cleared and 55.0 + cfg.clear_s + 0.5 <= cleared[0] <= 55.0 + cfg.clear_s + 1.5


def test_vertical_has_its_own_bound_and_gross_means_failed():
    mon = IntegrityMonitor(IntegrityConfig())
    # vertical NHC NIS 100: within its bound (suspension, grade: the least reliable component)
    evs = _feed(mon, 0.0, 10.0, lambda t: (1.0, 100.0), fixes_whole=True)
    assert all(e.level == "ok" for _, e in evs)
    evs = _feed(mon, 10.0, 20.0, lambda t: (1.0, 400.0), fixes_whole=True)
    assert evs[-1][1].level == "inconsistent"
    # a lateral mean above 20 x its bound (a stuck gyro through a turn reaches 10^4): failed
    evs = _feed(mon, 20.0, 25.0, lambda t: (5e4, 1.0), fixes_whole=False)
    assert evs[-1][1].level == "failed"
    # no longer gross (but still inconsistent): back to inconsistent after clear_s
    evs = _feed(mon, 25.0, 30.0, lambda t: (80.0, 1.0), fixes_whole=False)
    assert evs[-1][1].level == "inconsistent"


def test_infinite_nis_does_not_poison_the_window():
    mon = IntegrityMonitor(IntegrityConfig())
    _feed(mon, 0.0, 1.0, lambda t: (math.inf, math.nan))
    _feed(mon, 1.0, 20.0, lambda t: (1.0, 1.0), fixes_whole=True)
    assert mon.level == "ok" and mon.ratio < 0.1


# --------------------------------------------------------------------- in the navigator (sim)

DRIVE = Scenario(
    "integrity",
    (stop(6.0), accelerate(12.0, 1.5), turn(60, radius_m=60.0), cruise(20.0), turn(90, radius_m=25.0),
     cruise(6.0), turn(-90, radius_m=40.0), cruise(15.0), brake(0.0, 2.5), stop(2.0)),
    heading0_rad=0.3,
)
STEP = ImuFault("bias_step", "gyro", 2, 30.0, value=math.radians(1.0))  # body z: near the vertical


def _run(res, cfg: NavConfig):
    """(times, speed errors, speed stds, integrity levels) at 10 Hz, and the navigator."""
    nav = Navigator(cfg)
    t, W, A, spd = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b, res.truth.speed_mps
    fixes, gi, rows = res.gnss, 0, []
    for k in range(t.size):
        while gi < len(fixes) and fixes[gi].t_s <= t[k] + 1e-9:
            nav.add_gnss(fixes[gi])
            gi += 1
        nav.set_stationary(t[k], bool(spd[k] < 0.01))
        nav.add_imu(t[k], W[k], A[k])
        s = nav.solution
        if s is not None and s.initialised and k % 5 == 0:
            rows.append((t[k], s.speed_mps - spd[k], s.speed_sd_mps, s.integrity))
    tt, e, sd, lv = zip(*rows)
    return np.array(tt), np.abs(np.array(e)), np.array(sd), np.array(lv), nav


def _silent(e, sd, lv):
    """Samples a consumer would take at face value (std below 0.5 m/s, integrity ok) 0.5 m/s off."""
    return (e > 0.5) & (sd < 0.5) & (lv == "ok")


@pytest.fixture(scope="module")
def stepped():
    return simulate(DRIVE, ImuErrors.consumer_mems(faults=(STEP,)), GnssConfig(), mounting=MOUNT, rate_hz=50.0,
                    seed=3, convention="instant")


def test_no_alarm_on_the_clean_drive():
    res = simulate(DRIVE, ImuErrors.consumer_mems(), GnssConfig(), mounting=MOUNT, rate_hz=50.0, seed=3,
                   convention="instant")
    t, e, sd, lv, nav = _run(res, config_for(res))
    assert (lv == "ok").all() and nav.health.counters["integrity_alarms"] == 0
    assert e.max() < 0.2


def test_gyro_bias_step_without_the_monitor_is_silently_wrong(stepped):
    """The control: without the monitor the same drive gives wrong speeds with a small std
    (so the next test can fail)."""
    cfg = dataclasses.replace(config_for(stepped), integrity=IntegrityConfig(enabled=False))
    t, e, sd, lv, nav = _run(stepped, cfg)
    print(f"\nno monitor: max speed error {e.max():.2f} m/s, silently wrong samples {_silent(e, sd, lv).sum()}")
    assert _silent(e, sd, lv).sum() > 20


def test_gyro_bias_step_is_flagged_and_recovered_by_the_monitor(stepped):
    t, e, sd, lv, nav = _run(stepped, config_for(stepped))
    c = nav.health.counters
    bad = t[lv != "ok"]
    print(f"\nmonitor: max speed error {e.max():.2f} m/s, silently wrong {_silent(e, sd, lv).sum()}, flagged "
          f"{bad.min() if bad.size else '-'}..{bad.max() if bad.size else '-'} s, alarms {c['integrity_alarms']}, "
          f"inflations {c['integrity_inflations']}")
    assert c["integrity_alarms"] >= 1 and c["integrity_inflations"] >= 1
    assert _silent(e, sd, lv).sum() == 0
    assert bad.size and bad.min() >= STEP.t_start_s  # nothing flagged before the fault
    # recovered: the new bias estimated, the alarm cleared, the speed right again by the end
    assert (lv[t > t[-1] - 10.0] == "ok").all()
    assert e[t > t[-1] - 10.0].max() < 0.2
    # the step is in the gyro bias estimate (planted bias without faults + the step)
    true_bz = stepped.gyro_bias_b[-1, 2] + STEP.value
    print(f"gyro z bias at the end: estimated {math.degrees(nav.state.b_g[2]):.3f}, "
          f"true {math.degrees(true_bz):.3f} deg/s")
    assert abs(nav.state.b_g[2] - true_bz) < math.radians(0.1)
