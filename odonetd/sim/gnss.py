"""Simulated GNSS fixes at the antenna: white noise, reported std, fix types, outages, jumps.

Fixes are taken at ``t = time_offset_s + j / rate_hz`` inside the drive (their time of validity,
which need not coincide with an IMU sample). The position is the true antenna position plus
white noise per NED axis with the sigma of the fix type (RTK fixed by default: 2 cm horizontal,
3 cm vertical), plus any configured jump offsets and random outliers. The velocity is the true
antenna velocity plus white noise, or nan when ``velocity=False`` (like the WID logs); the
reported standard deviations are the sigmas used, or nan when ``report_sd=False``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odonetd.gnss.fix import FixType, GnssFix
from odonetd.nav import earth

Array = np.ndarray


@dataclass(frozen=True)
class GnssConfig:
    rate_hz: float = 5.0
    time_offset_s: float = 0.0  # first fix at this time (trajectory time, before the t0 shift)
    sigma_h_m: float = 0.02  # RTK fixed, per horizontal axis
    sigma_v_m: float = 0.03
    float_sigma_h_m: float = 0.25
    float_sigma_v_m: float = 0.40
    single_sigma_h_m: float = 1.5
    single_sigma_v_m: float = 2.5
    report_sd: bool = True  # False: sd_ned_m is nan (like WID)
    velocity: bool = True  # False: v_n is nan (like WID)
    sigma_vel_mps: float = 0.02
    # (start_s, end_s, FixType) intervals overriding the default RTK_FIXED
    fix_segments: tuple[tuple[float, float, FixType], ...] = ()
    outages: tuple[tuple[float, float], ...] = ()  # no fix with start <= t < end
    # (start_s, end_s, (dn, de, dd)) position offsets added in [start, end) (position jumps)
    jumps: tuple[tuple[float, float, tuple[float, float, float]], ...] = ()
    outlier_prob: float = 0.0  # probability that a fix carries an extra random offset
    outlier_sigma_m: float = 1.0
    num_sv: int = 20

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"GnssConfig.rate_hz = {self.rate_hz!r}: must be > 0")
        for name in ("sigma_h_m", "sigma_v_m", "sigma_vel_mps", "outlier_sigma_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"GnssConfig.{name} = {getattr(self, name)!r}: must be >= 0")
        if not 0.0 <= self.outlier_prob <= 1.0:
            raise ValueError(f"GnssConfig.outlier_prob = {self.outlier_prob!r}: must be in [0, 1]")
        for a, b in self.outages:
            if not b > a:
                raise ValueError(f"GnssConfig.outages: ({a}, {b}) ends before it starts")
        object.__setattr__(self, "outages", tuple(tuple(map(float, o)) for o in self.outages))

    @staticmethod
    def wid_like(**overrides) -> "GnssConfig":
        """Like the WID logs: 5 Hz RTK positions, no std, no velocity."""
        base = dict(report_sd=False, velocity=False)
        base.update(overrides)
        return GnssConfig(**base)


def fix_times(cfg: GnssConfig, duration_s: float) -> Array:
    period = 1.0 / cfg.rate_hz
    off = cfg.time_offset_s % period
    n = int(np.floor((duration_s - off) / period + 1e-9)) + 1
    t = off + period * np.arange(max(n, 0))
    keep = np.ones(t.size, dtype=bool)
    for a, b in cfg.outages:
        keep &= ~((t >= a) & (t < b))
    return t[keep]


def fix_types_at(cfg: GnssConfig, t: Array) -> Array:
    out = np.full(t.size, int(FixType.RTK_FIXED))
    for a, b, ft in cfg.fix_segments:
        out[(t >= a) & (t < b)] = int(FixType(ft))
    return out


def make_fixes(
    cfg: GnssConfig,
    t: Array,
    llh_true: Array,
    v_n_true: Array,
    rng: np.random.Generator,
    t_shift_s: float = 0.0,
) -> tuple[list[GnssFix], Array]:
    """Noisy fixes from the true antenna positions/velocities at times ``t``.

    Returns the fixes (stamped ``t + t_shift_s``) and the (M, 3) NED position errors planted.
    """
    ftype = fix_types_at(cfg, t)
    sig = np.empty((t.size, 3))
    for code, (sh, sv) in {
        int(FixType.RTK_FIXED): (cfg.sigma_h_m, cfg.sigma_v_m),
        int(FixType.RTK_FLOAT): (cfg.float_sigma_h_m, cfg.float_sigma_v_m),
        int(FixType.DGNSS): (cfg.float_sigma_h_m, cfg.float_sigma_v_m),
        int(FixType.SINGLE): (cfg.single_sigma_h_m, cfg.single_sigma_v_m),
        int(FixType.DEAD_RECKONING): (cfg.single_sigma_h_m, cfg.single_sigma_v_m),
        int(FixType.NONE): (cfg.single_sigma_h_m, cfg.single_sigma_v_m),
    }.items():
        sig[ftype == code] = (sh, sh, sv)
    err = rng.standard_normal((t.size, 3)) * sig
    for a, b, off in cfg.jumps:
        err[(t >= a) & (t < b)] += np.asarray(off, dtype=float)
    if cfg.outlier_prob > 0:
        hit = rng.uniform(size=t.size) < cfg.outlier_prob
        err[hit] += rng.standard_normal((int(hit.sum()), 3)) * cfg.outlier_sigma_m
    verr = rng.standard_normal((t.size, 3)) * cfg.sigma_vel_mps
    fixes = []
    for k in range(t.size):
        lat, lon, h = llh_true[k]
        R_M, R_N = earth.radii(lat)
        dn, de, dd = err[k]
        sd = sig[k].copy() if cfg.report_sd else np.full(3, np.nan)
        v = v_n_true[k] + verr[k] if cfg.velocity else np.full(3, np.nan)
        fixes.append(
            GnssFix(
                t_s=float(t[k] + t_shift_s),
                lat_rad=float(lat + dn / (R_M + h)),
                lon_rad=float(lon + de / ((R_N + h) * np.cos(lat))),
                h_m=float(h - dd),
                sd_ned_m=sd,
                v_n=v,
                sd_v_mps=float(cfg.sigma_vel_mps) if (cfg.velocity and cfg.report_sd) else float("nan"),
                fix_type=FixType(int(ftype[k])),
                num_sv=int(cfg.num_sv),
            )
        )
    return fixes, err
