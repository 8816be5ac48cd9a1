"""Replay a recorded drive through the :class:`Navigator` (pure: takes a loaded Drive, returns arrays).

Used by the real-drive tests and ``tools/nav_real_drives.py``: all-GNSS runs, runs with GNSS
outages (the paper's protocol: 60 s removed every 180 s), and runs with the reference speed fed
as a wheel odometer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from odonetd.data.drive import Drive
from odonetd.gnss.fix import DRIVE_FIX_CODES, FixType, GnssFix
from odonetd.nav import earth
from odonetd.nav.config import NavConfig
from odonetd.nav.navigator import Navigator

Array = np.ndarray


def drive_fixes(drive: Drive) -> list[GnssFix]:
    """The drive's gnss.csv rows as GnssFix (fix codes 1/2/5 -> RTK fixed/float/single)."""
    g = drive.gnss
    llh = g.llh_rad
    out = []
    for k in range(g.t_s.size):
        out.append(
            GnssFix(
                t_s=float(g.t_s[k]),
                lat_rad=float(llh[k, 0]),
                lon_rad=float(llh[k, 1]),
                h_m=float(llh[k, 2]),
                sd_ned_m=np.array(g.sd_ned_m[k], dtype=float),
                v_n=np.array(g.v_n[k], dtype=float),
                fix_type=DRIVE_FIX_CODES.get(int(g.fix[k]), FixType.NONE),
            )
        )
    return out


@dataclass(frozen=True)
class ReplayResult:
    t_s: Array  # (N,) IMU times with a solution (after alignment)
    llh: Array  # (N, 3) IMU position
    antenna_llh: Array  # (N, 3) antenna position (IMU + C_bn C_bv^T lever)
    v_n: Array  # (N, 3)
    speed_mps: Array  # (N,) forward speed of the wheel point
    speed_sd_mps: Array
    mode: list[str]
    t_aided_s: float  # first time in gnss_aided mode (nan if never)
    outages: tuple[tuple[float, float], ...]
    navigator: Navigator = field(repr=False)


def outage_windows(t_start: float, t_end: float, first_s: float, period_s: float = 180.0, length_s: float = 60.0):
    """Outage windows ``[a, a + length)`` starting ``first_s`` after ``t_start``, every ``period_s``,
    kept only when they end before ``t_end``."""
    out = []
    a = t_start + first_s
    while a + length_s <= t_end:
        out.append((a, a + length_s))
        a += period_s
    return tuple(out)


def replay_drive(
    drive: Drive,
    cfg: NavConfig,
    C_bv: Array | None = None,
    mounting_status: str = "coarse",
    mounting_sd_rad: tuple[float, float] | None = None,
    outages: tuple[tuple[float, float], ...] = (),
    speed_source: str | None = None,
    speed_t_s: Array | None = None,
    speed_mps: Array | None = None,
    speed_sigma_mps: float | None = None,
    stationary: Array | None = None,
    record_every: int = 1,
    imu_t_s: Array | None = None,
    imu_omega: Array | None = None,
    imu_f: Array | None = None,
) -> ReplayResult:
    """Feed ``drive`` (or the given IMU arrays, e.g. resampled) through a new Navigator in time order.

    ``outages``: GNSS fixes inside these windows are withheld. ``speed_source`` "wheel" or
    "pseudo" feeds ``speed_mps`` at ``speed_t_s`` (default: the drive's speed_ref).
    ``stationary``: bool per IMU sample for ZUPT/ZARU (from a zero-velocity detector).
    """
    nav = Navigator(cfg)
    if C_bv is not None:
        nav.set_mounting(C_bv, mounting_status, mounting_sd_rad)
    t = drive.imu.t_s if imu_t_s is None else np.asarray(imu_t_s)
    W = drive.imu.omega_ib_b if imu_omega is None else np.asarray(imu_omega)
    A = drive.imu.f_ib_b if imu_f is None else np.asarray(imu_f)
    fixes = [f for f in drive_fixes(drive) if not any(a <= f.t_s < b for a, b in outages)]
    if speed_source is not None:
        st = drive.speed_ref.t_s if speed_t_s is None else np.asarray(speed_t_s)
        sv = drive.speed_ref.speed_mps if speed_mps is None else np.asarray(speed_mps)
    else:
        st = np.zeros(0)
        sv = np.zeros(0)
    lever = np.asarray(cfg.lever_arms.gnss_antenna_v_m, dtype=float)
    gi = si = 0
    last_stat = None
    rec_t, rec_llh, rec_ant, rec_v, rec_s, rec_ssd, rec_mode = [], [], [], [], [], [], []
    t_aided = math.nan
    for k in range(t.size):
        tk = t[k]
        while gi < len(fixes) and fixes[gi].t_s <= tk:
            nav.add_gnss(fixes[gi])
            gi += 1
        while si < st.size and st[si] <= tk:
            if np.isfinite(sv[si]):
                nav.add_speed(float(st[si]), float(sv[si]), speed_sigma_mps, speed_source)
            si += 1
        if stationary is not None and bool(stationary[k]) != last_stat:
            last_stat = bool(stationary[k])
            nav.set_stationary(float(tk), last_stat)
        nav.add_imu(tk, W[k], A[k])
        if k % record_every:
            continue
        sol = nav.solution
        if sol is None or not sol.initialised:
            continue
        if math.isnan(t_aided) and sol.mode.value == "gnss_aided":
            t_aided = float(tk)
        rec_t.append(sol.t_s)
        rec_llh.append(sol.llh)
        l_n = sol.C_bn @ (nav.C_bv.T @ lever)
        rec_ant.append(sol.llh + _dllh(sol.llh, l_n))
        rec_v.append(sol.v_n)
        rec_s.append(sol.speed_mps)
        rec_ssd.append(sol.speed_sd_mps)
        rec_mode.append(sol.mode.value)
    return ReplayResult(
        t_s=np.array(rec_t),
        llh=np.array(rec_llh).reshape(-1, 3),
        antenna_llh=np.array(rec_ant).reshape(-1, 3),
        v_n=np.array(rec_v).reshape(-1, 3),
        speed_mps=np.array(rec_s),
        speed_sd_mps=np.array(rec_ssd),
        mode=rec_mode,
        t_aided_s=t_aided,
        outages=tuple(outages),
        navigator=nav,
    )


