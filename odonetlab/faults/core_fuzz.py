"""Hostile inputs through the whole processing core into the navigator, on a real drive.

A real drive (``../shared/data/drives``) is turned into the bytes of the box's two ports
(:func:`odonetd.io.drive_stream.drive_stream`); inside fault windows its records are replaced by
well-formed but absurd ones, re-encoded with the project's own encoders, so the CRCs and
checksums are right and only the values are wrong:

- GNSS (UBX NAV-PVT + NAV-HPPOSLLH): a position off the Earth (2000 km up, latitude 95 deg),
  height -100 km, 300 m/s at 1 cm/s sAcc, lat/lon 0/0, sd 1 mm and sd 10 km, a 500 m jump with a
  normal sd, epochs stamped 100 s ahead, 30 s behind and a week ahead, every epoch sent three
  times and old epochs sent again;
- IMU (IMU_SAMPLE frames, sequence numbers kept): every value at the link's int32 limits
  (saturated), every value frozen bit-exact (stuck), all zeros (a dead sensor), the firmware time
  10 s ahead for the window (a leap and back), one sample in ten stamped 3 s back.

Everything goes through :meth:`odonetd.core.ProcessingCore.feed` and ``tick`` exactly as the
daemon and ``odonetd replay`` do (with ``on_error`` unset: an exception is caught here, counted
and the run goes on). The same drive runs clean for reference. :func:`run_core_fuzz` returns
what happened per fault window: the fixes offered and how many the navigator took, the speed
frames, and how long after the window the bus speed is back near the reference speed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_protocol import can_frames as cf
from firmware_protocol.imu_link import ImuSample, decode_frame, encode
from odonetd.core import ProcessingCore
from odonetd.gnss.fix import GnssFix
from odonetd.gnss.ubx_fix import encode_nav_hpposllh, encode_nav_pvt
from odonetd.health import Health
from odonetd.io.can_output import OutFrame
from odonetd.io.drive_stream import StreamRecord, drive_fixes, drive_stream
from odonetd.nav.earth import ned_to_llh

I32 = 2**31 - 1
GYRO_MAX = I32 * 1e-6  # rad/s: the link's int32 at 1e-6 rad/s
ACCEL_MAX = I32 * 1e-5  # m/s^2: int32 at 1e-5 m/s^2


def _shift_north(fix: GnssFix, metres: float) -> GnssFix:
    llh = ned_to_llh(np.array([metres, 0.0, 0.0]), fix.llh)
    return dataclasses.replace(fix, lat_rad=float(llh[0]), lon_rad=float(llh[1]))


# GNSS faults: name -> fix -> fix (re-encoded); "repeat" is handled by the stream transform
GNSS_FAULTS = {
    "gnss: 2000 km up": lambda f: dataclasses.replace(f, h_m=2.0e6),
    "gnss: latitude 95 deg": lambda f: dataclasses.replace(f, lat_rad=math.radians(95.0)),
    "gnss: height -100 km": lambda f: dataclasses.replace(f, h_m=-1.0e5),
    "gnss: 300 m/s at 1 cm/s": lambda f: dataclasses.replace(f, v_n=np.array([300.0, 0.0, 0.0]), sd_v_mps=0.01),
    "gnss: lat/lon 0/0": lambda f: dataclasses.replace(f, lat_rad=0.0, lon_rad=0.0),
    "gnss: sd 1 mm": lambda f: dataclasses.replace(f, sd_ned_m=np.array([0.001, 0.001, 0.001])),
    "gnss: sd 10 km": lambda f: dataclasses.replace(f, sd_ned_m=np.array([1e4, 1e4, 1e4])),
    "gnss: 500 m jump": lambda f: _shift_north(f, 500.0),
    "gnss: time +100 s": lambda f: dataclasses.replace(f, t_s=f.t_s + 100.0),
    "gnss: time -30 s": lambda f: dataclasses.replace(f, t_s=f.t_s - 30.0),
    "gnss: time +1 week": lambda f: dataclasses.replace(f, t_s=f.t_s + 604800.0),
    "gnss: repeated epochs": None,
}


def _imu_saturated(k: int, m: ImuSample) -> ImuSample:
    s = 1 if k % 2 == 0 else -1
    return dataclasses.replace(m, omega_ib_b=(s * GYRO_MAX, -s * GYRO_MAX, s * GYRO_MAX),
                               f_ib_b=(s * ACCEL_MAX, s * ACCEL_MAX, -s * ACCEL_MAX))


IMU_FAULTS = {
    "imu: saturated (int32 limits)": _imu_saturated,
    "imu: stuck (all values frozen)": None,  # handled with state below
    "imu: all zeros": lambda k, m: dataclasses.replace(m, omega_ib_b=(0.0, 0.0, 0.0), f_ib_b=(0.0, 0.0, 0.0)),
    "imu: one sample in ten 3 s back": lambda k, m: (dataclasses.replace(m, t_fw_us=m.t_fw_us - 3_000_000)
                                                     if k % 10 == 5 else m),
    # last in a run: after it the link's decoder drops the samples until their time passes the leap's
    "imu: firmware time +10 s": lambda k, m: dataclasses.replace(m, t_fw_us=m.t_fw_us + 10_000_000),
}


@dataclass
class Window:
    name: str
    t0: float  # drive time
    t1: float
    fixes_offered: int = 0
    fixes_taken: int = 0  # navigator's accepted GNSS updates inside the window (+0.5 s)
    imu_samples: int = 0
    speed_frames: int = 0
    silent_wrong: int = 0  # frames of the window and its recovery valid, not degraded, > tol off the reference
    clean_silent_wrong: int = 0  # the same frames of the clean run
    recovery_s: float | None = None  # after t1: bus speed within tol of the reference for hold_s
    clean_recovery_s: float | None = None  # the same for the clean run
    counters: dict = field(default_factory=dict)  # counter deltas over the window and its recovery


@dataclass
class FuzzReport:
    drive: str
    inputs: int = 0  # records fed
    exceptions: int = 0
    first_exception: str = ""
    speed_frames: int = 0
    windows: list[Window] = field(default_factory=list)
    clean_speed_frames: int = 0
    refused: dict = field(default_factory=dict)  # counters of refused inputs at the end
    t_start: float = 0.0  # drive time of the first IMU sample (the windows are printed from it)

    def lines(self) -> list[str]:
        out = [f"{self.drive}: inputs {self.inputs}, speed frames {self.speed_frames} (clean run "
               f"{self.clean_speed_frames}), exceptions {self.exceptions}"]
        for w in self.windows:
            rec = "-" if w.recovery_s is None else f"{w.recovery_s:.1f} s"
            crec = "-" if w.clean_recovery_s is None else f"{w.clean_recovery_s:.1f} s"
            taken = f", fixes offered {w.fixes_offered} taken {w.fixes_taken}" if w.fixes_offered else ""
            c = ", ".join(f"{k} {v}" for k, v in sorted(w.counters.items()))
            out.append(f"  {w.name} [{w.t0 - self.t_start:.0f}-{w.t1 - self.t_start:.0f} s]: speed frames {w.speed_frames}{taken}; "
                       f"valid+not degraded but off {w.silent_wrong} (clean run {w.clean_silent_wrong}); "
                       f"bus speed back within tolerance {rec} after (clean run {crec}); {c}")
        out.append("  refused at the end: " + ", ".join(f"{k} {v}" for k, v in sorted(self.refused.items()) if v))
        return out


REFUSAL_COUNTERS = (
    "gnss.fix.absurd", "gnss.fix.implausible", "gnss.fix.implausible_speed", "gnss.fix.implausible_height",
    "gnss.fix.implausible_sd", "gnss.fix.implausible_jump", "gnss.fix.null_island", "gnss.fix_duplicate",
    "gnss.fix_time_backwards", "gnss.fix_time_mismatch", "time.gnss_label_rejected", "nav.gated.gnss",
    "nav.gnss_sd_too_large", "nav.gated.gnss_velocity", "nav.gnss_velocity_sd_too_large", "imu.saturated", "imu.stuck_axis", "imu.gaps", "imu.time_not_increasing",
    "time.fw_time_backwards", "time.fw_time_leaps", "time.fw_resets", "nav.restarts", "imu.link.time_backwards",
    "imu.link.timeline_adopted", "imu.link.duplicate", "imu.out_of_range", "imu.non_finite", "core.exceptions",
)


def _mutate(records: list[StreamRecord], drive, windows: list[tuple[str, float, float]], rx_of_t) -> list[StreamRecord]:
    """The records with each window's fault applied (drive time of a record: its fix's or its
    receive time's)."""
    gps0 = None
    fixes = {}
    out: list[StreamRecord] = []
    stuck: dict[str, ImuSample] = {}
    k_imu = 0
    import json

    note = json.loads(records[0].data)
    gps0 = note["gps0_s"]
    for f in drive_fixes(drive.gnss, gps0):
        fixes[round((f.t_s % 604800) * 1000)] = f

    def window_of(t: float):
        for name, t0, t1 in windows:
            if t0 <= t < t1:
                return name
        return None

    sent_earlier: list[bytes] = []
    for r in records:
        if r.source == "gnss":
            itow = int.from_bytes(r.data[6:10], "little") if r.data[:4] == b"\xb5\x62\x01\x07" else None
            fix = fixes.get(itow) if itow is not None else None
            name = window_of(fix.t_s - gps0) if fix is not None else None
            if fix is not None and name is not None and name.startswith("gnss"):
                fn = GNSS_FAULTS[name]
                if fn is None:  # repeated epochs: this one three times, and one of 3 s ago
                    data = r.data * 3 + (sent_earlier[-15] if len(sent_earlier) >= 15 else b"")
                else:
                    bad = fn(fix)
                    data = encode_nav_pvt(bad) + encode_nav_hpposllh(bad)
                r = StreamRecord("gnss", r.t_rx, data)
            sent_earlier.append(r.data)
        elif r.source == "imu":
            msg = decode_frame(r.data)
            if isinstance(msg, ImuSample):
                name = window_of(rx_of_t(r.t_rx))
                if name is not None and name.startswith("imu"):
                    fn = IMU_FAULTS[name]
                    if fn is None:
                        held = stuck.setdefault(name, msg)
                        new = dataclasses.replace(msg, omega_ib_b=held.omega_ib_b, f_ib_b=held.f_ib_b)
                    else:
                        new = fn(k_imu, msg)
                    r = StreamRecord("imu", r.t_rx, encode(new))
                k_imu += 1
        out.append(r)
    return out


