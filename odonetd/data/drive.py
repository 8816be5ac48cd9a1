"""A recorded drive folder (``../shared/data/drives/NAME``): IMU, GNSS, reference speed, metadata.

The folder holds ``imu.csv`` (t,gx,gy,gz,ax,ay,az: s, rad/s, m/s^2, sensor axes),
``gnss.csv`` (t,lat,lon,h,sd_n,sd_e,sd_u,vn,ve,vd,fix: deg, m, m, m/s; fix 1 RTK fixed,
2 float, 5 single; unpublished columns are ``nan``), ``speed_ref.csv`` (t,speed) and ``meta.yaml``.
A car recorded without a receiver (IMU and a CAN speed only) has no ``gnss.csv``: the drive then
has no fixes (an empty series, said in its :class:`LoadReport`), and spans its IMU.
:func:`load_drive` reads and validates it; anything wrong is a :class:`DriveError` naming the
file, the column or row, and the value.

Timestamps are read the way a logger's reader reads them (published logs, KITTI's among them,
repeat blocks of samples with earlier stamps and have gaps): a row whose time is not later than
the last row kept is dropped and counted, and the IMU's gaps are listed in the drive's
:class:`LoadReport`. A gap up to :data:`BRIDGE_MAX_S` is bridged by the 50 Hz resampler's kernel;
a longer one cuts the 50 Hz series (no sample there, so no network window spans it, and a
recording made of the drive has no IMU frames there, which the daemon bridges as it bridges a
UART dropout).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

IMU_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az")
GNSS_COLUMNS = ("t", "lat", "lon", "h", "sd_n", "sd_e", "sd_u", "vn", "ve", "vd", "fix")
SPEED_COLUMNS = ("t", "speed")

FIX_RTK_FIXED = 1
FIX_RTK_FLOAT = 2
FIX_SINGLE = 5


# Gaps up to this long are bridged by odonetd.speed.cleaning.resample: its kernel (cut-off 20 Hz)
# still covers half its weight across a gap narrower than its main lobe (+-25 ms); across a wider
# one the instants are nan, and the gap cuts the 50 Hz series.
BRIDGE_MAX_S = 0.03
# An IMU interval counts as a gap when it is longer than this many nominal sample periods.
GAP_PERIODS = 1.5


class DriveError(ValueError):
    """A drive folder is not usable; the message names the file and what is wrong."""


@dataclass(frozen=True)
class LoadReport:
    """What reading a drive folder dropped and what it found missing (module doc: the rule)."""

    dropped_rows: dict[str, int]  # file name -> rows dropped for a time not later than the last kept
    imu_gaps: tuple[tuple[float, float], ...]  # (time of the last sample before, length s), longer than GAP_PERIODS periods
    imu_period_s: float
    meta_note: str = ""  # how meta.yaml was read where it is not valid YAML
    has_gnss: bool = True  # False: no gnss.csv (a car recorded without a receiver)

    @property
    def bridged(self) -> int:
        """IMU gaps the resampler bridges (up to :data:`BRIDGE_MAX_S`)."""
        return sum(1 for _, g in self.imu_gaps if g <= BRIDGE_MAX_S + 1e-6)  # stamps in floating point

    @property
    def cuts(self) -> int:
        """IMU gaps longer than :data:`BRIDGE_MAX_S`: the 50 Hz series has no samples there."""
        return len(self.imu_gaps) - self.bridged

    @property
    def longest_gap_s(self) -> float:
        return max((g for _, g in self.imu_gaps), default=0.0)

    def as_dict(self) -> dict[str, Any]:
        return {"dropped_rows": dict(self.dropped_rows), "imu_gaps": len(self.imu_gaps), "bridged": self.bridged,
                "cut": self.cuts, "longest_gap_s": round(self.longest_gap_s, 3),
                **({"meta": self.meta_note} if self.meta_note else {}),
                **({} if self.has_gnss else {"gnss": "no gnss.csv: no fixes"}),
                "rule": f"rows not later than the last kept dropped; IMU gaps <= {BRIDGE_MAX_S} s bridged, "
                        "longer ones cut the 50 Hz series"}


@dataclass(frozen=True)
class ImuSeries:
    t_s: np.ndarray  # (N,)
    omega_ib_b: np.ndarray  # (N, 3) rad/s, sensor axes
    f_ib_b: np.ndarray  # (N, 3) m/s^2, sensor axes

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t_s)))


@dataclass(frozen=True)
class GnssSeries:
    t_s: np.ndarray  # (N,)
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_m: np.ndarray
    sd_ned_m: np.ndarray  # (N, 3), nan where not published
    v_n: np.ndarray  # (N, 3) m/s, nan where not published
    fix: np.ndarray  # (N,) int

    @property
    def llh_rad(self) -> np.ndarray:
        """(N, 3) geodetic positions in radians and metres."""
        return np.column_stack([np.radians(self.lat_deg), np.radians(self.lon_deg), self.h_m])


@dataclass(frozen=True)
class SpeedSeries:
    t_s: np.ndarray
    speed_mps: np.ndarray

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Reference speed linearly interpolated to ``t_s`` (nan outside the reference's span)."""
        return np.interp(t_s, self.t_s, self.speed_mps, left=np.nan, right=np.nan)


