"""A drive folder as the bytes the box's two serial ports would have carried: a recording.

Used by ``tools/drive_to_recording.py``, by ``odonetd demo`` (a simulated drive) and by the
evaluation, so recorded and simulated drives go through the real parsers of the daemon.

IMU port (firmware protocol, firmware_protocol/imu_link.py):

- the drive's IMU is resampled to 50 Hz with :func:`odonetd.speed.cleaning.resample` (the
  shared anti-alias resampler; instants in a gap of the file are not sent, as firmware would not
  send them). An IMU_SAMPLE is the mean over the 20 ms interval ending at its stamp (SPEC.md), so
  the sample stamped ``k * 20 ms`` is the resampled value at ``k * 20 ms - 10 ms`` (the
  interval's middle); the navigation filter must run with ``nav.imu.sample_convention: average``;
- each sample is an IMU_SAMPLE frame stamped with a firmware clock that started
  ``fw0_us`` before the first sample and runs ``fw_drift_ppm`` fast against GPS time;
- a PPS_SYNC frame (the edge latched in that clock) for every whole GPS second, and a
  DEVICE_INFO frame first and then once per second; one sequence counter for all frames.

GNSS port (UBX, odonetd/gnss/ubx_fix.py's encoders): NAV-PVT then NAV-HPPOSLLH for each row of
gnss.csv, time of validity ``gps0_s + t``. What a receiver always reports but a file may lack
(WID drives have neither std nor velocity) is filled in as follows, and this is the documented
convention of the converter:

- missing standard deviations: the fix type's typical accuracy, :data:`FALLBACK_SD_M`
  (RTK fixed 0.05 m, float 0.5 m, single 3 m horizontal; twice that vertical), the same values as
  the navigation filter's ``nav.gnss.fallback_sd_*`` defaults;
- missing velocity: the central difference of the positions (the receiver's Doppler velocity is
  not in the file), sAcc from the position std over the baseline; at the ends one-sided.
  Both come from the fixes that are sent only: at the edge of an outage (fixes left out by
  ``keep_fix``) the difference is one-sided, never taken with a position the box does not get.

GPS time of drive time t is ``gps0_s + t`` (``gps0_s`` = 0 for a drive already stamped in GPS
seconds). Receive times (the recorder's ``t_rx``) are a host clock that reads ``rx0_s`` at drive
time ``t_origin_s`` (the first IMU time, rounded down to a second):
IMU frames arrive ``imu_latency_s`` (+ up to ``imu_jitter_s``, seeded) after their sample time,
PPS_SYNC ``pps_latency_s`` after the edge, the UBX epoch ``gnss_latency_s`` after its time of
validity. A first note record holds ``{"kind": "drive", "drive": NAME, "gps0_s": ..., "rx0_s": ...,
"t_origin_s": ...}`` so that a replay can map GPS time back to the drive's time
(``t_drive = t_gps - gps0_s``).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable

import numpy as np

from firmware_protocol.imu_link import DeviceInfo, ImuSample, PpsSync, encode
from odonetd.gnss.fix import DRIVE_FIX_CODES, FixType, GnssFix
from odonetd.gnss.ubx_fix import encode_nav_hpposllh, encode_nav_pvt
from odonetd.nav.earth import llh_to_ned
from odonetd.recorder import FILE_MAGIC, SOURCE_IDS, encode_record
from odonetd.speed.cleaning import SAMPLE_RATE_HZ, resample

# GPS time of drive time 0: week 2350, Tuesday 00:00:00 (2025-01-28). Any whole second works.
DEFAULT_GPS0_S = 2350 * 604800.0 + 2 * 86400.0

FALLBACK_SD_M = {FixType.RTK_FIXED: 0.05, FixType.RTK_FLOAT: 0.5, FixType.SINGLE: 3.0, FixType.DGNSS: 1.0}

DEVICE = dict(
    sensor_model="DRIVE-REPLAY",
    fw_version=(1, 0, 0),
    output_rate_hz=SAMPLE_RATE_HZ,
    sensor_odr_hz=800,
    gyro_range_rad_s=34.906585,  # 2000 deg/s
    accel_range_mps2=156.9064,  # 16 g
    filter_delay_us=0,
)


@dataclass(frozen=True)
class StreamTiming:
    gps0_s: float = DEFAULT_GPS0_S
    rx0_s: float = 1000.0
    fw0_us: int = 3_000_000
    fw_drift_ppm: float = 20.0
    imu_latency_s: float = 0.002
    imu_jitter_s: float = 0.001
    pps_latency_s: float = 0.001
    gnss_latency_s: float = 0.040
    boot_id: int = 0x0D0E7001
    seed: int = 0


@dataclass(frozen=True)
class StreamRecord:
    source: str  # "imu" | "gnss" | "note"
    t_rx: float
    data: bytes


MAX_DIFFERENCE_GAP_S = 1.0  # neighbouring fixes further apart (a gap, an outage) are not differenced
VEHICLE_ACCEL_MPS2 = 2.0  # bound on the acceleration that a one-sided difference misses (half of it, times the baseline)


def _velocity_from_positions(t: np.ndarray, llh: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(NED velocity, baseline s, one-sided) per fix: the central difference of the neighbouring
    positions, one-sided where a neighbour is missing or further than :data:`MAX_DIFFERENCE_GAP_S`
    away; where both are, the difference with the nearer one (its baseline says how poor it is)."""
    n = len(t)
    ned = np.array([llh_to_ned(p, llh[0]) for p in llh])
    if n == 1:
        return np.zeros_like(ned), np.full(1, np.inf), np.ones(1, dtype=bool)
    idx = np.arange(n)
    gap = np.diff(t)
    prev_ok = np.r_[False, gap <= MAX_DIFFERENCE_GAP_S]
    next_ok = np.r_[gap <= MAX_DIFFERENCE_GAP_S, False]
    lo = np.where(prev_ok, idx - 1, idx)
    hi = np.where(next_ok, idx + 1, idx)
    alone = lo == hi  # no neighbour near: the nearer one, however far
    nearer_next = np.r_[gap, np.inf] <= np.r_[np.inf, gap]
    hi = np.where(alone & nearer_next, np.minimum(idx + 1, n - 1), hi)
    lo = np.where(alone & ~nearer_next, np.maximum(idx - 1, 0), lo)
    base = t[hi] - t[lo]
    v = (ned[hi] - ned[lo]) / base[:, None]
    return v, base, (lo == idx) | (hi == idx)


