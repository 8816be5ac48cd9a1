"""Sensor faults through the processing core: a stuck axis, a saturated axis, a gyro bias step, a
GNSS fix jumping 50 m, RTK fixed -> float -> single, fixes with a wrong time.

The input bytes come from the simulator (the same drive, seed and noise with and without the
fault; :mod:`faults.sensor_faults`) and go through the real parsers, time sync, filter and CAN
encoder, synchronously (no serial ports). For each fault: the gating and health checks catch it
(named counters rise against the clean drive), the output is flagged, the position does not
follow a bad fix, and no speed frame flagged valid and not degraded carries a wrong speed
(more than 0.5 m/s off the truth; the clean drive's largest error is 0.19 m/s).
"""

from __future__ import annotations

import pytest

from odonetlab.faults.sensor_faults import describe, faults_table, run_clean, run_fault

from odonetd.config import config_from_mapping

FAULTS = {f.name: f for f in faults_table()}


@pytest.fixture(scope="module")
def cfg(standin):
    from odonetlab.faults.inputs import box_config

    return config_from_mapping(box_config(*standin))


@pytest.fixture(scope="module")
def clean(cfg, tmp_path_factory):
    return run_clean(cfg, tmp_path_factory.mktemp("clean"))


@pytest.fixture(scope="module")
def outcome(cfg, clean, tmp_path_factory):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run_fault(cfg, FAULTS[name], tmp_path_factory.mktemp("fault"), clean)
            print("\n" + describe(cache[name]))
        return cache[name]

    return get


def test_the_clean_drive_is_clean(clean):
    run = clean.full
    sp = run.speeds
    good = [s for t, s in sp if t > 14]
    assert len(good) > 2000 and all(s.valid and not s.degraded for s in good)
    # a consistent filter gates ~5 % of GNSS components: a short run of them may drop the
    # gnss_aided flag for a moment, never for more than 2 % of the drive
    assert sum(not s.gnss_aided for s in good) <= 0.02 * len(good)
    assert run.core.input_errors() == 0 and run.core.nav_restarts == 0
    counts = clean.counts_at[max(clean.counts_at)]
    assert counts.get("nav.gnss_resets", 0) == 0 and counts.get("nav.gated.nhc", 0) == 0
    assert counts.get("nav.integrity_alarms", 0) == 0  # no false alarm of the consistency monitor


def test_saturated_axis_is_counted_and_flagged(outcome):
    o = outcome("saturated gyro axis")
    assert o.caught > 50  # the samples the firmware flagged
    assert o.flagged > 0.9, describe(o)


def test_gnss_jump_of_50_m_is_gated_and_not_followed(outcome):
    o = outcome("GNSS jump 50 m")
    assert o.caught > 20, describe(o)
    assert o.pos_err_max_m < 1.0, describe(o)  # the filter did not follow the 50 m
    assert o.recovered_s is not None and o.recovered_s < 2.0, describe(o)


def test_gnss_jump_is_flagged_on_the_bus(outcome):
    """A fix rejected as a 50 m glitch is not a fix used: the speed frames must not go on
    claiming GNSS aiding (today the east and down components are still accepted, which keeps
    ``gnss_aided`` set, and nothing on the bus shows the glitch)."""
    o = outcome("GNSS jump 50 m")
    assert o.flagged > 0.8, describe(o)


def test_rtk_fixed_float_single_is_reported_and_single_refused(outcome):
    from odonetd.gnss.fix import FixType

    o = outcome("RTK fixed -> float -> single")
    assert o.caught >= 25, describe(o)  # the single fixes (sd 1.5 m > nav.gnss.max_sd_m) refused
    st = o.run.statuses
    types = [s.gnss_fix_type for t, s in st if 33 <= t < 37] + [s.gnss_fix_type for t, s in st if 39 <= t < 43]
    assert types[:3] == [FixType.RTK_FLOAT] * 3 and types[-3:] == [FixType.SINGLE] * 3
    single = [s for t, s in o.run.speeds if 39.5 <= t < 44.0]
    assert single and not any(s.gnss_aided for s in single)  # flagged: no longer GNSS-aided
    assert o.pos_err_max_m < 1.0 and o.silent_frames == 0, describe(o)
    assert o.recovered_s is not None and o.recovered_s < 2.0, describe(o)


def test_fixes_with_a_wrong_time_are_refused_and_do_not_move_the_time_base(outcome):
    """A receiver stamping its fixes 2 s late (valid and fully resolved) for 6 s: the fixes must
    be refused (counted) and the time base must stay on the PPS-disciplined firmware clock
    (:class:`odonetd.timesync.TimeSync` judges each label against it; before that rule, three PPS
    paired with the wrong seconds confirmed a 'clock jump': the time base moved by 2 s and back,
    the filter restarted twice, max position error 24 m)."""
    o = outcome("fixes with a wrong time")
    assert o.caught > 0, describe(o)
    assert o.nav_restarts == 0 and o.time_jumps_s < 0.1, describe(o)
    assert o.pos_err_max_m < 1.0, describe(o)


def test_stuck_axis_is_detected_and_flagged(outcome):
    """A MEMS axis repeating a bit-identical value for 0.5 s has stopped (noise alone makes every
    sample differ): it must be counted (a counter named ``imu.stuck...``) and flag the output
    degraded (before the detector, nothing noticed; the filter drifted 100 m off while the frames
    stayed valid)."""
    o = outcome("stuck gyro axis")
    stuck = sum(v for k, v in o.counts.items() if k.startswith("imu.stuck"))
    assert stuck > 0, describe(o)
    assert o.flagged > 0.9, describe(o)
    # once the stuck axis has turned the heading, the consistency monitor sees it too: it keeps
    # the output flagged after the fault hold until GNSS confirms the filter again, and resets the
    # filter to GNSS early (integrity.reset_after_s), so that it comes back within the 5 s left of
    # the run (measured 2.4 s; position error 13 m, 119 m without the monitor)
    assert o.counts.get("nav.integrity_alarms", 0) > 0, o.counts
    assert o.recovered_s is not None, describe(o)
    assert o.pos_err_max_m < 30.0, describe(o)


def test_gyro_bias_step_is_caught_by_the_consistency_monitor_and_recovered(outcome):
    """The NHC gate alone sees a 0.5 deg/s gyro bias step only partly (67 rejections measured
    before the monitor; none on the clean drive): the consistency monitor (odonetd.nav.integrity)
    finds the NHC innovations persistently outside their covariance, flags the output and
    inflates the covariance, after which the filter takes GNSS again and estimates the new bias
    (without it the position ran 9 m off and the speed 1.9 m/s, flagged valid)."""
    o = outcome("gyro bias step")
    assert o.caught > 0, describe(o)  # alarms (none on the clean drive: test_the_clean_drive_is_clean)
    assert o.counts.get("nav.integrity_inflations", 0) > 0, o.counts
    assert o.pos_err_max_m < 1.0, describe(o)


@pytest.mark.parametrize("name", list(FAULTS))
def test_no_silent_wrong_speed(outcome, name):
    """Integrity: whatever the fault, a frame the daemon flags valid and not degraded is within
    0.5 m/s of the true speed. After a stuck axis or a gyro bias step the filter's reported std
    stays at 0.05-0.1 m/s while it is off by up to 4.7 m/s: the consistency monitor
    (odonetd.nav.integrity) must flag those frames from the NHC innovations."""
    o = outcome(name)
    assert o.silent_frames == 0, describe(o)


