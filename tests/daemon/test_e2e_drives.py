"""Issue 5 Must-show: each real drive of ../shared/data/drives replayed through the daemon's
pipeline (the drive converted into the bytes of the two serial ports, the real firmware and UBX
parsers, time sync, the shipped OdoNet model, the navigation filter) onto python-can's virtual
bus; the frames are read off the bus, decoded with cantools and the DBC, and the speed compared
with speed_ref.csv.

Each drive's IMU mounting is what a box would have persisted from earlier driving: the offline
estimate of odonetd.nav.mounting from that vehicle's drive, given as a 'coarse' mounting (the
filter refines it online). Lever arms are the publisher's where known (gnssimu), else zero.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from odonetd.config import config_from_mapping
from odonetd.core import ProcessingCore, load_model
from odonetd.data.drive import load_drive
from odonetd.io.can_output import CanOutput, OutFrame, PythonCanBackend
from odonetd.io.drive_stream import drive_stream
from odonetd.io.replay import replay_records
from odonetd.nav.mounting import estimate_mounting, gnss_velocity
from odonetd.recorder import Record

from daemon_helpers import with_model

DBC = Path(__file__).resolve().parents[2] / "firmware_protocol" / "odonetd.dbc"
LEVER_ARMS = {"gnssimu_drive0708a": {"gnss_antenna_v_m": [0.0, -0.05, 0.0]}}
RESULTS: dict[str, dict] = {}


def drive_config(drive, model, channel: str):
    v, _ = gnss_velocity(drive.gnss.t_s, drive.gnss.llh_rad, drive.gnss.v_n)
    est = estimate_mounting(drive.imu.t_s, drive.imu.omega_ib_b, drive.imu.f_ib_b, drive.gnss.t_s, v,
                            llh_gnss=drive.gnss.llh_rad)
    nav = {"imu": {"sample_convention": "average"},
           "mounting": {"euler_deg": np.degrees(est.euler_bv).tolist(), "status": "coarse"}}
    if drive.name in LEVER_ARMS:
        nav["lever_arms"] = LEVER_ARMS[drive.name]
    return config_from_mapping(with_model({"nav": nav, "output": {"interface": "virtual", "channel": channel}}, *model))


def replay_drive_onto_virtual_bus(drive, model):
    """-> list of (navigation time of the frame, cantools-decoded ODONETD_SPEED signals)."""
    channel = f"e2e-{uuid.uuid4().hex[:8]}"
    cfg = drive_config(drive, model, channel)
    core = ProcessingCore(cfg, load_model(cfg))
    out = CanOutput(PythonCanBackend("virtual", channel), health=core.health, max_age_s=1e9)
    reader = can.Bus(interface="virtual", channel=channel)
    db = cantools.database.load_file(str(DBC))
    speed_msg = db.get_message_by_name("ODONETD_SPEED")
    sent_t: list[float] = []
    got = []

    def sink(o):
        if isinstance(o, OutFrame):
            if o.can_id == speed_msg.frame_id:
                sent_t.append(o.t_s)
            out.submit(o)
            while (m := reader.recv(timeout=0)) is not None:
                if m.arbitration_id == speed_msg.frame_id:
                    got.append(db.decode_message(m.arbitration_id, m.data, decode_choices=False))

    assert out.open()
    stream = drive_stream(drive)
    gps0 = json.loads(stream[0].data)["gps0_s"]  # GPS time of drive time 0
    replay_records(core, (Record(r.source, r.t_rx, r.data) for r in stream), sink)
    out.close()
    reader.shutdown()
    assert len(got) == len(sent_t) == core.health.get("out.speed_frames")  # nothing lost on the bus
    return [(t - gps0, sig) for t, sig in zip(sent_t, got)], core


DRIVES_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "drives"
DRIVE_NAMES = sorted(p.parent.name for p in DRIVES_DIR.glob("*/imu.csv")) or ["(no drives)"]


@pytest.mark.parametrize("name", DRIVE_NAMES)
def test_drive_through_the_daemon_matches_speed_ref(name, drives_dir, shipped_model):
    path = drives_dir / name
    if not path.is_dir():
        pytest.skip(f"no drive {name} in {drives_dir}")
    drive = load_drive(path)
    frames, core = replay_drive_onto_virtual_bus(drive, shipped_model)
    na = -327.68  # SPEED_Speed raw -32768 ("not available") decoded without choices
    ok = [(t, s["SPEED_Speed"]) for t, s in frames
          if s["SPEED_Valid"] == 1 and s["SPEED_Degraded"] == 0 and s["SPEED_Speed"] > na]
    t, v = np.array(ok).T
    ref = drive.speed_ref.at(t)
    err = np.abs(v - ref)[np.isfinite(ref)]
    span = drive.t_span_s[1] - drive.t_span_s[0]
    RESULTS[drive.name] = r = {
        "frames": len(frames), "valid_not_degraded": len(ok),
        "coverage": round(float(len(ok) / (50 * span)), 3),
        "rmse_mps": round(float(np.sqrt(np.mean(err**2))), 3),
        "median_abs_mps": round(float(np.median(err)), 3),
        "p95_abs_mps": round(float(np.percentile(err, 95)), 3),
        "input_errors": core.input_errors(), "nav_restarts": core.nav_restarts,
    }
    print(f"\n{drive.name}: {json.dumps(r)}")
    assert core.input_errors() == 0 and core.nav_restarts == 0
    # frames are flagged degraded while the filter refuses usable fixes (core.gnss_disagree_s): on
    # the drives with jumpy RTK or a very noisy IMU that is a large share (measured 2026-12-13:
    # gnssimu_drive0708a 0.51, wid_trial06 0.57 of the drive valid and not degraded; others > 0.69)
    assert r["coverage"] > 0.4, r
    # Bounds from the measured figures (see the report) with a margin; WID06/07 carry RTK
    # position jumps, also in their speed_ref, which dominate their RMSE.
    assert r["median_abs_mps"] < 0.5 and r["rmse_mps"] < 1.5, r
