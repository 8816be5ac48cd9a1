"""The sensor-fault scenarios, run through the processing core synchronously.

Each :class:`SensorFault` makes the input bytes of the fault drive (:func:`faults.inputs.fault_scenario`,
same seed and noise as the clean drive, so only the fault differs), with the fault from the
simulator's physics or the firmware/receiver's wire, and names the health counters that must
catch it. :func:`run_fault` feeds them through :class:`odonetd.core.ProcessingCore` (what the
daemon runs, without the serial ports) and judges the speed frames against the truth:

- ``caught``: the named counters rose against the clean drive;
- ``flagged``: share of the speed frames in the fault window (from ``detect_s`` after its start)
  that are not "valid, not degraded and GNSS-aided";
- ``pos_err_max_m``: the filter's largest horizontal position error during the window + 10 s;
- ``silent_max_err_mps``: the largest speed error of a frame flagged valid and not degraded
  (what a consumer would use without reservation) from the fault start to the end; the clean
  drive's is 0.19 m/s;
- ``recovered_s``: after the fault ends, until the frames are valid, not degraded and
  GNSS-aided for 1 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from odonetlab.faults import inputs as fi
from odonetlab.faults.core_run import CoreRun, fork_core, recovery_time, run_core

RANGE_RAD_S = 0.35  # gyro range of the saturation scenario (the sharp turn reaches 0.48 rad/s)
UNTIL_S = 64.0  # the runs stop here (the drive ends at 73 s with a stop)
SPLIT_S = 30.0  # every fault starts later: the runs continue a copy of the clean run's core from here


@dataclass(frozen=True)
class SensorFault:
    name: str
    what: str
    t0: float
    t1: float
    counters: tuple[str, ...]
    sim: dict = field(default_factory=dict)  # simulate_drive keyword arguments
    wire: Callable | None = None  # (records, drive) -> records
    detect_s: float = 1.5  # the flag may lag the fault start by this much
    until_s: float = UNTIL_S


def _full(s) -> bool:
    return bool(s.valid and not s.degraded and s.speed_mps is not None and s.gnss_aided)


def faults_table():
    from odonetd.gnss.fix import FixType
    from odonetd.sim import GnssConfig, ImuFault

    return (
        SensorFault("stuck gyro axis", "gyro z holds its last value (bit-exact) for 14 s, through a 90 deg turn",
                    44.0, 58.0, ("imu.stuck_axis",), wire=lambda r, d: fi.stuck_axis(r, "gyro", 2, 44.0, 58.0)),
        SensorFault("saturated gyro axis", f"gyro z range +-{RANGE_RAD_S} rad/s, the turn needs 0.48 rad/s",
                    51.0, 55.0, ("imu.saturated",), sim={"imu_errors": fi.consumer_imu(gyro_range_rad_s=RANGE_RAD_S)},
                    wire=lambda r, d: fi.flag_saturation(r, RANGE_RAD_S)[0], detect_s=0.3),
        SensorFault("gyro bias step", "gyro z bias +0.5 deg/s from 32 s on", 32.0, 64.0, ("nav.integrity_alarms",),
                    sim={"imu_errors": fi.consumer_imu(faults=(ImuFault("bias_step", "gyro", 2, 32.0,
                                                                        value=float(np.radians(0.5))),))},
                    detect_s=10.0, until_s=56.0),
        SensorFault("GNSS jump 50 m", "fixes 50 m north of the truth for 6 s", 32.0, 38.0, ("gnss.fix.implausible_jump", "nav.gated.gnss"),
                    sim={"gnss_cfg": GnssConfig(jumps=((32.0, 38.0, (50.0, 0.0, 0.0)),))}, until_s=46.0),
        SensorFault("RTK fixed -> float -> single", "float for 6 s (sd 0.25 m), then single for 6 s (sd 1.5 m)",
                    32.0, 44.0, ("nav.gnss_sd_too_large",),
                    sim={"gnss_cfg": GnssConfig(fix_segments=((32.0, 38.0, FixType.RTK_FLOAT),
                                                              (38.0, 44.0, FixType.SINGLE)))}, until_s=50.0),
        SensorFault("fixes with a wrong time", "fixes stamped 2 s late for 6 s (valid, fully resolved)", 32.0, 38.0,
                    ("gnss.fix_time_mismatch", "time.gnss_time_jumps"),
                    wire=lambda r, d: fi.wrong_fix_time(r, d, 32.0, 38.0, 2.0), until_s=46.0),
    )


@dataclass
class FaultOutcome:
    fault: SensorFault
    run: CoreRun
    counts: dict[str, int]
    caught: int
    flagged: float
    frames: int
    pos_err_max_m: float
    silent_max_err_mps: float
    silent_frames: int  # frames flagged valid and not degraded with a speed error > 0.5 m/s
    recovered_s: float | None
    nav_restarts: int
    time_jumps_s: float  # the largest step of the speed frames' timestamps beyond the frame period


def make_records(fault: SensorFault | None, folder: Path):
    drive, res = fi.simulate_drive(Path(folder) / "reliability", **(fault.sim if fault else {}))
    recs = fi.records_of(drive)
    if fault is not None and fault.wire is not None:
        recs = fault.wire(recs, drive)
    return drive, res, recs


@dataclass
class CleanRun:
    """The clean drive: its run to :data:`SPLIT_S` (the prefix every fault continues from), and
    its counters at each fault's end time (the baseline of ``caught``)."""

    prefix: CoreRun
    records: list
    res: object
    counts_at: dict[float, dict[str, int]]
    full: CoreRun


