"""``odonetd replay REC --track FILE``: the fused path as GPX 1.1 and as CSV, against the truth.

The demo's simulated drive (known truth: the GNSS antenna's path and the forward speed) replayed
through the core with the demo's installation and the shipped model.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from odonetd.gnss.ubx_fix import GPS_EPOCH
from odonetd.io.demo import OUTAGE_S, demo_config
from odonetd.io.replay import replay_to_output
from odonetd.io.track import GPX_NS, TPX_NS
from odonetd.recorder import read_recording

NS = {"g": GPX_NS, "x": TPX_NS}
REPO = Path(__file__).resolve().parents[2]


def _gps0(rec: Path) -> float:
    return next(json.loads(r.payload)["gps0_s"] for r in read_recording(rec) if r.source == "note")


def _gpx_points(path: Path) -> list[dict]:
    root = ET.parse(path).getroot()
    assert root.tag == f"{{{GPX_NS}}}gpx" and root.get("version") == "1.1"
    pts = []
    for seg_i, seg in enumerate(root.findall("g:trk/g:trkseg", NS)):
        for p in seg.findall("g:trkpt", NS):
            t = dt.datetime.strptime(p.find("g:time", NS).text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=dt.timezone.utc)
            pts.append({"seg": seg_i, "lat": float(p.get("lat")), "lon": float(p.get("lon")),
                        "h": float(p.find("g:ele", NS).text), "utc": t,
                        "speed": float(p.find("g:extensions/x:TrackPointExtension/x:speed", NS).text)})
    return pts


def test_the_track_follows_the_drive_as_gpx_and_as_csv(tmp_path, sim_drive, shipped_model):
    drive_dir, rec = sim_drive
    cfg = demo_config("track")
    gpx, csv_path = tmp_path / "drive.gpx", tmp_path / "drive.csv"
    summary = replay_to_output(cfg, rec, track=gpx)
    assert "track: " in summary and f"written to {gpx}" in summary, summary
    replay_to_output(cfg, rec, track=csv_path)
    pts = _gpx_points(gpx)
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert len(pts) == len(rows) > 400  # a point every 0.2 s of the aligned two minutes
    assert {p["seg"] for p in pts} == {0}
    gps0 = _gps0(rec)
    t_gps = np.array([float(r["t_gps_s"]) for r in rows])
    assert np.all(np.diff(t_gps) > 0.19) and np.all(np.diff(t_gps) < 0.21)
    for p, r in zip(pts, rows):  # the two files carry the same points
        assert abs(p["lat"] - float(r["lat_deg"])) < 1e-9 and abs(p["lon"] - float(r["lon_deg"])) < 1e-9
        gps = (p["utc"] - GPS_EPOCH).total_seconds() + 18  # UTC = GPS - leap seconds
        assert abs(gps - float(r["t_gps_s"])) <= 0.0011, (p, r)
        assert r["utc"] == p["utc"].strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"

    truth = np.genfromtxt(drive_dir / "gnss.csv", delimiter=",", names=True)
    ref = np.genfromtxt(drive_dir / "speed_ref.csv", delimiter=",", names=True)
    t = t_gps - gps0
    lat = np.radians(np.array([p["lat"] for p in pts]))
    lon = np.radians(np.array([p["lon"] for p in pts]))
    tlat = np.radians(np.interp(t, truth["t"], truth["lat"]))
    tlon = np.radians(np.interp(t, truth["t"], truth["lon"]))
    r_e = 6378137.0
    dist = np.hypot((lat - tlat) * r_e, (lon - tlon) * r_e * math.cos(float(lat[0])))  # m, IMU vs antenna
    in_outage = (t >= OUTAGE_S[0]) & (t < OUTAGE_S[1] + 2.0)
    assert np.max(dist[~in_outage]) < 1.5, np.max(dist[~in_outage])  # the antenna's lever arm is 0.68 m
    assert np.max(dist[in_outage]) < 20.0, np.max(dist[in_outage])
    speed = np.array([p["speed"] for p in pts])
    err = speed - np.interp(t, ref["t"], ref["speed"])
    assert np.median(np.abs(err[~in_outage])) < 0.2 and np.max(np.abs(err[~in_outage])) < 1.5
    h = np.array([p["h"] for p in pts])
    assert np.max(np.abs(h - np.interp(t, truth["t"], truth["h"]))) < 2.0
    assert {r["fusion_mode"] for r in rows} >= {"gnss_aided"}


def test_the_command_line_writes_a_track(tmp_path, sim_drive, tiny_model):
    import yaml

    from daemon_helpers import with_model

    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(with_model({"nav": {"mounting": {"status": "fine"}}}, *tiny_model)))
    data = sim_drive[1].read_bytes()
    part = tmp_path / "part.orec"
    part.write_bytes(data[: len(data) // 3])
    out = tmp_path / "t.csv"
    r = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(part), "--config", str(cfg), "--track",
                        str(out), "--track-every", "0"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 500 and f"track: {len(rows)} points" in r.stdout
    t = np.array([float(x["t_gps_s"]) for x in rows])
    assert np.allclose(np.diff(t), 0.02, atol=1e-3)  # every IMU sample at 50 Hz
    assert list(tmp_path.glob(".*.tmp")) == []
    bad = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(part), "--config", str(cfg), "--track",
                          str(tmp_path / "no" / "such" / "t.gpx")], capture_output=True, text=True, timeout=300,
                         cwd=REPO)
    assert bad.returncode == 1 and "track not written" in bad.stderr and "t.gpx" in bad.stderr
