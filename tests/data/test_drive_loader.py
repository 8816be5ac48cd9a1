"""Reading drive folders like a logger's reader: repeated and backward stamps dropped and counted,
IMU gaps listed (bridged by the resampler or cutting the 50 Hz series), meta files that are not
valid YAML read line by line; and every drive in ../shared/data/drives loads."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from odonetd.data.drive import BRIDGE_MAX_S, DriveError, find_drives, load_drive
from odonetd.speed.cleaning import resample


def _write(folder: Path, t_imu: np.ndarray, meta: str = "source: test\n") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rows = "\n".join(f"{t:.5f},0.01,0.02,0.03,0.1,0.2,9.8" for t in t_imu)
    (folder / "imu.csv").write_text("t,gx,gy,gz,ax,ay,az\n" + rows + "\n")
    t_g = np.arange(0.0, t_imu.max(), 0.2)
    t_g = np.concatenate([t_g[:10], [t_g[9]], t_g[10:]])  # one repeated GNSS epoch
    (folder / "gnss.csv").write_text("t,lat,lon,h,sd_n,sd_e,sd_u,vn,ve,vd,fix\n" + "\n".join(
        f"{t:.3f},49.0,8.4,115.0,0.03,0.03,0.05,0,0,0,1" for t in t_g) + "\n")
    (folder / "speed_ref.csv").write_text("t,speed\n" + "\n".join(f"{t:.3f},0.0" for t in t_g[::2]) + "\n")
    (folder / "meta.yaml").write_text(meta)
    return folder


def test_repeated_blocks_and_gaps_are_dropped_counted_and_listed(tmp_path):
    t = list(np.arange(0.0, 5.0, 0.01))
    t = t[:200] + list(np.array(t[195:201]) - 0.05) + t[200:]  # a block of 6 re-sent 50 ms early
    t = [x for x in t if not 3.0 < x < 3.3]  # a 0.3 s gap
    t = [x for x in t if not 4.0 < x < 4.03]  # a 0.03 s gap (2 samples missing at 100 Hz)
    d = load_drive(_write(tmp_path / "d", np.array(t)))
    assert np.all(np.diff(d.imu.t_s) > 0)
    assert d.report.dropped_rows == {"imu.csv": 6, "gnss.csv": 1, "speed_ref.csv": 0}
    gaps = [(round(a, 2), round(g, 2)) for a, g in d.report.imu_gaps]
    assert gaps == [(3.0, 0.3), (4.0, 0.03)]
    assert (d.report.bridged, d.report.cuts) == (1, 1)
    # the rule as the resampler applies it: the bridged gap is interpolated, the cut is not
    t50, x50 = resample(d.imu.t_s, d.imu.f_ib_b)
    nan_t = t50[~np.all(np.isfinite(x50), axis=1)]
    assert nan_t.size and np.all((nan_t > 2.95) & (nan_t < 3.35))  # the cut and its edges
    assert BRIDGE_MAX_S >= 0.03


def test_a_meta_file_with_colons_in_free_text_is_read_line_by_line(tmp_path):
    meta = "source: a published drive\ntime: stamps as published: a reader must cope\nimu_rate_hz: 100\n"
    d = load_drive(_write(tmp_path / "d", np.arange(0.0, 3.0, 0.01), meta))
    assert d.meta["time"] == "stamps as published: a reader must cope" and d.meta["source"] == "a published drive"
    assert "not valid YAML at line 2" in d.report.meta_note


def test_a_file_with_too_few_increasing_times_names_the_file(tmp_path):
    folder = _write(tmp_path / "d", np.arange(0.0, 3.0, 0.01))
    (folder / "speed_ref.csv").write_text("t,speed\n1.0,0\n1.0,0\n0.5,0\n")
    with pytest.raises(DriveError, match=r"speed_ref.csv: column 't' has 1 increasing times"):
        load_drive(folder)


def test_every_shared_drive_loads(drives_dir):
    paths = find_drives(drives_dir)
    assert paths
    for p in paths:
        d = load_drive(p)  # raises DriveError with the file and row if not
        rows = sum(1 for _ in (p / "imu.csv").open()) - 1
        assert len(d.imu.t_s) + d.report.dropped_rows["imu.csv"] == rows
        assert np.all(np.diff(d.imu.t_s) > 0) and np.all(np.diff(d.gnss.t_s) > 0)
        m = re.search(r"backwards at (\d+) samples and the longest gap is ([\d.]+) s", str(d.meta.get("time", "")))
        if m:  # the publisher's own count (KITTI): every backward stamp is dropped, no gap grows
            assert d.report.dropped_rows["imu.csv"] >= int(m[1]), d.name
            assert d.report.longest_gap_s <= float(m[2]) + 0.005, d.name
            if float(m[2]) > 1.0:
                assert d.report.cuts >= 1 and d.report.longest_gap_s > 1.0, d.name


def test_a_drive_without_gnss_loads_with_no_fixes(tmp_path):
    """A car recorded without a receiver: no gnss.csv. The drive has no fixes, spans its IMU, and its
    load report says so; a missing imu.csv is still refused with the file named."""
    d = tmp_path / "imu_only"
    d.mkdir()
    t = np.arange(0.0, 10.0, 0.01)
    rows = "\n".join(f"{x:.2f},0,0,0,0,0,-9.8" for x in t)
    (d / "imu.csv").write_text("t,gx,gy,gz,ax,ay,az\n" + rows + "\n")
    (d / "speed_ref.csv").write_text("t,speed\n" + "\n".join(f"{x:.2f},0" for x in t[::2]) + "\n")
    drive = load_drive(d)
    assert drive.gnss.t_s.size == 0 and drive.gnss.llh_rad.shape == (0, 3)
    assert drive.t_span_s == (0.0, 9.99)
    assert drive.report.as_dict()["gnss"] == "no gnss.csv: no fixes"
    (d / "imu.csv").unlink()
    with pytest.raises(DriveError, match="imu.csv: missing file"):
        load_drive(d)
