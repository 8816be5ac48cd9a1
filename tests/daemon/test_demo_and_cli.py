"""The README's first command (``odonetd demo``) and the replay / status commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import can

from odonetd.config import config_from_mapping
from odonetd.daemon import Daemon
from odonetd.io.notify import SystemdNotifier
from odonetd.persist import save_state

from daemon_helpers import with_model

REPO = Path(__file__).resolve().parents[2]


def _odonetd(*args, env=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "odonetd", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, env=env)


def test_demo_runs_the_pipeline_and_ends_by_itself(tmp_path, shipped_model):
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    r = _odonetd("demo", env=env, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert lines[0].startswith("odonetd demo: a ") and "virtual CAN bus" in lines[0]
    rows = [ln for ln in lines if ln[:7].strip().replace(".", "").isdigit()]
    assert len(rows) > 40  # one line every 2 s of the two-minute drive
    summary = next(ln for ln in lines if "failed their CRC" in ln)
    assert " 0 failed their CRC" in summary
    rmse = float(summary.split("RMSE ")[1].split(" ")[0])
    rmse_outage = float(summary.split("m/s overall, ")[1].split(" ")[0])
    # 2026-12-18, demo drive v4: 0.11 m/s overall, 0.08 in the 30 s GNSS outage (the dropout 0.5 model: 0.14 / 0.19)
    assert rmse < 1.0 and rmse_outage < 1.0, summary
    # the drive's wheel line (k = 0.55) is learned while GNSS is there and measures in the outage,
    # where the status frames then say the filter is aided by a speed from the IMU, not dead
    # reckoning. Before its first measurement the outage may be dead-reckoned: the network, trained
    # on real cars, reads this simulated IMU more than odometer.outage_refuse_above_mps off before
    # the outage and is refused
    wl = lines[-1]
    assert wl.startswith("Wheel-rotation line") and "learned with GNSS" in wl, wl
    assert abs(float(wl.split("k = ")[2].split(" ")[0]) - 0.55) <= 0.01, wl
    assert int(wl.split("GNSS, ")[1].split(" ")[0]) >= 3, wl
    in_outage = [ln.split() for ln in rows if 78.0 <= float(ln.split()[0]) < 105.0]  # (GNSS times out first)
    aided = [r[-1] == "pseudo_odo" for r in in_outage]
    assert in_outage and aided[-1] and sum(aided) >= len(aided) // 2, in_outage
    assert all(aided[aided.index(True):]), in_outage  # once the line measures, it measures to the end
    # the generated drive was cached: a second run reuses it
    assert any((tmp_path / "cache" / "odonetd").glob("demo-*/demo.orec"))


def test_replay_command_to_a_log_and_to_a_virtual_bus(tmp_path, tiny_model, sim_drive):
    import yaml

    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(with_model({"nav": {"mounting": {"status": "fine"}}}, *tiny_model)))
    # the first quarter of the recording, cut in the middle of a record (a power cut mid-write)
    data = sim_drive[1].read_bytes()
    torn = tmp_path / "torn.orec"
    torn.write_bytes(data[: len(data) // 4 - 7])
    out = tmp_path / "out.log"
    a = _odonetd("replay", str(torn), "--config", str(cfg), "--out", str(out))
    assert a.returncode == 0, a.stderr
    assert "replayed" in a.stdout and "torn 1, corrupt 0" in a.stdout
    frames = list(can.LogReader(str(out)))
    assert len(frames) > 1000
    b = _odonetd("replay", str(torn), "--config", str(cfg), "--interface", "virtual", "--channel", "x", "--print")
    assert b.returncode == 0, b.stderr
    printed = [ln for ln in b.stdout.splitlines() if " speed " in ln]
    assert len(printed) == sum(1 for f in frames if f.arbitration_id == 0x2A0)
    missing = _odonetd("replay", str(tmp_path / "nothing.orec"), "--config", str(cfg))
    assert missing.returncode == 1 and "no such recording" in missing.stderr


def test_status_command_without_a_daemon(tmp_path):
    r = _odonetd("status", "--metrics", str(tmp_path / "none.json"))
    assert r.returncode == 1 and "no metrics file" in r.stderr


def test_daemon_starts_from_its_saved_state_and_ignores_a_corrupt_one(tmp_path, tiny_model):
    from odonetd.nav.navigator import Navigator

    state = tmp_path / "state.json"
    cfg = config_from_mapping(with_model({"persistence": {"state_file": str(state)},
                                          "output": {"interface": "virtual", "channel": "s"},
                                          "recorder": {"enabled": False}}, *tiny_model))
    saved = Navigator(cfg.nav).persisted().to_dict()
    saved["gyro_bias_rad_s"] = [0.001, -0.002, 0.003]
    save_state(state, saved, 1.0)
    d = Daemon(cfg, notifier=SystemdNotifier(environ={}))
    d.prepare()
    assert d.core.persisted_state().gyro_bias_rad_s == (0.001, -0.002, 0.003)
    state.write_text(state.read_text()[:40])  # half-written
    d2 = Daemon(cfg, notifier=SystemdNotifier(environ={}))
    d2.prepare()  # no crash: refused with a message, defaults used
    assert d2.health.get("persist.load_refused") == 1
    assert d2.core.persisted_state().gyro_bias_rad_s == (0.0, 0.0, 0.0)
    d.output.close()
    d2.output.close()