def _sd_from_positions(t: np.ndarray, llh: np.ndarray, half_window: int = 5) -> np.ndarray:
    """Per-fix NED std seen in the positions themselves: the RMS, over ``half_window`` fixes each
    side, of each fix's distance from the chord of its two neighbours (white noise sd s gives
    about 1.5 s^2; a vehicle's own motion at 5 Hz adds < 1 cm). Where a file publishes no std,
    this keeps the bursts of decimetre noise (WID) from being sent as 5 cm fixes."""
    n = len(t)
    if n < 3:
        return np.zeros((n, 3))
    p = np.array([llh_to_ned(x, llh[0]) for x in llh])
    w = (t[1:-1] - t[:-2]) / np.maximum(t[2:] - t[:-2], 1e-3)
    r2 = np.zeros((n, 3))
    r2[1:-1] = (p[1:-1] - (p[:-2] + (p[2:] - p[:-2]) * w[:, None])) ** 2 / 1.5
    r2[0], r2[-1] = r2[1], r2[-2]
    c = np.vstack([np.zeros((1, 3)), np.cumsum(r2, axis=0)])
    lo = np.clip(np.arange(n) - half_window, 0, n)
    hi = np.clip(np.arange(n) + half_window + 1, 0, n)
    return np.sqrt((c[hi] - c[lo]) / (hi - lo)[:, None])


