"""OdoNet training and evaluation data from a recorded drive (numpy only, no torch).

A :class:`CleanedDrive` is the drive's IMU resampled to 50 Hz, compensated with the drive's
biases and mounting (:func:`drive_compensation`, the ONE place that decides where those come
from) through :mod:`odonetd.speed.cleaning`, with the reference speed at every sample time
(raw, and a jump-robust GNSS speed used as the label: :func:`label_speed`).

Windows end at sample ``i`` and cover samples ``i - WINDOW_SAMPLES + 1 .. i``; a window's label is the cleaned
reference speed at its END time ``t[i]`` (the model estimates the current speed, so the daemon's
output at time t needs no delay correction). The evaluation compares with the truth at the same
instant.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odonetd.data.drive import Drive, load_drive
from odonetd.speed.cleaning import SAMPLE_RATE_HZ, WINDOW_SAMPLES, compensate, resample, stack_channels


@dataclass(frozen=True)
class Compensation:
    """The biases and mounting a drive is cleaned with, and where each came from."""

    C_bv: np.ndarray  # (3, 3) IMU body -> vehicle
    gyro_bias_b: np.ndarray  # (3,) rad/s, or (N, 3) per 50 Hz sample
    accel_bias_b: np.ndarray  # (3,) m/s^2, or (N, 3)
    mounting_source: str
    bias_source: str

    def describe(self) -> dict:
        from odonetd.nav.rotation import dcm_to_euler

        r, p, y = np.degrees(dcm_to_euler(self.C_bv))
        gb = np.asarray(self.gyro_bias_b)
        ab = np.asarray(self.accel_bias_b)
        return {
            "mounting_rpy_deg": [round(float(r), 3), round(float(p), 3), round(float(y), 3)],
            "mounting_source": self.mounting_source,
            "gyro_bias_b_rad_s": [round(float(v), 6) for v in (gb if gb.ndim == 1 else gb.mean(0))],
            "accel_bias_b_mps2": [round(float(v), 5) for v in (ab if ab.ndim == 1 else ab.mean(0))],
            "bias_source": self.bias_source,
        }


@dataclass
class CleanedDrive:
    name: str
    t_s: np.ndarray  # (N,) 50 Hz instants
    x: np.ndarray  # (N, 6) float32 compensated samples, CHANNELS order
    speed_ref_raw: np.ndarray  # (N,) speed_ref.csv interpolated (nan outside its span)
    speed_label: np.ndarray  # (N,) jump-robust GNSS speed (the training label, nan where none)
    compensation: Compensation
    file_sha256: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_s)

    def window_ends(self, length: int = WINDOW_SAMPLES, stride: int = 1, t_range: tuple[float, float] | None = None) -> np.ndarray:
        """Indices ``i`` of the windows ``[i-length+1, i]`` with a finite label (optionally ending in ``t_range``)."""
        ends = np.arange(length - 1, len(self.t_s), stride)
        ok = np.isfinite(self.speed_label[ends])
        # a window must not span a gap (nan sample)
        bad = ~np.all(np.isfinite(self.x), axis=1)
        if bad.any():
            cbad = np.concatenate([[0], np.cumsum(bad)])
            ok &= (cbad[ends + 1] - cbad[ends + 1 - length]) == 0
        if t_range is not None:
            ok &= (self.t_s[ends] >= t_range[0]) & (self.t_s[ends] < t_range[1])
        return ends[ok]


def windows_at(x: np.ndarray, ends: np.ndarray, length: int = WINDOW_SAMPLES) -> np.ndarray:
    """(M, length, C) float32 windows ending at ``ends`` (a copy)."""
    idx = ends[:, None] + np.arange(-length + 1, 1)[None, :]
    return np.ascontiguousarray(x[idx], dtype=np.float32)


# ---------------------------------------------------------------------------- labels


def clean_reference(
    t_s: np.ndarray, speed: np.ndarray, *, half_window_s: float = 1.0, n_sigma: float = 3.0, floor_mps: float = 0.3,
    max_accel_mps2: float = 4.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A reference speed with GNSS spikes removed: ``(cleaned, rejected_mask)``.

    1. Hampel test: a sample further than ``n_sigma`` robust sigmas (1.4826 MAD, at least
       ``floor_mps``) from the median of the samples within ``+-half_window_s`` is rejected.
    2. Physically impossible acceleration: while two successive accepted samples differ by more
       than ``max_accel_mps2`` (a car brakes and accelerates below 4 m/s^2 in these drives), the
       one farther from the median of its +-``half_window_s`` neighbourhood is rejected.
    Rejected samples are replaced by linear interpolation between accepted ones.
    """
    t_s = np.asarray(t_s, dtype=float)
    v = np.asarray(speed, dtype=float)
    n = v.size
    rej = ~np.isfinite(v)
    lo = np.searchsorted(t_s, t_s - half_window_s, side="left")
    hi = np.searchsorted(t_s, t_s + half_window_s, side="right")
    for i in range(n):
        seg = v[lo[i] : hi[i]]
        seg = seg[np.isfinite(seg)]
        if seg.size < 3:
            continue
        med = np.median(seg)
        mad = 1.4826 * np.median(np.abs(seg - med))
        if abs(v[i] - med) > max(n_sigma * mad, floor_mps):
            rej[i] = True
    for _ in range(n):
        acc = np.flatnonzero(~rej)
        if acc.size < 3:
            break
        ta, va = t_s[acc], v[acc]
        a = np.abs(np.diff(va)) / np.maximum(np.diff(ta), 0.1)
        k = int(np.argmax(a))
        if a[k] <= max_accel_mps2:
            break
        # of the two samples of the impossible step, drop the one farther from its local median
        dev = []
        for j in (k, k + 1):
            near = np.abs(ta - ta[j]) <= half_window_s
            dev.append(abs(va[j] - np.median(va[near])))
        rej[acc[k + int(dev[1] > dev[0])]] = True
    good = ~rej
    cleaned = v.copy()
    if good.sum() >= 2:
        cleaned[rej] = np.interp(t_s[rej], t_s[good], v[good])
    return cleaned, rej