@dataclass(frozen=True)
class Drive:
    name: str
    path: Path
    imu: ImuSeries
    gnss: GnssSeries
    speed_ref: SpeedSeries
    meta: dict[str, Any] = field(default_factory=dict)
    report: LoadReport | None = None

    @property
    def t_span_s(self) -> tuple[float, float]:
        """The time span covered by both the IMU and the GNSS (the IMU's where there is no GNSS)."""
        if self.gnss.t_s.size == 0:
            return float(self.imu.t_s[0]), float(self.imu.t_s[-1])
        return max(self.imu.t_s[0], self.gnss.t_s[0]), min(self.imu.t_s[-1], self.gnss.t_s[-1])


def _read_csv(path: Path, columns: tuple[str, ...]) -> tuple[np.ndarray, int]:
    """The rows of ``path`` with strictly increasing times, and how many rows were dropped for it."""
    if not path.is_file():
        raise DriveError(f"{path}: missing file (a drive folder needs {', '.join(columns)} in it)")
    with path.open() as fh:
        header = fh.readline().strip()
    got = tuple(c.strip() for c in header.split(","))
    if got != columns:
        raise DriveError(f"{path}: header {header!r} has wrong columns, expected {','.join(columns)}")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise DriveError(f"{path}: unreadable row: {exc}") from None
    if data.shape[0] < 2:
        raise DriveError(f"{path}: has {data.shape[0]} data rows, need at least 2")
    if data.shape[1] != len(columns):
        raise DriveError(f"{path}: rows have {data.shape[1]} values, expected {len(columns)}")
    t = data[:, 0]
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise DriveError(f"{path}: column 't' row {bad + 2} is {t[bad]!r}, not a finite time")
    keep = increasing_mask(t)
    if keep.sum() < 2:
        raise DriveError(f"{path}: column 't' has {int(keep.sum())} increasing times, need at least 2")
    return data[keep], int((~keep).sum())


def increasing_mask(t_s: np.ndarray) -> np.ndarray:
    """True for each time later than every time before it (the rows a logger's reader keeps)."""
    t_s = np.asarray(t_s, dtype=float)
    prev_max = np.maximum.accumulate(np.concatenate([[-np.inf], t_s[:-1]]))
    return t_s > prev_max


def imu_gaps(t_s: np.ndarray) -> tuple[tuple[tuple[float, float], ...], float]:
    """The gaps of strictly increasing IMU times ``t_s``: ``((t_before, length), ...), period``."""
    dt = np.diff(t_s)
    period = float(np.median(dt))
    idx = np.flatnonzero(dt > GAP_PERIODS * period)
    return tuple((float(t_s[i]), float(dt[i])) for i in idx), period


