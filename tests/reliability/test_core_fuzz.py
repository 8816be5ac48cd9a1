"""Hostile but well-formed inputs through the whole processing core into the navigator, on a real
drive (gnssimu_drive0708a: RTK with velocity and std, 262 s), with the shipped model.

Every record goes through ``ProcessingCore.feed`` and ``tick`` as in the daemon; inside 5 s windows
the drive's own fixes are replaced by absurd ones, encoded as UBX by the project's encoders (right
checksums, wrong values), and its IMU frames by hostile ones (right CRCs): the windows and what
each holds are :mod:`faults.core_fuzz`'s. The same drive runs clean beside it. Asserted: no
exception; the speed frames keep coming (one per IMU sample in every window); every absurd fix
refused (none taken by the navigator inside its window, each counted by reason); no frame more
than 0.5 m/s off without a flag (beyond the clean run's); the bus speed back within 0.5 m/s of the
reference within seconds of the clean fixes. The counts are printed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from odonetlab.faults.core_fuzz import GNSS_FAULTS, IMU_FAULTS, run_core_fuzz
from firmware_protocol.imu_link import TIMELINE_CONFIRM
from odonetd.timesync import TimeSyncConfig

DRIVES = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "drives"
DRIVE = DRIVES / "gnssimu_drive0708a"
SHIPPED = Path(__file__).resolve().parents[2] / "models" / "odonet.onnx"

# the counter that must hold each refused window's fixes (all of them)
REFUSED_BY = {
    "gnss: 2000 km up": "gnss.fix.absurd",
    "gnss: latitude 95 deg": "gnss.fix.absurd",
    "gnss: height -100 km": "gnss.fix.absurd",
    "gnss: 300 m/s at 1 cm/s": "gnss.fix.implausible_speed",
    "gnss: lat/lon 0/0": "gnss.fix.null_island",
    "gnss: sd 1 mm": "gnss.fix.implausible_sd",
    "gnss: sd 10 km": "gnss.fix.implausible_sd",
    "gnss: 500 m jump": "gnss.fix.implausible_jump",
    "gnss: time +100 s": "time.gnss_label_rejected",
    "gnss: time -30 s": "gnss.fix_time_backwards",
    "gnss: time +1 week": "time.gnss_label_rejected",
}
IMU_COUNTED_BY = {
    "imu: saturated (int32 limits)": ("imu.out_of_range", 240),
    "imu: stuck (all values frozen)": ("imu.stuck_axis", 1),
    "imu: all zeros": ("imu.stuck_axis", 1),
    "imu: one sample in ten 3 s back": ("imu.link.time_backwards", 20),
    "imu: firmware time +10 s": ("time.fw_time_leaps", 1),
}


@pytest.fixture(scope="module")
def reports():
    if not (DRIVE / "imu.csv").is_file():
        pytest.skip(f"the real drive {DRIVE} is not here (../shared/data)")
    if not SHIPPED.is_file():
        pytest.skip(f"the shipped model {SHIPPED} is not in this checkout")
    from odonetd.config import config_from_mapping
    from odonetd.core import load_model

    cfg = config_from_mapping({"nav": {"imu": {"sample_convention": "average"}}})
    model = load_model(cfg)
    gnss = run_core_fuzz(DRIVE, cfg, model, kinds=list(GNSS_FAULTS), gap_s=6.0, horizon_s=6.0)
    imu = run_core_fuzz(DRIVE, cfg, model, kinds=list(IMU_FAULTS), gap_s=12.0, horizon_s=12.0)
    for rep, what in ((gnss, "GNSS"), (imu, "IMU")):
        print(f"\ncore fuzz, {what} windows:\n" + "\n".join(rep.lines()), file=sys.stderr)
    return gnss, imu


def test_no_exception_and_the_frames_keep_coming(reports):
    for rep in reports:
        assert rep.exceptions == 0, rep.first_exception
        assert rep.inputs > 14000
        for w in rep.windows:
            if w.name == "imu: one sample in ten 3 s back":
                assert w.speed_frames >= 225, (w.name, w.speed_frames)  # the samples dropped make none
            elif w.name == "imu: firmware time +10 s":
                # the samples the time sync skips until the new timeline is confirmed make none
                assert w.speed_frames >= 250 - (TimeSyncConfig().reset_confirm - 1), (w.name, w.speed_frames)
            else:
                assert w.speed_frames == 250, (w.name, w.speed_frames)  # 5 s at 50 Hz


def test_every_absurd_fix_is_refused_and_counted(reports):
    gnss, _ = reports
    names = {w.name for w in gnss.windows}
    assert names == set(GNSS_FAULTS), names
    for w in gnss.windows:
        if w.name == "gnss: repeated epochs":
            assert w.counters.get("gnss.fix_duplicate", 0) >= 2 * w.fixes_offered  # each sent 3 times
            continue
        # taken: only the clean fixes at the window's edges (the counters are sampled every 0.25 s)
        assert w.fixes_taken <= 3, (w.name, w.fixes_taken)
        assert w.counters.get(REFUSED_BY[w.name], 0) >= w.fixes_offered, (w.name, w.counters)


# Windows that miss today, with the measured reason (docs/results.md): expected failures by name,
# so that a fix shows as XPASS. None since the GNSS lock-out escape is on (the two GNSS windows at
# 148-164 s fell where the filter had locked itself out of clean fixes).
RECOVERY_MISSES: dict[str, str] = {}
SILENT_WRONG_MISSES: dict[str, str] = {}


def _window(reports, name: str):
    return next(w for rep in reports for w in rep.windows if w.name == name)


def _known_miss(request, name: str, misses: dict[str, str]) -> None:
    if name in misses:
        request.applymarker(pytest.mark.xfail(reason=misses[name], strict=False))


@pytest.mark.parametrize("name", [n for n in (*GNSS_FAULTS, *IMU_FAULTS) if n != "imu: firmware time +10 s"])
def test_the_bus_speed_is_back_within_seconds_of_clean_fixes(reports, name, request):
    """Within 4 s of the first clean fix after a GNSS window, 10 s of clean samples after an IMU
    window (the firmware time leap: its own test below)."""
    _known_miss(request, name, RECOVERY_MISSES)
    w = _window(reports, name)
    assert w.recovery_s is not None and w.recovery_s <= (4.0 if name in GNSS_FAULTS else 10.0), (w.name, w.recovery_s)


@pytest.mark.parametrize("name", [*GNSS_FAULTS, *IMU_FAULTS])
def test_no_frame_claims_a_wrong_speed_without_a_flag(reports, name, request):
    """Frames valid and not degraded but more than 0.5 m/s off the reference, in each window and the
    clean input after it: no more than the clean run has there (a receiver with a wrong clock is
    flagged like one sending implausible fixes, not left to look like an outage)."""
    _known_miss(request, name, SILENT_WRONG_MISSES)
    w = _window(reports, name)
    assert w.silent_wrong <= w.clean_silent_wrong, (w.name, w.silent_wrong, w.clean_silent_wrong)


def test_hostile_imu_samples_are_counted(reports):
    _, imu = reports
    for w in imu.windows:
        counter, at_least = IMU_COUNTED_BY[w.name]
        assert w.counters.get(counter, 0) >= at_least, (w.name, w.counters)
    others = [w for w in imu.windows if w.name != "imu: firmware time +10 s"]
    assert all(w.counters.get("nav.restarts", 0) == 0 for w in others), [(w.name, w.counters) for w in others]


def test_a_firmware_time_leap_costs_a_few_samples_not_those_until_its_time(reports):
    """Five seconds of IMU frames stamped 10 s ahead: the link's decoder adopts the real timeline
    again after TIMELINE_CONFIRM frames behind the leap (before: it dropped every frame until the
    clock reached the leap's stamps, 492, and the bus speed was not back within 12 s); the time
    sync judges both jumps."""
    _, imu = reports
    w = next(w for w in imu.windows if w.name == "imu: firmware time +10 s")
    assert w.recovery_s is not None and w.recovery_s <= 10.0, (w.recovery_s, w.counters)
    assert w.counters.get("imu.link.timeline_adopted", 0) == 1, w.counters
    assert w.counters.get("imu.link.time_backwards", 0) <= TIMELINE_CONFIRM - 1, w.counters
    assert w.counters.get("nav.restarts", 0) <= 1, w.counters
