"""The evaluation's calibrated installation: the mounting a calibration drive leaves the navigator with
(:func:`odonetlab.evaluation.runner.calibrated_installation`), on a simulated drive whose mounting is known."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from odonetd.data.drive import load_drive
from odonetlab.evaluation.runner import EvaluationError, calibrated_installation, installation_for
from odonetlab.speed.dataset import drive_mounting
from odonetd.nav.rotation import dcm_to_euler, euler_to_dcm
from odonetd.sim import GnssConfig, ImuErrors, LeverArms, Scenario, accelerate, brake, cruise, simulate, stop, to_drive_folder, turn

TRUE_MOUNTING_DEG = np.array([0.0, 2.0, -3.0])


def _yaw_error_deg(C_bv: np.ndarray) -> float:
    err = np.degrees(dcm_to_euler(C_bv)[2]) - TRUE_MOUNTING_DEG[2]
    return float((err + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    segs = (stop(6.0), accelerate(10.0, 2.0), cruise(6.0), turn(90, radius_m=25.0), cruise(5.0), brake(3.0, 2.0),
            turn(-90, radius_m=15.0), accelerate(9.0, 2.0), turn(-120, radius_m=30.0), cruise(6.0), turn(100, radius_m=20.0),
            cruise(5.0), brake(0.0, 2.5), stop(4.0))  # fmt: skip
    res = simulate(
        Scenario("calibration_drive", segs, heading0_rad=0.3),
        ImuErrors.consumer_mems(),
        GnssConfig(),
        mounting=np.radians(TRUE_MOUNTING_DEG),
        lever_arms=LeverArms((1.2, 0.0, -0.8), (0.0, 0.0, 0.0)),
        t0_s=1000.0,
        seed=5,
    )
    return load_drive(to_drive_folder(res, tmp_path_factory.mktemp("drives") / "sim_calibration"))


def test_a_calibration_drive_corrects_a_wrong_heading_mounting(drive):
    offline = installation_for(drive)
    # an installer's mounting 4 deg off in heading (twice the std of the 'coarse' status it is given with)
    wrong = dataclasses.replace(
        offline, C_bv=euler_to_dcm(np.radians(TRUE_MOUNTING_DEG + [0.0, 0.0, 4.0])), mounting_status="coarse"
    )
    cal = calibrated_installation(drive, base=wrong)
    assert abs(_yaw_error_deg(wrong.C_bv)) == pytest.approx(4.0, abs=1e-6)
    assert abs(_yaw_error_deg(cal.C_bv)) < 1.0, np.degrees(dcm_to_euler(cal.C_bv))
    assert cal.mounting_status in ("coarse", "fine")
    assert cal.source["mounting_source"].startswith("calibration drive")
    assert len(cal.mounting_sd_deg) == 2 and max(cal.mounting_sd_deg) < 2.0
    assert cal.describe()["mounting_sd_deg"] == [round(v, 3) for v in cal.mounting_sd_deg]
    # the lever arms and the IMU noise are the base's
    assert np.array_equal(cal.lever_gnss_v, wrong.lever_gnss_v) and cal.arw_deg_per_sqrt_h == wrong.arw_deg_per_sqrt_h


def test_the_offline_mounting_uses_only_the_fixes_the_run_gets(drive):
    """Fixes withheld from a scored run (an outage) are not used for its offline mounting: corrupting
    them (positions 30 m off, velocities 5 m/s off) changes nothing."""
    g = drive.gnss
    t0 = g.t_s[0]
    outage = (g.t_s > t0 + 25.0) & (g.t_s < t0 + 45.0)
    keep = ~outage
    bad_gnss = dataclasses.replace(
        g,
        lat_deg=np.where(outage, g.lat_deg + 30.0 / 111_000.0, g.lat_deg),
        v_n=np.where(outage[:, None], g.v_n + 5.0, g.v_n),
    )
    corrupted = dataclasses.replace(drive, gnss=bad_gnss)
    assert np.array_equal(drive_mounting(corrupted, keep).C_bv, drive_mounting(drive, keep).C_bv)
    assert not np.array_equal(drive_mounting(corrupted).C_bv, drive_mounting(drive).C_bv)  # they would matter
    with_keep = installation_for(drive, keep)  # the evaluation's installation passes the run's fixes on
    assert np.array_equal(with_keep.C_bv, drive_mounting(drive, keep).C_bv)
    assert with_keep.source["mounting_source"].endswith("(the run's fixes)")


def test_the_calibration_uses_only_the_fixes_it_is_given(drive):
    # no fix at all: there is no mounting to estimate, said with the drive named
    with pytest.raises(EvaluationError, match="sim_calibration: the offline mounting estimate failed"):
        calibrated_installation(drive, keep_fix=np.zeros(drive.gnss.t_s.size, dtype=bool))
    # the fixes of the first 20 s only: what it learned before them, not the mounting of the whole drive
    early = calibrated_installation(drive, keep_fix=drive.gnss.t_s < drive.gnss.t_s[0] + 20.0)
    full = calibrated_installation(drive)
    assert not np.allclose(early.C_bv, full.C_bv)
    assert calibrated_installation(drive) is full  # cached per drive and fixes
    assert math.isfinite(_yaw_error_deg(full.C_bv))


def test_a_learned_box_state_starts_each_run_from_what_a_first_run_saved(drive):
    """``box_state="learned"``: each scored run starts from the state the core saved at the end of a
    first run of the same mode with the same fixes (a box that has driven the car before)."""
    from odonetlab.evaluation.experiments import outage_experiment
    from odonetlab.evaluation.runner import run_drive

    calls = []

    def run(d, mode, **kw):
        trace = run_drive(d, mode, **kw)
        calls.append((mode, kw.get("keep_fix"), kw.get("saved"), trace))
        return trace

    res = outage_experiment([drive], 15.0, 40.0, [20.0], modes=("nhc",), run=run, box_state="learned")
    assert res.doc["box_state"] == "learned" and res.doc["modes"]["nhc"]["outages"]
    (first, scored) = calls
    assert first[2] is None and scored[2] is first[3].persisted_end  # the first run's saved state, as saved
    assert np.array_equal(first[1], scored[1])  # with the same fixes
    with pytest.raises(ValueError, match="box_state"):
        outage_experiment([drive], 15.0, 40.0, [20.0], modes=("nhc",), box_state="old")