def _read_meta(path: Path) -> tuple[dict[str, Any], str]:
    """meta.yaml as a mapping, and a note where it had to be read line by line.

    Published meta files hold free text with colons in plain scalars, which YAML refuses; such a
    file is read as ``key: text`` lines (top-level keys only), which is what its author meant.
    """
    if not path.is_file():
        return {}, ""
    text = path.read_text()
    try:
        loaded = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        meta = {}
        for line in text.splitlines():
            if line and not line[0].isspace() and not line.startswith("#") and ": " in line:
                key, value = line.split(": ", 1)
                meta[key.strip()] = value.strip()
        return meta, f"not valid YAML{where}; read as 'key: text' lines ({len(meta)} keys)"
    if loaded is not None and not isinstance(loaded, dict):
        raise DriveError(f"{path}: is not a mapping")
    return loaded or {}, ""


def load_drive(path: str | Path) -> Drive:
    """Read and validate the drive folder at ``path``."""
    path = Path(path)
    if not path.is_dir():
        raise DriveError(f"{path}: not a drive folder (no such directory)")
    imu, imu_dropped = _read_csv(path / "imu.csv", IMU_COLUMNS)
    has_gnss = (path / "gnss.csv").exists()
    if has_gnss:
        gnss, gnss_dropped = _read_csv(path / "gnss.csv", GNSS_COLUMNS)
    else:  # IMU and a reference speed only: a car recorded without a receiver
        gnss, gnss_dropped = np.zeros((0, len(GNSS_COLUMNS))), 0
    spd, spd_dropped = _read_csv(path / "speed_ref.csv", SPEED_COLUMNS)
    gaps, period = imu_gaps(imu[:, 0])
    meta, meta_note = _read_meta(path / "meta.yaml")
    report = LoadReport(dropped_rows={"imu.csv": imu_dropped, "gnss.csv": gnss_dropped, "speed_ref.csv": spd_dropped},
                        imu_gaps=gaps, imu_period_s=period, meta_note=meta_note, has_gnss=has_gnss)
    for name, col in (("gx", 1), ("gy", 2), ("gz", 3), ("ax", 4), ("ay", 5), ("az", 6)):
        bad = np.flatnonzero(~np.isfinite(imu[:, col]))
        if bad.size:
            raise DriveError(f"{path / 'imu.csv'}: column '{name}' row {int(bad[0]) + 2} is not finite")
    drive = Drive(
        name=path.name,
        path=path,
        imu=ImuSeries(t_s=imu[:, 0], omega_ib_b=imu[:, 1:4], f_ib_b=imu[:, 4:7]),
        gnss=GnssSeries(
            t_s=gnss[:, 0],
            lat_deg=gnss[:, 1],
            lon_deg=gnss[:, 2],
            h_m=gnss[:, 3],
            sd_ned_m=gnss[:, 4:7],
            v_n=gnss[:, 7:10],
            fix=gnss[:, 10].astype(int),
        ),
        speed_ref=SpeedSeries(t_s=spd[:, 0], speed_mps=spd[:, 1]),
        meta=meta,
        report=report,
    )
    t0, t1 = drive.t_span_s
    if t1 - t0 < 1.0:
        raise DriveError(
            f"{path}: IMU times [{drive.imu.t_s[0]:.3f}, {drive.imu.t_s[-1]:.3f}] and GNSS times "
            f"[{drive.gnss.t_s[0]:.3f}, {drive.gnss.t_s[-1]:.3f}] do not overlap"
        )
    return drive


def find_drives(root: str | Path) -> list[Path]:
    """The drive folders below ``root`` (folders holding an imu.csv), sorted by name."""
    root = Path(root)
    return sorted(p.parent for p in root.glob("*/imu.csv"))