def label_speed(drive: Drive, t_s: np.ndarray, max_gap_s: float = 0.6) -> np.ndarray:
    """The training label at ``t_s``: a GNSS speed robust to position jumps.

    The 3D speed of :func:`odonetlab.nav.mounting.gnss_velocity` (the receiver's velocity where
    published, as in gnssimu_drive0708a whose speed_ref is its norm; else a local line fit to
    the positions after dropping fixes that imply an acceleration above 8 m/s^2, which removes
    the RTK jumps that make the 0.8 s-long spikes of several m/s in WID's speed_ref), then
    :func:`clean_reference` (Hampel test, impossible accelerations). ``nan`` (no label, the
    window is not used) where no valid velocity lies within ``max_gap_s``.
    """
    from odonetlab.nav import mounting

    v_n, ok = mounting.gnss_velocity(drive.gnss.t_s, drive.gnss.llh_rad, drive.gnss.v_n)
    tg = drive.gnss.t_s[ok]
    if tg.size < 2:
        return np.full(len(t_s), np.nan)
    spd, _ = clean_reference(tg, np.linalg.norm(v_n[ok], axis=1))
    out = np.interp(t_s, tg, spd, left=np.nan, right=np.nan)
    j = np.clip(np.searchsorted(tg, t_s), 1, tg.size - 1)
    near = np.minimum(np.abs(tg[j] - t_s), np.abs(tg[j - 1] - t_s))
    out[near > max_gap_s] = np.nan
    return out


# ---------------------------------------------------------------------------- compensation

BiasSource = str  # "stationary" | "navigator" | "auto"


def drive_mounting(drive: Drive, keep_fix: np.ndarray | None = None):
    """:func:`odonetlab.nav.mounting.estimate_mounting` on the drive (GNSS velocity from the receiver
    where published, else from the positions with :func:`odonetlab.nav.mounting.gnss_velocity`).

    ``keep_fix`` (a mask over the drive's fixes): only those fixes are used, positions and
    velocities alike, so that a scored run with withheld fixes (an outage) gets no mounting, and no
    velocity at an outage's edges, made from what it does not receive.
    """
    from odonetlab.nav import mounting

    g = drive.gnss
    keep = np.ones(len(g.t_s), dtype=bool) if keep_fix is None else np.asarray(keep_fix, dtype=bool)
    if keep.shape != g.t_s.shape:
        raise ValueError(f"{drive.path}: keep_fix has {keep.size} entries for {g.t_s.size} fixes")
    v_pub = None if g.v_n is None else g.v_n[keep]
    v_n, _ = mounting.gnss_velocity(g.t_s[keep], g.llh_rad[keep], v_pub)
    return mounting.estimate_mounting(
        drive.imu.t_s, drive.imu.omega_ib_b, drive.imu.f_ib_b, g.t_s[keep], v_n, llh_gnss=g.llh_rad[keep]
    )


