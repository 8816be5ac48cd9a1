"""A 2 s host stall of the running daemon: ``odonetd run`` stopped with SIGSTOP for 2 s and
continued with SIGCONT while a simulated drive is written in real time onto its two ptys.

The serial driver keeps what arrives meanwhile; when the daemon runs again it reads those 2 s
in one burst. Its firmware clock and frame sequence continue, so it must be taken for a stall,
not for a firmware reset: no time re-basing, no restart of the navigation filter (before the
timekeeping used the firmware's own evidence, the burst's first sample was a ``time.fw_reset``
and the filter restarted). Nothing that was written is lost: the recording holds exactly the
bytes written to each port, and replays through ``odonetd replay`` without a restart either.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from faults.daemon_proc import Feeder, NotifyListener, read_metrics, start_daemon, write_config
from faults.inputs import RX0_S
from faults.serial_proxy import open_pty

from odonetd.recorder import ReadStats, read_recording

FEED_S = 18.0  # drive time fed: the filter is running on PPS time well before the stall
STALL_AT_S = 9.0  # feeder time of the SIGSTOP
STALL_S = 2.0


def test_sigstop_for_2_s_is_a_stall_not_a_reset_and_loses_nothing(tmp_path, standin, base_drive):
    records = [r for r in base_drive[2] if r.t_rx - RX0_S <= FEED_S]
    imu_m, imu_s, imu_path = open_pty()
    gnss_m, gnss_s, gnss_path = open_pty()
    cfg = write_config(tmp_path, standin, imu_path, gnss_path, persistence={"save_period_s": 60.0},
                       health={"metrics_period_s": 0.2})
    notify = NotifyListener(tmp_path / "notify.sock")
    d = start_daemon(cfg, notify.path, watchdog_usec=5_000_000, log_path=tmp_path / "daemon.log", cwd=tmp_path)
    feeder = None
    try:
        assert notify.wait_for("READY=1", 60), (d.poll(), (tmp_path / "daemon.log").read_text()[-2000:])
        feeder = Feeder(records, {"imu": imu_m, "gnss": gnss_m}).start()
        time.sleep(STALL_AT_S)
        before = read_metrics(tmp_path / "metrics.json") or {}
        os.kill(d.pid, signal.SIGSTOP)
        time.sleep(STALL_S)
        os.kill(d.pid, signal.SIGCONT)
        assert feeder.done.wait(FEED_S + 10) and not feeder.errors, feeder.errors
        time.sleep(1.0)
        d.send_signal(signal.SIGTERM)
        assert d.wait(timeout=30) == 0, (tmp_path / "daemon.log").read_text()[-3000:]
    finally:
        if feeder is not None:
            feeder.stop()
        if d.poll() is None:
            d.kill()
            d.wait()
        notify.close()
        for fd in (imu_m, imu_s, gnss_m, gnss_s):
            os.close(fd)
    m = read_metrics(tmp_path / "metrics.json")
    c = m["counters"]
    figures = {k: c.get(k, 0) for k in ("time.host_stalls", "time.fw_resets", "time.pps_jumps", "time.pps_paired_by_fit",
                                       "time.pps_late", "time.pvt_late", "time.gnss_label_rejected", "nav.restarts",
                                       "out.speed_frames", "out.speed_not_available", "core.exceptions")}
    print("\nhost stall of 2 s:", figures, "time state", m["time_state"])
    assert before.get("time_state") == "synced" and before.get("nav_running"), before.get("time_state")
    assert c.get("time.host_stalls", 0) >= 1  # it was seen, as a stall
    assert c.get("time.fw_resets", 0) == 0 and c.get("time.fw_reset", 0) == 0 and c.get("time.pps_jump", 0) == 0
    assert m["nav_restarts"] == 0 and c.get("nav.restarts", 0) == 0
    assert m["time_state"] == "synced" and c.get("core.exceptions", 0) == 0
    # every byte written to the ports is in the recording, in order
    stats = ReadStats()
    got = {"imu": bytearray(), "gnss": bytearray()}
    for r in read_recording(tmp_path / "rec", stats):
        if r.source in got:
            got[r.source] += r.payload
    assert stats.corrupt == 0 and stats.torn_tail == 0 and not stats.bad_files
    for src in ("imu", "gnss"):
        assert bytes(got[src]) == bytes(feeder.log.data[src]), (src, len(got[src]), len(feeder.log.data[src]))
    out = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(tmp_path / "rec"), "--config", str(cfg)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "nav restarts 0" in out.stdout, out.stdout
