"""The drive-to-recording converter: a real drive's bytes parse back to the drive, through the
daemon's own parsers (firmware frame decoder, UBX framer + pyubx2, fix assembler)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from firmware_protocol.imu_link import FrameDecoder, ImuSample, PpsSync
from odonetd.data.drive import load_drive
from odonetd.gnss.fix import DRIVE_FIX_CODES
from odonetd.gnss.ubx_fix import UbxFixAssembler
from odonetd.gnss.ubx_stream import UbxStream
from odonetd.io.drive_stream import DEFAULT_GPS0_S, FALLBACK_SD_M, drive_stream
from odonetd.recorder import ReadStats, read_recording
from odonetd.speed.cleaning import resample

REPO = Path(__file__).resolve().parents[2]


def _parse(records):
    dec, ubx, asm = FrameDecoder(), UbxStream(), UbxFixAssembler()
    imu, pps, info, fixes = [], [], [], []
    for r in records:
        if r.source == "imu":
            for m in dec.feed(r.data):
                (imu if isinstance(m, ImuSample) else pps if isinstance(m, PpsSync) else info).append(m)
        elif r.source == "gnss":
            for m in ubx.feed(r.data):
                f = asm.push(m)
                if f is not None:
                    fixes.append(f)
    f = asm.flush()
    if f is not None:
        fixes.append(f)
    return dec, ubx, imu, pps, info, fixes


@pytest.mark.parametrize("name", ["wid_trial02", "gnssimu_drive0708a"])
def test_real_drive_round_trips_through_the_parsers(drives_dir, name):
    drive = load_drive(drives_dir / name)
    records = drive_stream(drive)
    note = json.loads(records[0].data)
    assert note["kind"] == "drive" and note["drive"] == name
    assert [r.t_rx for r in records] == sorted(r.t_rx for r in records)
    dec, ubx, imu, pps, info, fixes = _parse(records)
    c = dec.counters
    assert c.bad_checksum == c.sequence_gap == c.time_backwards == 0
    # IMU: the shared 50 Hz resampler's output, at 1e-6 rad/s and 1e-5 m/s^2 resolution
    t_ref, x_ref = resample(drive.imu.t_s + 0.01, np.column_stack([drive.imu.omega_ib_b, drive.imu.f_ib_b]))
    ok = np.all(np.isfinite(x_ref), axis=1)
    x_ref = x_ref[ok]
    got = np.array([m.omega_ib_b + m.f_ib_b for m in imu])
    assert got.shape == x_ref.shape
    assert np.max(np.abs(got[:, :3] - x_ref[:, :3])) <= 0.6e-6 and np.max(np.abs(got[:, 3:] - x_ref[:, 3:])) <= 0.6e-5
    dt_fw = np.diff([m.t_fw_us for m in imu])
    assert np.all(np.abs(dt_fw - 20_000) <= 1)  # 50 Hz on the firmware clock (+20 ppm)
    assert len(pps) >= int(drive.t_span_s[1] - drive.t_span_s[0]) - 1 and info
    # GNSS: every row comes back as a fix at its time, position to the millimetre
    gps0 = note["gps0_s"]
    inside = (drive.gnss.t_s >= drive.imu.t_s[0] - 1) & (drive.gnss.t_s <= drive.imu.t_s[-1] + 1)
    assert ubx.counters.bad_checksum == 0 and len(fixes) == inside.sum()
    t = np.array([f.t_s for f in fixes]) - gps0
    assert np.max(np.abs(t - drive.gnss.t_s[inside])) <= 0.0005
    lat = np.array([f.lat_rad for f in fixes])
    assert np.max(np.abs(lat - np.radians(drive.gnss.lat_deg[inside]))) * 6.4e6 < 0.002
    assert all(f.fix_type == DRIVE_FIX_CODES[int(k)] for f, k in zip(fixes, drive.gnss.fix[inside]))
    if np.all(np.isnan(drive.gnss.sd_ned_m)):  # WID: no std published: the documented fallback
        assert gps0 == DEFAULT_GPS0_S
        assert {round(f.sd_ned_m[0], 3) for f in fixes} <= {round(v, 3) for v in FALLBACK_SD_M.values()}
        assert all(f.has_velocity for f in fixes)  # from the positions
    else:
        assert gps0 == 0.0  # gnssimu is stamped in GPS seconds already
        sd = np.array([f.sd_ned_m[0] for f in fixes])
        want = np.maximum(drive.gnss.sd_ned_m[inside, 0], drive.gnss.sd_ned_m[inside, 1])
        assert np.max(np.abs(sd - want)) < 0.0011  # hAcc: 1 mm (NAV-PVT), 0.1 mm (HPPOSLLH)


def test_keep_fix_leaves_outages(drives_dir):
    drive = load_drive(drives_dir / "wid_trial02")
    keep = ~((drive.gnss.t_s >= 30) & (drive.gnss.t_s < 60))
    *_, fixes = _parse(drive_stream(drive, keep_fix=keep))
    assert len(fixes) == keep.sum()


def test_command_line_tool_writes_a_readable_recording(drives_dir, tmp_path):
    out = tmp_path / "w.orec"
    r = subprocess.run([sys.executable, str(REPO / "tools" / "drive_to_recording.py"), str(drives_dir / "wid_trial02"),
                        "-o", str(out), "--outage", "20:40"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    stats = ReadStats()
    recs = list(read_recording(out, stats))
    assert stats.torn_tail == 0 and stats.corrupt == 0 and recs[0].source == "note"
    assert "IMU frames" in r.stdout


def test_no_velocity_is_made_from_a_withheld_position(drives_dir):
    """WID drives publish no velocity: the stream makes it from the positions, from the fixes it
    sends only. At an outage's edges the difference is one-sided (its sAcc says so), never with a
    position the box does not get: corrupting the withheld positions changes no fix that is sent."""
    import dataclasses

    from odonetd.io.drive_stream import drive_fixes

    drive = load_drive(drives_dir / "wid_trial02")
    g = drive.gnss
    assert not np.isfinite(g.v_n).any()
    t0 = g.t_s[0]
    outage = (g.t_s >= t0 + 40.0) & (g.t_s < t0 + 70.0)
    keep = ~outage
    moved = dataclasses.replace(g, lat_deg=np.where(outage, g.lat_deg + 30.0 / 111_000.0, g.lat_deg))
    sent = drive_fixes(g, 0.0, keep)
    sent_moved = drive_fixes(moved, 0.0, keep)
    assert len(sent) == keep.sum()
    assert all(np.array_equal(a.v_n, b.v_n) and np.array_equal(a.sd_ned_m, b.sd_ned_m) for a, b in zip(sent, sent_moved))
    # the last fix before the outage and the first after: one-sided, their sAcc larger than a central one's
    i_before = int(np.flatnonzero(keep[: np.argmax(outage)])[-1])
    before, after = sent[i_before], sent[i_before + 1]
    assert after.t_s - before.t_s > 29.0
    central = [f.sd_v_mps for f in sent[i_before - 20 : i_before - 5]]
    assert before.sd_v_mps > max(central) and after.sd_v_mps > max(central)
    all_fixes = drive_fixes(g, 0.0)
    assert not np.array_equal(all_fixes[i_before].v_n, before.v_n)  # with every fix it was a central difference