def drive_fixes(gnss, gps0_s: float, keep_fix: np.ndarray | None = None) -> list[GnssFix]:
    """GnssFix for every row of a drive's GNSS series that ``keep_fix`` (bool per row; all if None)
    leaves in, missing values filled from those rows alone (module doc)."""
    keep = np.ones(len(gnss.t_s), dtype=bool) if keep_fix is None else np.asarray(keep_fix, dtype=bool)
    if keep.shape != np.shape(gnss.t_s):
        raise ValueError(f"drive_fixes: keep_fix has {keep.size} entries for {len(gnss.t_s)} fixes")
    t = np.asarray(gnss.t_s, dtype=float)[keep]
    llh = gnss.llh_rad[keep]
    sd = np.asarray(gnss.sd_ned_m, dtype=float)[keep]
    v = np.asarray(gnss.v_n, dtype=float)[keep]
    fix_codes = np.asarray(gnss.fix)[keep]
    if len(t) == 0:
        return []
    need_v = ~np.all(np.isfinite(v), axis=1)
    v_pos, base_s, one_sided = _velocity_from_positions(t, llh) if need_v.any() else (None, None, None)
    sd_pos = _sd_from_positions(t, llh) if not np.all(np.isfinite(sd)) else None
    out = []
    for i in range(len(t)):
        ft = DRIVE_FIX_CODES.get(int(fix_codes[i]), FixType.SINGLE)
        s = sd[i]
        if not np.all(np.isfinite(s)):
            h = FALLBACK_SD_M.get(ft, 3.0)
            s = np.maximum(np.array([h, h, 2 * h]), sd_pos[i])
        vi = v[i]
        sd_v = float("nan")
        if need_v[i]:
            vi = v_pos[i]
            base = max(float(base_s[i]), 1e-3)
            sd_v = float(math.sqrt(2.0) * max(s[0], s[1]) / base)
            if one_sided[i]:  # the velocity of half a baseline earlier or later
                sd_v += 0.5 * VEHICLE_ACCEL_MPS2 * base
        out.append(GnssFix(
            t_s=gps0_s + float(t[i]), lat_rad=float(llh[i, 0]), lon_rad=float(llh[i, 1]), h_m=float(llh[i, 2]),
            sd_ned_m=np.asarray(s, dtype=float), v_n=np.asarray(vi, dtype=float), sd_v_mps=sd_v,
            fix_type=ft, num_sv=20,
        ))
    return out


