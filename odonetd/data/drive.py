"""A recorded drive folder (``../shared/data/drives/NAME``): IMU, GNSS, reference speed, metadata.

The folder holds ``imu.csv`` (t,gx,gy,gz,ax,ay,az: s, rad/s, m/s^2, sensor axes),
``gnss.csv`` (t,lat,lon,h,sd_n,sd_e,sd_u,vn,ve,vd,fix: deg, m, m, m/s; fix 1 RTK fixed,
2 float, 5 single; unpublished columns are ``nan``), ``speed_ref.csv`` (t,speed) and ``meta.yaml``.
:func:`load_drive` reads and validates it; anything wrong is a :class:`DriveError` naming the
file, the column or row, and the value.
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


class DriveError(ValueError):
    """A drive folder is not usable; the message names the file and what is wrong."""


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

    @property
    def t_span_s(self) -> tuple[float, float]:
        """The time span covered by both the IMU and the GNSS."""
        return max(self.imu.t_s[0], self.gnss.t_s[0]), min(self.imu.t_s[-1], self.gnss.t_s[-1])


def _read_csv(path: Path, columns: tuple[str, ...]) -> np.ndarray:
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
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise DriveError(f"{path}: column 't' goes backwards or repeats at row {i + 2} ({t[i - 1]!r} -> {t[i]!r})")
    return data


def load_drive(path: str | Path) -> Drive:
    """Read and validate the drive folder at ``path``."""
    path = Path(path)
    if not path.is_dir():
        raise DriveError(f"{path}: not a drive folder (no such directory)")
    imu = _read_csv(path / "imu.csv", IMU_COLUMNS)
    gnss = _read_csv(path / "gnss.csv", GNSS_COLUMNS)
    spd = _read_csv(path / "speed_ref.csv", SPEED_COLUMNS)
    for name, col in (("gx", 1), ("gy", 2), ("gz", 3), ("ax", 4), ("ay", 5), ("az", 6)):
        bad = np.flatnonzero(~np.isfinite(imu[:, col]))
        if bad.size:
            raise DriveError(f"{path / 'imu.csv'}: column '{name}' row {int(bad[0]) + 2} is not finite")
    meta_path = path / "meta.yaml"
    meta: dict[str, Any] = {}
    if meta_path.is_file():
        loaded = yaml.safe_load(meta_path.read_text())
        if loaded is not None and not isinstance(loaded, dict):
            raise DriveError(f"{meta_path}: is not a mapping")
        meta = loaded or {}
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
