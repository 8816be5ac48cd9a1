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

from faults.sensor_faults import describe, faults_table, run_clean, run_fault

from odonetd.config import config_from_mapping

FAULTS = {f.name: f for f in faults_table()}


@pytest.fixture(scope="module")
def cfg(standin):
    from faults.inputs import box_config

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


@pytest.mark.xfail(strict=True, reason=(
    "known defect, open in issue 8: TimeSync (odonetd/timesync.py _add_pair/on_gnss_time) takes a "
    "receiver whose second label jumps 2 s as a clock jump and restarts the filter twice; it should "
    "judge the jump against the firmware clock and ignore it unless it persists"))
def test_fixes_with_a_wrong_time_are_refused_and_do_not_move_the_time_base(outcome):
    """A receiver stamping its fixes 2 s late (valid and fully resolved) for 6 s: the fixes must
    be refused (counted) and the time base must stay on the PPS-disciplined firmware clock. Today
    three PPS paired with the wrong seconds confirm a 'clock jump': the time base moves by 2 s
    and back, the filter restarts twice, frames are stamped 2 s off."""
    o = outcome("fixes with a wrong time")
    assert o.caught > 0, describe(o)
    assert o.nav_restarts == 0 and o.time_jumps_s < 0.1, describe(o)
    assert o.pos_err_max_m < 1.0, describe(o)


def test_stuck_axis_is_detected_and_flagged(outcome):
    """A MEMS axis repeating a bit-identical value for 0.5 s has stopped (noise alone makes every
    sample differ): it must be counted (a counter named ``imu.stuck...``) and flag the output
    degraded. Today nothing notices; the filter drifts 100 m off while the frames stay valid."""
    o = outcome("stuck gyro axis")
    stuck = sum(v for k, v in o.counts.items() if k.startswith("imu.stuck"))
    assert stuck > 0, describe(o)
    assert o.flagged > 0.9, describe(o)


@pytest.mark.xfail(strict=False, reason=(
    "known weakness, open in issue 8: with the pseudo-odometer's default sigma at 1.0 m/s the gating "
    "catches the 0.5 deg/s step only partly (67 NHC rejections measured, none on the clean drive)"))
def test_gyro_bias_step_is_caught_by_the_gating(outcome):
    o = outcome("gyro bias step")
    assert o.caught > 100, describe(o)  # NHC innovations rejected (none on the clean drive)


_SILENT_XFAIL = pytest.mark.xfail(strict=True, reason=(
    "known defect, open in issue 8: once the fault hold expires the filter's speed std (0.05-0.09 m/s) "
    "is far below its real error after a stuck axis or a gyro bias step, so wrong speeds go out "
    "valid and not degraded; needs a consistency check of the filter against GNSS/NHC innovations"))


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=_SILENT_XFAIL) if n in ("stuck gyro axis", "gyro bias step") else n for n in FAULTS
])
def test_no_silent_wrong_speed(outcome, name):
    """Integrity: whatever the fault, a frame the daemon flags valid and not degraded is within
    0.5 m/s of the true speed (today the filter's reported std stays at 0.05-0.1 m/s after an IMU
    fault while it is off by up to 4.7 m/s)."""
    o = outcome(name)
    assert o.silent_frames == 0, describe(o)