def drive_compensation(drive: Drive, t50: np.ndarray, w50: np.ndarray, f50: np.ndarray, source: BiasSource = "auto") -> Compensation:
    """The biases and mounting to clean ``drive`` with (the ONE place that chooses their source).

    Mounting: :func:`drive_mounting` (the navigation core's offline estimator).
    Biases (``source``):
    - ``"navigator"``: the navigation filter (:class:`odonetd.nav.navigator.Navigator`) run over
      the drive with that mounting; its gyro and accel bias estimates, median over the second
      half of the run (the daemon uses the filter's online estimates);
    - ``"stationary"``: the gyro bias is the mean rate over the stationary periods
      (:func:`odonetlab.nav.mounting.stationary_mask`), the accel bias zero;
    - ``"auto"``: ``"stationary"`` (the navigator's bias estimates on the WID drives were not
      yet plausible when the committed model was trained: see the model card's drive entries).
    """
    from odonetlab.nav import mounting

    est = drive_mounting(drive)
    C_bv = np.asarray(est.C_bv, dtype=float)
    msrc = "odonetlab.nav.mounting.estimate_mounting"
    if source == "navigator":
        gb, ab = navigator_biases(drive, C_bv)
        return Compensation(C_bv, gb, ab, msrc, "navigator (median of the second half)")
    if source not in ("auto", "stationary"):
        raise ValueError(f"drive_compensation: bias source {source!r} is not auto, stationary or navigator")
    still = mounting.stationary_mask(t50, w50, f50)
    if still.sum() >= SAMPLE_RATE_HZ:
        gb = w50[still].mean(axis=0)
        bsrc = f"stationary: gyro mean over {still.sum() / SAMPLE_RATE_HZ:.1f} s, accel 0"
    else:
        gb = np.zeros(3)
        bsrc = "none: no stationary second found, biases 0"
    return Compensation(C_bv, gb, np.zeros(3), msrc, bsrc)


def drive_fixes(drive: Drive) -> list:
    """The drive's GNSS rows as :class:`odonetd.gnss.fix.GnssFix` (what the daemon's parser gives)."""
    from odonetd.gnss.fix import DRIVE_FIX_CODES, FixType, GnssFix

    g = drive.gnss
    llh = g.llh_rad
    return [
        GnssFix(
            t_s=float(g.t_s[i]), lat_rad=float(llh[i, 0]), lon_rad=float(llh[i, 1]), h_m=float(llh[i, 2]),
            sd_ned_m=g.sd_ned_m[i].copy(), v_n=g.v_n[i].copy(), fix_type=DRIVE_FIX_CODES.get(int(g.fix[i]), FixType.NONE),
        )
        for i in range(len(g.t_s))
    ]


def run_navigator(drive: Drive, C_bv: np.ndarray, every: int = 10):
    """Run the navigation filter over the drive (GNSS + NHC, mounting given); the solutions every ``every`` IMU samples."""
    from odonetd.nav.config import NavConfig
    from odonetd.nav.navigator import Navigator

    nav = Navigator(NavConfig())
    nav.set_mounting(C_bv, "fine")
    fixes = drive_fixes(drive)
    j = 0
    sols = []
    for i, t in enumerate(drive.imu.t_s):
        while j < len(fixes) and fixes[j].t_s <= t:
            nav.add_gnss(fixes[j])
            j += 1
        nav.add_imu(t, drive.imu.omega_ib_b[i], drive.imu.f_ib_b[i])
        if i % every == 0:
            s = nav.solution
            if s is not None:
                sols.append(s)
    return sols


def navigator_biases(drive: Drive, C_bv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sols = run_navigator(drive, C_bv)
    if len(sols) < 10:
        raise ValueError(f"{drive.path}: the navigator gave only {len(sols)} solutions")
    half = sols[len(sols) // 2 :]
    gb = np.median([s.gyro_bias_rad_s for s in half], axis=0)
    ab = np.median([s.accel_bias_mps2 for s in half], axis=0)
    return gb, ab


# ---------------------------------------------------------------------------- the cleaned drive


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def clean_drive(
    drive: Drive | str | Path, *, bias_source: str = "auto", apply_roll: bool = True, compensation: Compensation | None = None
) -> CleanedDrive:
    """Resample, compensate and label one drive (see the module docstring)."""
    if not isinstance(drive, Drive):
        drive = load_drive(drive)
    t50, w50 = resample(drive.imu.t_s, drive.imu.omega_ib_b)
    _, f50 = resample(drive.imu.t_s, drive.imu.f_ib_b)
    comp = compensation or drive_compensation(drive, t50, w50, f50, source=bias_source)
    w_v, f_v = compensate(w50, f50, comp.gyro_bias_b, comp.accel_bias_b, comp.C_bv, apply_roll=apply_roll)
    x = stack_channels(w_v, f_v)
    ref_t, ref_v = drive.speed_ref.t_s, drive.speed_ref.speed_mps
    raw = np.interp(t50, ref_t, ref_v, left=np.nan, right=np.nan)
    label = label_speed(drive, t50)
    shas = {f: _sha256(drive.path / f) for f in ("imu.csv", "gnss.csv", "speed_ref.csv")}
    return CleanedDrive(drive.name, t50, x, raw, label, comp, shas)