def _run(cfg, model, records, gps0: float):
    """-> (speed frames [(drive time, SpeedFrame)], counter snapshots [(drive time, counters)],
    inputs, exceptions, first traceback)."""
    quiet = logging.getLogger("odonetd.fuzz")
    quiet.propagate = False  # the state changes of thousands of absurd inputs are counted, not logged
    quiet.addHandler(logging.NullHandler())
    core = ProcessingCore(cfg, model, health=Health(quiet))
    speeds = []
    snaps = []
    n_in = n_exc = 0
    first = ""
    next_snap = -math.inf
    for r in records:
        if r.source == "note":
            continue
        n_in += 1
        try:
            outs = core.feed(r.source, r.data, r.t_rx) + core.tick(r.t_rx)
        except Exception:  # counted and the run goes on: the daemon survives them too
            n_exc += 1
            if not first:
                first = traceback.format_exc()
            continue
        for o in outs:
            if isinstance(o, OutFrame) and o.name == "speed":
                speeds.append((o.t_s - gps0, cf.decode_speed(o.data)))
        if speeds and speeds[-1][0] >= next_snap:
            core._sync_health()
            snaps.append((speeds[-1][0], dict(core.health.counters)))
            next_snap = speeds[-1][0] + 0.25
    core._sync_health()
    snaps.append((math.inf, dict(core.health.counters)))
    return speeds, snaps, n_in, n_exc, first, core