def _dllh(llh: Array, d_ned: Array) -> Array:
    rm, rn = earth.radii(float(llh[0]))
    return np.array((d_ned[0] / (rm + llh[2]), d_ned[1] / ((rn + llh[2]) * math.cos(llh[0])), -d_ned[2]))


def horizontal_errors(result: ReplayResult, drive: Drive, t_lo: float = -np.inf, t_hi: float = np.inf) -> tuple[Array, Array]:
    """(fix times, horizontal error m) of the replayed antenna position against the drive's fixes
    in ``[t_lo, t_hi)`` (solution linearly interpolated to each fix time)."""
    g = drive.gnss
    sel = (g.t_s >= max(t_lo, result.t_s[0] if result.t_s.size else np.inf)) & (g.t_s < t_hi)
    if result.t_s.size:
        sel &= g.t_s <= result.t_s[-1]
    tf = g.t_s[sel]
    if tf.size == 0:
        return tf, np.zeros(0)
    ref = g.llh_rad[sel]
    est = np.column_stack([np.interp(tf, result.t_s, result.antenna_llh[:, i]) for i in range(3)])
    llh0 = ref[0]
    rm, rn = earth.radii(float(llh0[0]))
    dn = (est[:, 0] - ref[:, 0]) * (rm + llh0[2])
    de = (est[:, 1] - ref[:, 1]) * (rn + llh0[2]) * math.cos(llh0[0])
    return tf, np.hypot(dn, de)


# --- per-drive configuration -------------------------------------------------------------------


@dataclass(frozen=True)
class DriveSetup:
    cfg: NavConfig
    C_bv: Array
    mounting_sd_rad: tuple[float, float]
    stationary: Array  # bool per IMU sample (the IMU-only zero-velocity detector)
    arw_deg_per_sqrt_h: float  # measured in-vehicle noise (stationary 1 s means), 0 if no standstill
    vrw_mps_per_sqrt_h: float
    note: str


def measured_imu_noise(drive: Drive, stationary: Array) -> tuple[float, float]:
    """White-noise-equivalent ARW (deg/sqrt(h)) and VRW (m/s/sqrt(h)) of the IMU in the running car:
    the scatter of 1 s means over the longest standstill (engine vibration included), worst axis."""
    t = drive.imu.t_s
    idx = np.flatnonzero(stationary)
    if idx.size < 2:
        return 0.0, 0.0
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    r = max(runs, key=len)
    dt = float(np.median(np.diff(t)))
    n1 = int(round(1.0 / dt))
    m = r.size // n1
    if m < 5:
        return 0.0, 0.0
    w = drive.imu.omega_ib_b[r[: m * n1]].reshape(m, n1, 3).mean(axis=1).std(axis=0)
    f = drive.imu.f_ib_b[r[: m * n1]].reshape(m, n1, 3).mean(axis=1).std(axis=0)
    return float(np.degrees(w.max()) * 60.0), float(f.max() * 60.0)


