"""Each real drive of ../shared/data/drives replayed through the daemon's pipeline as a new box
would run it: the drive converted into the bytes of the two serial ports, the real firmware and UBX
parsers, time sync, the shipped OdoNet model, the navigation filter, onto python-can's virtual bus;
the frames are read off the bus, decoded with cantools and the DBC, and the speed compared with
speed_ref.csv.

The box starts from nothing: the shipped configuration's navigation settings, no state saved, the
mounting unknown (found while driving, odonetd.nav.mount_search), lever arms zero. What a user needs
after the drive's first minute, with GNSS available the whole time:
- the bus speed RMSE within 0.30 m/s of the reference, where the reference is a car's speed: the
  samples that are GNSS jumps (WID's speed_ref is made from RTK positions that jump, also while
  parked; ../shared/data/README.md) are left out by the training label's spike test
  (odonetlab.evaluation.experiments.checked_truth), and at least 85 % of the frames must remain;
  the RMSE against the reference as it is is reported beside it;
- at least 90 % of the valid frames flagged GNSS-aided (the filter uses the good fixes);
- the mounting status fine within 3 minutes of driving where the drive lasts that long.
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
from odonetd.recorder import Record
from odonetlab.evaluation.experiments import checked_truth

from daemon_helpers import with_model

DBC = Path(__file__).resolve().parents[2] / "firmware_protocol" / "odonetd.dbc"
SETTLE_S = 60.0
# Drives on which the box from nothing misses a target today (docs/results.md has the figures):
# expected failures, listed by name so that a fix shows as XPASS.
KNOWN_MISSES = {
}  # fmt: skip
RESULTS: dict[str, dict] = {}


def drive_config(drive, model, channel: str):
    nav = {"imu": {"sample_convention": "average"}}  # as the shipped configuration: the firmware's convention
    return config_from_mapping(with_model({"nav": nav, "output": {"interface": "virtual", "channel": channel}}, *model))


def replay_drive_onto_virtual_bus(drive, model):
    """-> (list of (drive time of the frame, cantools-decoded ODONETD_SPEED signals), the core, GPS time of drive time 0)."""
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
    return [(t - gps0, sig) for t, sig in zip(sent_t, got)], core, gps0


DRIVES_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "drives"
DRIVE_NAMES = sorted(p.parent.name for p in DRIVES_DIR.glob("*/imu.csv")) or ["(no drives)"]


@pytest.mark.parametrize("name", DRIVE_NAMES)
def test_drive_through_the_daemon_matches_speed_ref(name, drives_dir, shipped_model, request):
    if name in KNOWN_MISSES:
        request.applymarker(pytest.mark.xfail(reason=KNOWN_MISSES[name], strict=False))
    path = drives_dir / name
    if not path.is_dir():
        pytest.skip(f"no drive {name} in {drives_dir}")
    drive = load_drive(path)
    frames, core, gps0 = replay_drive_onto_virtual_bus(drive, shipped_model)
    na = -327.68  # SPEED_Speed raw -32768 ("not available") decoded without choices
    t0 = drive.t_span_s[0]
    late = [(t, s) for t, s in frames if t >= t0 + SETTLE_S]
    assert core.input_errors() == 0 and core.nav_restarts == 0
    if drive.t_span_s[1] - t0 < SETTLE_S + 10.0:
        print(f"\n{drive.name}: {drive.t_span_s[1] - t0:.0f} s long, not scored after the first minute")
        return
    valid = [(t, s["SPEED_Speed"], s["SPEED_GnssAided"]) for t, s in late if s["SPEED_Valid"] == 1 and s["SPEED_Speed"] > na]
    assert valid, f"{name}: no valid speed frame after the first {SETTLE_S:.0f} s"
    t, v, aided = np.array(valid).T
    ref = drive.speed_ref.at(t)
    err_as_is = (v - ref)[np.isfinite(ref)]
    checked = checked_truth(drive.speed_ref.t_s, drive.speed_ref.speed_mps, t)
    err = (v - checked)[np.isfinite(checked)]
    ms = {k: round(x - gps0 - t0, 1) for k, x in core.nav.milestones.items()}  # s from the drive's start
    RESULTS[drive.name] = r = {
        "frames_after_first_min": len(late), "valid": len(valid),
        "valid_share": round(len(valid) / max(len(late), 1), 3),
        "gnss_aided_share": round(float(np.mean(aided)), 3),
        "rmse_mps": round(float(np.sqrt(np.mean(err**2))), 3),
        "checked_share": round(err.size / max(err_as_is.size, 1), 3),
        "rmse_reference_as_is_mps": round(float(np.sqrt(np.mean(err_as_is**2))), 3),
        "median_abs_mps": round(float(np.median(np.abs(err))), 3),
        "input_errors": core.input_errors(), "nav_restarts": core.nav_restarts,
        "mounting_status": core.nav.solution.mounting_status if core.nav.solution else "none",
        "milestones_s": ms,
    }
    print(f"\n{drive.name}: {json.dumps(r)}")
    assert core.input_errors() == 0 and core.nav_restarts == 0
    assert r["valid_share"] > 0.95, r
    assert r["gnss_aided_share"] >= 0.90, r
    assert r["checked_share"] >= 0.85, r
    assert r["rmse_mps"] <= 0.30, r
    if "heading" in ms and drive.t_span_s[1] - (drive.t_span_s[0] + ms["heading"]) > 180.0:
        assert "mounting_fine" in ms and ms["mounting_fine"] - ms["heading"] <= 180.0, r
