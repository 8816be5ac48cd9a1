"""A host stall of the running daemon: ``odonetd run`` stopped with SIGSTOP and continued with
SIGCONT while a drive is written in real time onto its two ptys.

The serial driver keeps what arrives meanwhile; when the daemon runs again it reads the stall's
input in one burst, whose firmware clock and frame sequence continue. :func:`run_host_stall`
returns the daemon's counters at the end, its time state before the stall, the recording's
bytes per port against those written, and the summary line of ``odonetd replay`` of the recording.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from odonetlab.faults.daemon_proc import Feeder, NotifyListener, read_metrics, reap, start_daemon, write_config
from odonetlab.faults.inputs import RX0_S
from odonetlab.faults.serial_proxy import open_pty

from odonetd.recorder import ReadStats, read_recording


@dataclass
class StallResult:
    stall_s: float
    exit_status: int | None = None
    before: dict = field(default_factory=dict)  # the metrics file just before the SIGSTOP
    metrics: dict = field(default_factory=dict)  # the metrics file after the stop
    written: dict = field(default_factory=dict)  # bytes written per port
    recorded: dict = field(default_factory=dict)  # bytes in the recording per port
    read_stats: ReadStats | None = None
    replay_rc: int | None = None
    replay_out: str = ""
    log_tail: str = ""

    @property
    def counters(self) -> dict:
        return self.metrics.get("counters", {})

    def lost_bytes(self) -> dict[str, int]:
        """Per port: bytes written that are not in the recording, in order (0 when identical)."""
        out = {}
        for src, data in self.written.items():
            rec = self.recorded.get(src, b"")
            out[src] = 0 if rec == data else max(len(data) - len(rec), 1)
        return out


def run_host_stall(workdir: Path, model, records, *, feed_s: float = 18.0, stall_at_s: float = 9.0,
                   stall_s: float = 2.0) -> StallResult:
    workdir = Path(workdir)
    records = [r for r in records if r.t_rx - RX0_S <= feed_s]
    imu_m, imu_s, imu_path = open_pty()
    gnss_m, gnss_s, gnss_path = open_pty()
    cfg = write_config(workdir, model, imu_path, gnss_path, persistence={"save_period_s": 60.0},
                       health={"metrics_period_s": 0.2})
    notify = NotifyListener(workdir / "notify.sock")
    d = start_daemon(cfg, notify.path, watchdog_usec=5_000_000, log_path=workdir / "daemon.log", cwd=workdir)
    res = StallResult(stall_s)
    feeder = None
    try:
        if notify.wait_for("READY=1", 60) is None:
            raise RuntimeError(f"no READY=1 within 60 s (daemon exit {d.poll()})")
        feeder = Feeder(records, {"imu": imu_m, "gnss": gnss_m}).start()
        time.sleep(stall_at_s)
        res.before = read_metrics(workdir / "metrics.json") or {}
        os.kill(d.pid, signal.SIGSTOP)
        time.sleep(stall_s)
        os.kill(d.pid, signal.SIGCONT)
        feeder.done.wait(feed_s + 10)
        if feeder.errors:
            raise RuntimeError(f"feeder: {feeder.errors}")
        time.sleep(1.0)
        d.send_signal(signal.SIGTERM)
        res.exit_status = d.wait(timeout=30)
    finally:
        reap(d, feeder)
        notify.close()
        for fd in (imu_m, imu_s, gnss_m, gnss_s):
            os.close(fd)
        res.log_tail = (workdir / "daemon.log").read_text(errors="replace")[-3000:] if (workdir / "daemon.log").exists() else ""
    res.metrics = read_metrics(workdir / "metrics.json") or {}
    res.written = {src: bytes(feeder.log.data[src]) for src in ("imu", "gnss")}
    stats = ReadStats()
    got = {"imu": bytearray(), "gnss": bytearray()}
    for r in read_recording(workdir / "rec", stats):
        if r.source in got:
            got[r.source] += r.payload
    res.recorded = {k: bytes(v) for k, v in got.items()}
    res.read_stats = stats
    out = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(workdir / "rec"), "--config", str(cfg)],
                         capture_output=True, text=True, timeout=120)
    res.replay_rc, res.replay_out = out.returncode, out.stdout + out.stderr
    return res


__all__ = ["StallResult", "run_host_stall"]