def drive_setup(drive: Drive, base: NavConfig | None = None) -> DriveSetup:
    """The configuration used for a recorded drive, all derived from the drive itself:

    - mounting: the offline estimate of :func:`odonetlab.nav.mounting.estimate_mounting` (GNSS
      velocity, or velocity from positions), status coarse, its pitch/yaw sigmas (at least 0.5 deg);
      the wheel point from its estimated IMU-to-rear-axle distance;
    - IMU noise: the larger of the defaults and the measured in-vehicle noise (:func:`measured_imu_noise`);
    - lever arm to the antenna from meta.yaml where the publisher gives one (gnssimu: 5 cm left).
    """
    import dataclasses

    from odonetlab.nav import mounting

    base = base or NavConfig()
    t, W, A = drive.imu.t_s, drive.imu.omega_ib_b, drive.imu.f_ib_b
    vg, _ = mounting.gnss_velocity(drive.gnss.t_s, drive.gnss.llh_rad, drive.gnss.v_n)
    est = mounting.estimate_mounting(t, W, A, drive.gnss.t_s, vg, llh_gnss=drive.gnss.llh_rad)
    stat = mounting.stationary_mask(t, W, A)
    arw, vrw = measured_imu_noise(drive, stat)
    imu = dataclasses.replace(
        base.imu,
        arw_deg_per_sqrt_h=max(base.imu.arw_deg_per_sqrt_h, arw),
        vrw_mps_per_sqrt_h=max(base.imu.vrw_mps_per_sqrt_h, vrw),
    )
    antenna = _antenna_lever_from_meta(drive.meta)
    lever = dataclasses.replace(base.lever_arms, gnss_antenna_v_m=antenna, wheel_point_v_m=(-float(est.lever_x_m), 0.0, 0.0))
    cfg = dataclasses.replace(base, imu=imu, lever_arms=lever)
    sd = (max(float(est.sigma_rad[1]), math.radians(0.5)), max(float(est.sigma_rad[2]), math.radians(0.5)))
    note = f"mount {np.degrees(est.euler_bv).round(2).tolist()} deg (sd {np.degrees(est.sigma_rad).round(2).tolist()}), lever_x {est.lever_x_m:.2f} m, ARW {imu.arw_deg_per_sqrt_h:.2f}, VRW {imu.vrw_mps_per_sqrt_h:.2f}"
    return DriveSetup(cfg, est.C_bv, sd, stat, arw, vrw, note)


def _antenna_lever_from_meta(meta: dict) -> tuple[float, float, float]:
    """IMU-to-antenna lever arm (vehicle frame) when meta.yaml gives both from a common origin as
    "IMU [f, r, d] m, GNSS antenna [f, r, d] m"; zero otherwise."""
    import re

    text = str(meta.get("imu", ""))
    num = r"\[\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*\]"
    m_imu = re.search(r"IMU\s*" + num, text)
    m_ant = re.search(r"antenna\s*" + num, text)
    if not (m_imu and m_ant):
        return (0.0, 0.0, 0.0)
    a = np.array([float(x) for x in m_ant.groups()]) - np.array([float(x) for x in m_imu.groups()])
    return (float(a[0]), float(a[1]), float(a[2]))


def consistent_fixes(drive: Drive, max_accel_mps2: float = 5.0) -> Array:
    """Mask of fixes whose position agrees with both neighbours: the accelerations implied by the
    three-point differences at the fix and at its neighbours stay below ``max_accel_mps2``
    (an RTK jump shows as tens of m/s^2)."""
    g = drive.gnss
    llh = g.llh_rad
    rm, rn = earth.radii(float(llh[0, 0]))
    p = np.column_stack(
        [(llh[:, 0] - llh[0, 0]) * (rm + llh[0, 2]), (llh[:, 1] - llh[0, 1]) * (rn + llh[0, 2]) * math.cos(llh[0, 0]), llh[:, 2]]
    )
    t = g.t_s
    v = np.diff(p, axis=0) / np.diff(t)[:, None]
    a = np.linalg.norm(np.diff(v, axis=0), axis=1) / (0.5 * (t[2:] - t[:-2]))
    bad = np.zeros(t.size, dtype=bool)
    bad[1:-1] |= a > max_accel_mps2
    ok = ~bad
    ok[1:] &= ~bad[:-1]
    ok[:-1] &= ~bad[1:]
    return ok
