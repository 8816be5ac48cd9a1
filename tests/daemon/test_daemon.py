"""``odonetd run`` as systemd runs it: a subprocess on real ptys, with a real NOTIFY_SOCKET.

READY=1 once the model is loaded and both inputs are open, WATCHDOG=1 from the processing loop,
SIGTERM -> STOPPING=1, state saved, recording flushed, exit 0; the recording it made replays
through ``odonetd replay`` to the same frames, bit for bit, as the daemon sent live. A missing
model refuses the start with one line.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import yaml

from firmware_protocol import can_frames as cf
from odonetd.persist import load_state
from odonetd.recorder import read_recording
from odonetd.speed.labels import load_store

from daemon_helpers import FEEDER, make_pty, with_model, write_schedule

REPO = Path(__file__).resolve().parents[2]

def daemon_config(tmp_path: Path, tiny_model, imu_port: str, gnss_port: str, **extra) -> Path:
    from odonetd.io.demo import ANTENNA_FROM_IMU_V, IMU_FROM_AXLE_V, MOUNTING_DEG

    m = {
        "inputs": {"imu": {"port": imu_port, "idle_reopen_s": 0.0}, "gnss": {"port": gnss_port, "idle_reopen_s": 0.0}},
        "output": {"interface": "candump-log", "log_path": str(tmp_path / "can.log"), "channel": "can0"},
        "recorder": {"enabled": True, "directory": str(tmp_path / "rec"), "flush_period_s": 0.2},
        "persistence": {"state_file": str(tmp_path / "state.json"), "save_period_s": 2.0},
        "health": {"metrics_file": str(tmp_path / "metrics.json"), "metrics_period_s": 0.2},
        "speed": {"pseudo_odo_sd_mps": 3.0},
        "nav": {"imu": {"sample_convention": "average"},
                "lever_arms": {"gnss_antenna_v_m": list(ANTENNA_FROM_IMU_V),
                               "wheel_point_v_m": [-x for x in IMU_FROM_AXLE_V]},
                "mounting": {"euler_deg": list(MOUNTING_DEG), "status": "fine"}},
    }
    for k, v in extra.items():
        m.setdefault(k, {}).update(v)
    p = tmp_path / "odonetd.yaml"
    p.write_text(yaml.safe_dump(with_model(m, *tiny_model)))
    return p


def schedule(rec_path: Path, seconds: float) -> list[tuple[float, str, bytes]]:
    recs = [r for r in read_recording(rec_path) if r.source != "note"]
    t0 = recs[0].t_rx
    return [(r.t_rx - t0, r.source, r.payload) for r in recs if r.t_rx - t0 <= seconds]


class NotifyListener:
    """systemd's end of NOTIFY_SOCKET: receives and timestamps every datagram in a thread."""

    def __init__(self, path: Path) -> None:
        import threading

        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                self.got.append((time.monotonic(), self.sock.recv(4096).decode()))
            except socket.timeout:
                pass

    def wait_for(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in g for _, g in list(self.got)):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        self.sock.close()


