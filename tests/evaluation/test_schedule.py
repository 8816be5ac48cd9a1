"""The outage schedule of issue 6: offset + k * period from the first fix, ending before the drive."""

from __future__ import annotations

import numpy as np
import pytest

from odonetd.data.drive import load_drive
from odonetlab.evaluation.schedule import (
    Outage,
    drive_first_fix_s,
    drive_outages,
    gnss_keep_mask,
    outage_schedule,
    sequence_outages,
)
from odonetd.sim import GnssConfig, ImuErrors, Scenario, accelerate, brake, cruise, simulate, stop, to_drive_folder, turn


def test_paper_schedule_starts_at_offset_plus_k_period_and_ends_before_the_drive():
    out = outage_schedule(10.0, 500.0, 60.0, 180.0, [60, 120, 180])
    starts = {s: [o.start_s for o in sequence_outages(out, s)] for s in (1, 2, 3)}
    assert starts == {1: [70.0, 250.0, 430.0], 2: [130.0, 310.0], 3: [190.0, 370.0]}
    for o in out:
        assert o.end_s - o.start_s == 60.0
        assert o.end_s <= 500.0
    assert [o.index for o in sequence_outages(out, 1)] == [0, 1, 2]


def test_outage_ending_exactly_at_the_end_is_kept_one_past_is_not():
    assert len(outage_schedule(0.0, 120.0, 60.0, 180.0, [60])) == 1
    assert outage_schedule(0.0, 119.999, 60.0, 180.0, [60]) == []
    # a drive shorter than the first outage gets none (the WID drives with the paper's schedule)
    assert outage_schedule(0.0, 90.0, 60.0, 180.0, [60, 120, 180]) == []


@pytest.mark.parametrize(
    "outage_s, period_s, offsets",
    [(0.0, 180.0, [60]), (-5.0, 180.0, [60]), (60.0, 30.0, [60]), (60.0, 180.0, []), (60.0, 180.0, [-1.0]),
     (float("nan"), 180.0, [60])],
)  # fmt: skip
def test_bad_schedule_arguments_are_refused(outage_s, period_s, offsets):
    with pytest.raises(ValueError):
        outage_schedule(0.0, 1000.0, outage_s, period_s, offsets)


def test_keep_mask_removes_fixes_inside_start_inclusive_end_exclusive():
    t = np.arange(0.0, 20.0, 0.5)
    keep = gnss_keep_mask(t, [Outage(1, 0, 5.0, 10.0), Outage(1, 1, 15.0, 17.0)])
    removed = t[~keep]
    assert removed.min() == 5.0 and 9.5 in removed and 10.0 not in removed
    assert set(removed[removed >= 15.0]) == {15.0, 15.5, 16.0, 16.5}
    assert keep.sum() == t.size - 10 - 4


def test_schedule_of_a_simulated_drive_starts_at_its_first_fix(tmp_path):
    sc = Scenario("short", (stop(5.0), accelerate(8.0, 2.0), cruise(20.0), turn(90, radius_m=20.0), cruise(10.0),
                            brake(0.0, 2.0), stop(5.0)))  # fmt: skip
    # IMU on t0 = 1000 s; no fix in the first 2.25 s
    res = simulate(sc, ImuErrors(), GnssConfig(outages=((0.0, 2.25),)), t0_s=1000.0)
    drive = load_drive(to_drive_folder(res, tmp_path / "sim"))
    first = drive_first_fix_s(drive)
    assert first == drive.gnss.t_s[0]
    assert 1002.25 <= first < 1002.5 and drive.imu.t_s[0] == pytest.approx(1000.0)
    end = drive.t_span_s[1]
    out = drive_outages(drive, 10.0, 20.0, [5.0, 12.0])
    assert out, "a 60 s drive holds outages of 10 s every 20 s"
    for o in out:
        off = 5.0 if o.sequence == 1 else 12.0
        assert o.start_s == pytest.approx(first + off + o.index * 20.0)
        assert o.end_s <= end
    # the next outage of each sequence would have run past the end
    for seq, off in ((1, 5.0), (2, 12.0)):
        k = len(sequence_outages(out, seq))
        assert first + off + k * 20.0 + 10.0 > end