def _at(snaps, t: float) -> dict:
    best = snaps[0][1]
    for ts, c in snaps:
        if ts > t:
            break
        best = c
    return best


def _recovery(speeds, ref_t, ref_v, t_end: float, tol: float, hold_s: float, horizon_s: float) -> float | None:
    start = None
    for t, s in speeds:
        if t < t_end:
            continue
        if t > t_end + horizon_s + hold_s:
            break
        v = np.interp(t, ref_t, ref_v)
        ok = s.valid and s.speed_mps is not None and abs(s.speed_mps - v) <= tol
        if ok:
            start = t if start is None else start
            if t - start >= hold_s:
                return max(start - t_end, 0.0)
        else:
            start = None
    return None


def run_core_fuzz(drive_dir: Path, cfg, model, *, first_s: float = 60.0, fault_s: float = 5.0, gap_s: float = 6.0,
                  kinds: list[str] | None = None, tol_mps: float = 0.5, hold_s: float = 2.0,
                  horizon_s: float = 6.0) -> FuzzReport:
    """The drive with a window of each fault kind (``fault_s`` long, ``gap_s`` of clean input after
    each, from ``first_s`` after the drive's start), and the same drive clean. A window's recovery
    is the time after it until the bus speed is within ``tol_mps`` of the reference speed for
    ``hold_s`` (None: not within ``horizon_s``)."""
    from odonetd.data.drive import load_drive

    drive = load_drive(drive_dir)
    records = drive_stream(drive)
    import json

    note = json.loads(records[0].data)
    gps0, rx0, t_origin = note["gps0_s"], note["rx0_s"], note["t_origin_s"]
    # receive time -> drive time (the IMU frames arrive a few ms after their sample time)
    rx_of_t = lambda t_rx: t_rx - rx0 + t_origin  # noqa: E731
    kinds = list(kinds if kinds is not None else [*GNSS_FAULTS, *IMU_FAULTS])
    t_drive_end = float(drive.imu.t_s[-1])
    t_start = float(drive.imu.t_s[0])  # windows are placed from the drive's start
    wins, t = [], t_start + first_s
    for name in kinds:
        if t + fault_s + gap_s > t_drive_end:
            break
        wins.append((name, t, t + fault_s))
        t += fault_s + gap_s
    fuzzed = _mutate(records, drive, wins, rx_of_t)
    speeds, snaps, n_in, n_exc, first, core = _run(cfg, model, fuzzed, gps0)
    c_speeds, c_snaps, *_ = _run(cfg, model, records, gps0)
    ref_t, ref_v = drive.speed_ref.t_s, drive.speed_ref.speed_mps
    rep = FuzzReport(drive=drive.name, inputs=n_in, exceptions=n_exc, first_exception=first,
                     speed_frames=len(speeds), clean_speed_frames=len(c_speeds), t_start=t_start)
    for name, t0, t1 in wins:
        w = Window(name, t0, t1)
        c0, c1 = _at(snaps, t0), _at(snaps, t1 + 0.5)
        w.fixes_offered = (sum(1 for f in drive_fixes(drive.gnss, gps0) if t0 <= f.t_s - gps0 < t1)
                           if name.startswith("gnss") else 0)
        w.fixes_taken = c1.get("nav.accepted.gnss", 0) - c0.get("nav.accepted.gnss", 0)
        w.speed_frames = sum(1 for ts, _ in speeds if t0 <= ts < t1)
        w.silent_wrong = sum(1 for ts, f in speeds if t0 <= ts < t1 + gap_s and f.valid and not f.degraded
                             and f.speed_mps is not None and abs(f.speed_mps - np.interp(ts, ref_t, ref_v)) > tol_mps)
        w.clean_silent_wrong = sum(1 for ts, f in c_speeds if t0 <= ts < t1 + gap_s and f.valid and not f.degraded
                                   and f.speed_mps is not None and abs(f.speed_mps - np.interp(ts, ref_t, ref_v)) > tol_mps)
        w.recovery_s = _recovery(speeds, ref_t, ref_v, t1, tol_mps, hold_s, horizon_s)
        w.clean_recovery_s = _recovery(c_speeds, ref_t, ref_v, t1, tol_mps, hold_s, horizon_s)
        c_end = _at(snaps, t1 + gap_s)
        w.counters = {k: c_end.get(k, 0) - c0.get(k, 0) for k in REFUSAL_COUNTERS if c_end.get(k, 0) - c0.get(k, 0)}
        rep.windows.append(w)
    end = snaps[-1][1]
    rep.refused = {k: end.get(k, 0) for k in REFUSAL_COUNTERS}
    return rep


__all__ = ["FuzzReport", "GNSS_FAULTS", "IMU_FAULTS", "Window", "run_core_fuzz"]