def run_clean(cfg, folder: Path) -> CleanRun:
    drive, res, recs = make_records(None, folder)
    prefix = run_core(cfg, recs, until_s=SPLIT_S)
    core = fork_core(prefix.core)
    counts_at: dict[float, dict[str, int]] = {}
    ends = sorted({f.until_s for f in faults_table()})
    t_from = SPLIT_S
    full = CoreRun(core)
    for end in ends:
        part = run_core(cfg, recs, core=core, from_s=t_from, until_s=end)
        full.frames += part.frames
        full.nav_t += part.nav_t
        full.nav_llh += part.nav_llh
        full.nav_valid += part.nav_valid
        counts_at[end] = dict(core.snapshot()["counters"])
        t_from = end
    full.frames = prefix.frames + full.frames
    return CleanRun(prefix, recs, res, counts_at, full)


def run_fault(cfg, fault: SensorFault, folder: Path, clean: CleanRun) -> FaultOutcome:
    drive, res, recs = make_records(fault, folder)
    head = [(r.source, r.t_rx, r.data) for r in recs if r.t_rx - fi.RX0_S <= SPLIT_S]
    same = [(r.source, r.t_rx, r.data) for r in clean.records if r.t_rx - fi.RX0_S <= SPLIT_S]
    if head != same:
        raise AssertionError(f"{fault.name}: the input before {SPLIT_S} s differs from the clean drive's")
    run = run_core(cfg, recs, core=fork_core(clean.prefix.core), from_s=SPLIT_S, until_s=fault.until_s)
    counts = dict(run.core.snapshot()["counters"])
    base = clean.counts_at[fault.until_s]
    caught = sum(max(counts.get(k, 0) - base.get(k, 0), 0) for k in fault.counters)
    sp = run.speeds
    win = [s for t, s in sp if fault.t0 + fault.detect_s <= t < fault.t1]
    flagged = float(np.mean([not _full(s) for s in win])) if win else float("nan")
    tt, e = run.position_error_m(res)
    sel = (tt >= fault.t0) & (tt < fault.t1 + 10.0)
    pos = float(e[sel].max()) if sel.any() else float("nan")
    use = [(t, s) for t, s in sp if t >= fault.t0 and s.valid and not s.degraded and s.speed_mps is not None]
    if use:
        tu = np.array([t for t, _ in use])
        err = np.abs(np.array([s.speed_mps for _, s in use]) - np.interp(tu, res.t_s, res.truth.speed_mps))
        silent_max, silent_n = float(err.max()), int((err > 0.5).sum())
    else:
        silent_max, silent_n = 0.0, 0
    rec = None
    if fault.t1 < fault.until_s - 2.0:
        rec = recovery_time(sp, fault.t1, hold_s=1.0, horizon_s=fault.until_s - fault.t1 - 1.0, ok=_full)
    ts = np.array([t for t, _ in sp])
    steps = np.abs(np.diff(ts)) if len(ts) > 1 else np.zeros(0)
    jump = float(max(steps.max() - 0.02, 0.0)) if len(steps) else 0.0
    return FaultOutcome(fault, run, counts, caught, flagged, len(win), pos, silent_max, silent_n, rec,
                        run.core.nav_restarts, jump)


def describe(o: FaultOutcome) -> str:
    return (f"{o.fault.name}: caught {o.caught} ({'+'.join(o.fault.counters)}), flagged {100 * o.flagged:.0f} % of "
            f"{o.frames} frames, position error <= {o.pos_err_max_m:.2f} m, valid+not degraded frames with speed "
            f"error > 0.5 m/s: {o.silent_frames} (max {o.silent_max_err_mps:.2f} m/s), recovered in "
            f"{'-' if o.recovered_s is None else f'{o.recovered_s:.1f} s'}, nav restarts {o.nav_restarts}, "
            f"time base steps {o.time_jumps_s:.2f} s")


__all__ = ["CleanRun", "FaultOutcome", "SensorFault", "describe", "faults_table", "make_records", "run_clean", "run_fault"]
