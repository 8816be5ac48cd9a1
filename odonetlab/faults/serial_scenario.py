"""The serial-fault session: the real daemon on two fault proxies, one fault class after another.

``odonetd run`` (a subprocess) reads the IMU and GNSS ports through two
:class:`~faults.serial_proxy.SerialFaultProxy` (one per port); the simulated drive is written
into them in real time. After a warm-up, each fault class is applied to both ports for
``fault_s`` seconds, then ``clean_s`` seconds without fault (longer after the unplug, whose
recovery takes longer: each fault starts from a recovered filter). The daemon's metrics file is read
at each boundary (its counters per class), and its CAN output (a candump log, frames stamped
with navigation time = drive time) is decoded afterwards:

- ``frames_hz``: speed frames per second during the fault (the daemon keeps producing output);
- ``flagged``: the fault is visible on the bus during the window (status ``input_errors``
  rising, speed frames not available / degraded, ``imu_stale`` / ``gnss_stale``);
- ``recovered_s``: from the end of the fault until the speed frames are valid, not degraded
  and GNSS-aided again, and stay so for 1 s (:func:`faults.core_run.recovery_time`).

Used by tests/reliability/test_serial_faults.py and tools/reliability_report.py.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import can

from firmware_protocol import can_frames as cf
from odonetlab.faults.core_run import recovery_time
from odonetlab.faults.daemon_proc import Feeder, NotifyListener, read_metrics, reap, start_daemon, write_config
from odonetlab.faults.inputs import GPS0_S
from odonetlab.faults.serial_proxy import FaultSpec, SerialFaultProxy


@dataclass(frozen=True)
class SerialFault:
    name: str
    what: str  # for the report: the rate
    spec: FaultSpec | None  # None: unplug / replug
    counters: tuple[str, ...]  # daemon counters (summed) that must rise during the fault
    clean_s: float | None = None  # time without fault after it (None: the session's clean_s)


FAULTS = (
    SerialFault("drop", "0.2 % of bytes dropped", FaultSpec(drop=0.002),
                ("imu.link.bad_checksum", "imu.link.bad_length", "imu.link.sequence_gap", "gnss.ubx.bad_checksum",
                 "gnss.ubx.bad_length")),
    SerialFault("duplicate", "0.2 % of bytes sent twice", FaultSpec(dup=0.002),
                ("imu.link.bad_checksum", "imu.link.bad_length", "gnss.ubx.bad_checksum", "gnss.ubx.bad_length")),
    SerialFault("bit-flip", "0.2 % of bytes with one bit flipped", FaultSpec(flip=0.002),
                ("imu.link.bad_checksum", "imu.link.bad_length", "gnss.ubx.bad_checksum", "gnss.ubx.bad_length")),
    SerialFault("delay", "2 % of writes stall the line 0.35 s", FaultSpec(delay=0.02, delay_s=0.35),
                ("out.speed_not_available",)),
    # the filter needs 6-7 s after an unplug (RECOVERY_S in the test: 10 s): the next fault starts
    # only then, so that its recovery is its own
    SerialFault("close/reopen", "both ports unplugged, back after the fault", None,
                ("imu.port_losses", "gnss.port_losses"), clean_s=10.0),
    SerialFault("flood 10x", "every chunk sent 10 times (10x the byte rate)", FaultSpec(flood=10),
                ("imu.link.duplicate",)),
)


@dataclass
class FaultResult:
    fault: SerialFault
    t0: float
    t1: float
    counts: dict[str, int] = field(default_factory=dict)  # counter deltas over fault + clean window
    frames_hz: float = 0.0
    not_available: int = 0
    degraded: int = 0
    good_during: int = 0
    frames_during: int = 0
    input_errors_rise: int = 0
    stale_seen: bool = False
    recovered_s: float | None = None
    proxy: dict = field(default_factory=dict)

    @property
    def counted(self) -> int:
        return sum(self.counts.get(k, 0) for k in self.fault.counters)

    @property
    def flagged(self) -> bool:
        return bool(self.input_errors_rise > 0 or self.not_available > 0 or self.degraded > 0 or self.stale_seen)


@dataclass
class SessionResult:
    faults: list[FaultResult]
    exit_status: int | None
    stop_s: float | None
    daemon_log: str
    ready_s: float | None
    speed_frames: int
    warm_good: bool


def _counters(metrics_path: Path) -> dict[str, int]:
    m = read_metrics(metrics_path) or {}
    c = dict(m.get("counters", {}))
    return c


def run_session(workdir: Path, model, records, *, warmup_s: float = 14.0, fault_s: float = 2.5, clean_s: float = 3.5,
                faults=FAULTS, seed: int = 1, log=lambda *_: None) -> SessionResult:
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    imu = SerialFaultProxy(workdir / "ttyIMU", seed=seed, name="imu").start()
    gnss = SerialFaultProxy(workdir / "ttyGNSS", seed=seed + 1, name="gnss").start()
    cfg = write_config(workdir, model, str(imu.link), str(gnss.link), recorder={"enabled": False},
                       health={"metrics_period_s": 0.1})
    metrics = workdir / "metrics.json"
    notify = NotifyListener(workdir / "notify.sock")
    d = start_daemon(cfg, notify.path, watchdog_usec=2_000_000, log_path=workdir / "daemon.log", cwd=workdir)
    results: list[FaultResult] = []
    feeder = None
    rc = stop_s = ready_s = None
    t_start = time.monotonic()
    try:
        t_ready = notify.wait_for("READY=1", 60)
        if t_ready is None:
            raise RuntimeError(f"daemon not ready (exit {d.poll()}): {(workdir / 'daemon.log').read_text()[-1500:]}")
        ready_s = t_ready - t_start
        feeder = Feeder(records, {"imu": imu.send, "gnss": gnss.send}).start()
        t0 = records[0].t_rx if records else 0.0
        drive0 = min(r.t_rx for r in records if r.source in ("imu", "gnss")) - 1000.0  # drive time of the first byte

        def wait_until(t_drive: float) -> None:
            while feeder.started is None:
                time.sleep(0.005)
            while feeder.elapsed() + drive0 < t_drive:
                if d.poll() is not None:
                    raise RuntimeError(f"the daemon exited with {d.returncode}")
                time.sleep(0.01)

        t = warmup_s
        for f in faults:
            wait_until(t)
            before = _counters(metrics)
            log(f"serial fault {f.name} at {t:.1f} s")
            if f.spec is None:
                imu.unplug()
                gnss.unplug()
            else:
                imu.set_faults(f.spec)
                gnss.set_faults(f.spec)
            wait_until(t + fault_s)
            if f.spec is None:
                imu.replug()
                gnss.replug()
            else:
                imu.set_faults(FaultSpec())
                gnss.set_faults(FaultSpec())
            cs = f.clean_s if f.clean_s is not None else clean_s
            wait_until(t + fault_s + cs)
            after = _counters(metrics)
            res = FaultResult(f, t, t + fault_s)
            res.counts = {k: after.get(k, 0) - before.get(k, 0) for k in set(after) | set(before)
                          if after.get(k, 0) != before.get(k, 0)}
            res.proxy = {"imu": imu.stats.as_dict(), "gnss": gnss.stats.as_dict()}
            results.append(res)
            t += fault_s + cs
        feeder.stop()
        time.sleep(0.3)
        t_term = time.monotonic()
        d.send_signal(signal.SIGTERM)
        rc = d.wait(timeout=30)
        stop_s = time.monotonic() - t_term
    finally:
        reap(d, feeder)
        notify.close()
        imu.close()
        gnss.close()
    # -- the frames on the bus
    speeds, statuses = [], []
    ids = cf.frame_ids()
    for m in can.LogReader(str(workdir / "can.log")):
        t = m.timestamp - GPS0_S
        if m.arbitration_id == ids["ODONETD_SPEED"]:
            speeds.append((t, cf.decode_speed(bytes(m.data))))
        elif m.arbitration_id == ids["ODONETD_STATUS"]:
            statuses.append((t, cf.decode_status(bytes(m.data))))
    full = lambda s: bool(s.valid and not s.degraded and s.speed_mps is not None and s.gnss_aided)  # noqa: E731
    for r in results:
        during = [s for t, s in speeds if r.t0 <= t < r.t1]
        r.frames_during = len(during)
        r.frames_hz = len(during) / (r.t1 - r.t0)
        r.not_available = sum(1 for s in during if s.speed_mps is None)
        r.degraded = sum(1 for s in during if s.valid and s.degraded)
        r.good_during = sum(1 for s in during if full(s))
        st = [s for t, s in statuses if r.t0 - 1.0 <= t < r.t1 + 1.0]
        if st:
            r.input_errors_rise = st[-1].input_errors - st[0].input_errors
            r.stale_seen = any(s.imu_stale or s.gnss_stale for s in st)
        r.recovered_s = recovery_time(speeds, r.t1, hold_s=1.0, horizon_s=20.0, ok=full)
    warm = [s for t, s in speeds if warmup_s - 1.0 <= t < warmup_s]
    return SessionResult(results, rc, stop_s, (workdir / "daemon.log").read_text(errors="replace"), ready_s,
                         len(speeds), bool(warm) and all(full(s) for s in warm))