def drive_stream(
    drive,
    timing: StreamTiming | None = None,
    keep_fix: np.ndarray | None = None,
    rate_hz: float = SAMPLE_RATE_HZ,
    hpposllh: bool = True,
) -> list[StreamRecord]:
    """The records (in receive order) of ``drive`` (an :class:`odonetd.data.drive.Drive`).

    ``keep_fix`` (bool per GNSS row) leaves fixes out (mimic outages); ``hpposllh=False`` sends
    NAV-PVT alone (a receiver configured without NAV-HPPOSLLH).
    """
    tm = timing or StreamTiming()
    if drive.imu.t_s[0] > 1e8 and tm.gps0_s == DEFAULT_GPS0_S:
        tm = replace(tm, gps0_s=0.0)  # the drive is stamped in GPS seconds already (gnssimu)
    rng = random.Random(tm.seed)
    t_origin = math.floor(float(drive.imu.t_s[0]))
    # IMU_SAMPLE carries the mean over the interval ending at its stamp (SPEC.md): the value at
    # the middle of that interval, i.e. the resampled signal half a sample earlier.
    half = 0.5 / rate_hz
    t_imu, x = resample(drive.imu.t_s + half, np.column_stack([drive.imu.omega_ib_b, drive.imu.f_ib_b]), rate_hz)
    ok = np.all(np.isfinite(x), axis=1)
    t_imu, x = t_imu[ok], x[ok]
    if len(t_imu) < 2:
        raise ValueError(f"drive {drive.name}: fewer than 2 IMU samples after resampling")
    t_first = float(t_imu[0])
    k = 1.0 + tm.fw_drift_ppm * 1e-6

    def fw_us(t: float) -> int:
        return int(round(tm.fw0_us + (t - t_first) * k * 1e6))

    def rx(t: float) -> float:
        return tm.rx0_s + (t - t_origin)

    events: list[tuple[float, int, str, object]] = []  # (t_rx, order, source, message or bytes)
    order = 0
    for i in range(len(t_imu)):
        t = float(t_imu[i])
        msg = ImuSample(t_fw_us=fw_us(t), omega_ib_b=tuple(float(v) for v in x[i, :3]),
                        f_ib_b=tuple(float(v) for v in x[i, 3:]))
        events.append((rx(t) + tm.imu_latency_s + rng.random() * tm.imu_jitter_s, order, "imu", msg))
        order += 1
    # PPS edges on whole GPS seconds inside the IMU span, and DEVICE_INFO once per second
    s0 = math.ceil(tm.gps0_s + t_first)
    s1 = math.floor(tm.gps0_s + float(t_imu[-1]))
    events.append((rx(t_first) + tm.imu_latency_s * 0.5, -1, "imu", "devinfo"))
    for n, s in enumerate(range(s0, s1 + 1), start=1):
        t = s - tm.gps0_s
        events.append((rx(t) + tm.pps_latency_s, order, "imu", PpsSync(t_pps_us=fw_us(t), pps_count=n)))
        order += 1
        events.append((rx(t) + tm.pps_latency_s + 1e-4, order, "imu", "devinfo"))
        order += 1
    for fix in drive_fixes(drive.gnss, tm.gps0_s, keep_fix):
        t = fix.t_s - tm.gps0_s
        if t < t_first - 1.0 or t > float(t_imu[-1]) + 1.0:
            continue
        data = encode_nav_pvt(fix) + (encode_nav_hpposllh(fix) if hpposllh else b"")
        events.append((rx(t) + tm.gnss_latency_s, order, "gnss", data))
        order += 1
    events.sort(key=lambda e: (e[0], e[1]))

    out = [StreamRecord("note", events[0][0] - 1e-3 if events else tm.rx0_s, _note(drive, tm, t_origin))]
    seq = 0
    for t_rx, _, source, msg in events:
        if source == "imu":
            if msg == "devinfo":
                msg = DeviceInfo(boot_id=tm.boot_id, serial_number=f"{drive.name[:16]}", seq=0, **DEVICE)
            msg = _with_seq(msg, seq)
            seq += 1
            out.append(StreamRecord("imu", t_rx, encode(msg)))
        else:
            out.append(StreamRecord("gnss", t_rx, msg))  # type: ignore[arg-type]
    return out


def _with_seq(msg, seq: int):
    return replace(msg, seq=seq)


def _note(drive, tm: StreamTiming, t_origin: float) -> bytes:
    import json

    return json.dumps({"kind": "drive", "drive": drive.name, "gps0_s": tm.gps0_s, "rx0_s": tm.rx0_s,
                       "t_origin_s": t_origin}, sort_keys=True).encode()


def write_recording(records: Iterable[StreamRecord], path: str | Path) -> Path:
    """Write records as one recording file (the recorder's format) at ``path`` (.orec)."""
    path = Path(path)
    with open(path, "wb") as fh:
        fh.write(FILE_MAGIC)
        for r in records:
            for i in range(0, max(len(r.data), 1), 0xFFFF):
                fh.write(encode_record(SOURCE_IDS[r.source], r.data[i : i + 0xFFFF], r.t_rx))
    return path


__all__ = ["StreamTiming", "StreamRecord", "drive_stream", "drive_fixes", "write_recording", "DEFAULT_GPS0_S",
           "FALLBACK_SD_M"]