def test_daemon_lifecycle_notify_watchdog_sigterm_and_replay(tmp_path, tiny_model, sim_drive):
    imu_m, imu_name = make_pty()
    gnss_m, gnss_name = make_pty()
    labels = {"enabled": True, "directory": str(tmp_path / "labels"), "chunk_s": 2.0, "dtype": "float32"}
    cfg = daemon_config(tmp_path, tiny_model, imu_name, gnss_name, speed={"label_store": labels})
    notify = NotifyListener(tmp_path / "notify.sock")
    env = dict(os.environ, NOTIFY_SOCKET=str(notify.path), WATCHDOG_USEC="1000000")
    sched_file = tmp_path / "sched.pkl"
    # the filter is GNSS-aided from ~15 s; the IMU falls silent for 1 s at 9 s, so that the live
    # daemon's tick sends 'not available' frames at moments of its own clock
    sched = [r for r in schedule(sim_drive[1], 22.0) if not (r[1] == "imu" and 9.0 <= r[0] < 10.0)]
    write_schedule(sched_file, sched)
    d = subprocess.Popen([sys.executable, "-m", "odonetd", "run", "--config", str(cfg)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        assert notify.wait_for("READY=1", 30), (notify.got, d.poll())
        ready = [g for _, g in notify.got if "READY=1" in g][0]
        assert "STATUS=running" in ready and "degraded" not in ready
        feeder = subprocess.run([sys.executable, "-c", FEEDER, str(sched_file), str(imu_m), str(gnss_m)],
                                pass_fds=(imu_m, gnss_m), timeout=60)
        assert feeder.returncode == 0
        time.sleep(0.5)
        status = subprocess.run([sys.executable, "-m", "odonetd", "status", "--metrics", str(tmp_path / "metrics.json")],
                                capture_output=True, text=True, timeout=30)
        assert status.returncode == 0 and "time synced" in status.stdout, status.stdout + status.stderr
        live_labels = json.loads((tmp_path / "metrics.json").read_text())["labels"]
        assert live_labels["chunks_written"] >= 1, live_labels  # written while running, in the worker thread
        d.send_signal(signal.SIGTERM)
        out, _ = d.communicate(timeout=20)
    finally:
        if d.poll() is None:
            d.kill()
        os.close(imu_m)
        os.close(gnss_m)
    assert d.returncode == 0, out
    time.sleep(0.2)
    notify.close()
    msgs = [g for _, g in notify.got]
    pings = [t for t, g in notify.got if g == "WATCHDOG=1"]
    assert len(pings) >= 30  # every 0.5 s over ~23 s
    assert max(b - a for a, b in zip(pings, pings[1:])) < 1.0
    assert any("STOPPING=1" in g for g in msgs)
    # state saved on stop
    st = load_state(tmp_path / "state.json")
    assert st.state["mounting_status"] in ("none", "coarse", "fine")
    # the live frames
    live = [m for m in can.LogReader(str(tmp_path / "can.log"))]
    speed_id = cf.frame_ids()["ODONETD_SPEED"]
    live_speed = [m for m in live if m.arbitration_id == speed_id]
    assert len(live_speed) > 500
    valid = [cf.decode_speed(bytes(m.data)) for m in live_speed]
    assert sum(f.valid for f in valid) > 300
    assert sum(f.speed_mps is None for f in valid[:-60]) >= 20  # the IMU's silence, before the end
    # the recording replays through the same core to the same frames, those of the IMU's silence
    # included (up to the last input, after which the live daemon's timeout frames depend on when it
    # was stopped)
    rep = tmp_path / "replay.log"
    r = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(tmp_path / "rec"), "--config", str(cfg),
                        "--out", str(rep)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    replayed = list(can.LogReader(str(rep)))
    n = min(len(live), len(replayed)) - 60
    assert n > 500
    key = lambda m: (m.timestamp, m.arbitration_id, bytes(m.data))  # noqa: E731
    assert [key(m) for m in live[:n]] == [key(m) for m in replayed[:n]]
    # the label store: the live daemon's samples are those the replay of its recording harvests
    live_store = load_store(tmp_path / "labels")
    assert len(live_store) > 100 and not live_store.skipped_files
    r = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(tmp_path / "rec"), "--config", str(cfg),
                        "--labels", str(tmp_path / "labels-replay")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    rep_store = load_store(tmp_path / "labels-replay")
    m = min(len(live_store), len(rep_store)) - 50
    assert m > 50
    assert np.array_equal(live_store.t_s[:m], rep_store.t_s[:m])
    assert np.array_equal(live_store.x[:m], rep_store.x[:m]) and np.array_equal(live_store.label_mps[:m], rep_store.label_mps[:m])


def test_daemon_refuses_to_start_without_its_model(tmp_path, tiny_model):
    cfg = daemon_config(tmp_path, (tmp_path / "missing.onnx", tiny_model[1]), "/dev/null", "/dev/null")
    r = subprocess.run([sys.executable, "-m", "odonetd", "run", "--config", str(cfg)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if "model" in ln]
    assert lines and "missing.onnx" in lines[-1] and "not found" in lines[-1]


def test_daemon_refuses_a_config_writable_by_others(tmp_path, tiny_model):
    cfg = daemon_config(tmp_path, tiny_model, "/dev/null", "/dev/null")
    os.chmod(cfg, 0o666)
    r = subprocess.run([sys.executable, "-m", "odonetd", "run", "--config", str(cfg)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and "writable by any user" in r.stderr


def test_once_started_the_daemon_leaves_its_start_up_objects_out_of_the_collections():
    """settle_heap (run_daemon, before the loop starts): what exists then is collected or frozen, so
    a full collection while running scans only what the processing made since."""
    import gc

    from odonetd.daemon import settle_heap

    before = len(gc.get_objects())
    try:
        settle_heap()
        assert gc.get_freeze_count() >= 0.9 * before
        assert len(gc.get_objects()) < 0.01 * before  # what a full collection still scans
    finally:
        gc.unfreeze()


LAZY_IMPORT_PROBE = r"""
import sys
from odonetd.config import config_from_mapping
from odonetd.core import ProcessingCore, load_model
from odonetd.recorder import read_recording
import yaml
cfg = config_from_mapping(yaml.safe_load(sys.argv[1]))
core = ProcessingCore(cfg, load_model(cfg))
before = set(sys.modules)
for r in read_recording(sys.argv[2]):
    if r.source != "note":
        core.feed(r.source, r.payload, r.t_rx)
        core.tick(r.t_rx)
print(core.wheel_line.counters.columns, core.wheel_line.counters.k_columns, sorted(set(sys.modules) - before))
"""


def test_a_started_core_imports_nothing_while_it_processes_a_drive(tiny_model, sim_drive):
    """Every module the processing uses is imported when the core is built: numpy loads some of its
    own (numpy.fft, numpy.ma) on first use, which mid-drive would stall the sample of the first
    spectrum or k evidence by tens of milliseconds. A fresh process, the demo drive's recording."""
    m = with_model({"nav": {"imu": {"sample_convention": "average"}}}, *tiny_model)
    out = subprocess.run([sys.executable, "-c", LAZY_IMPORT_PROBE, yaml.safe_dump(m), str(sim_drive[1])],
                         capture_output=True, text=True, timeout=300, check=True).stdout.split(" ", 2)  # fmt: skip
    columns, k_columns, new_modules = int(out[0]), int(out[1]), out[2].strip()
    assert columns > 0 and k_columns > 0  # the wheel line's spectra and its k evidence ran
    assert new_modules == "[]"
