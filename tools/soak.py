"""Soak test: the daemon fed in real time for N minutes, CPU, memory, output rate and watchdog
recorded once a second.

    .venv/bin/python tools/soak.py                       # 10 minutes (about 11 with set-up)
    .venv/bin/python tools/soak.py --minutes 1 --json /tmp/soak.json

What runs: a simulated drive as long as the soak (a random plausible drive, consumer MEMS IMU,
RTK GNSS; :mod:`faults.inputs`) is written in real time onto two ptys, the IMU frames at 50 Hz
and the UBX NAV-PVT + NAV-HPPOSLLH at 5 Hz; ``odonetd run`` (a real subprocess, the stand-in
model, the recorder on) reads them and sends to python-can's ``virtual`` bus. Its
``NOTIFY_SOCKET`` is a datagram socket of this script, with ``WATCHDOG_USEC`` from the unit's
``WatchdogSec=`` (systemd/odonetd.service), so the watchdog pings are the daemon's real ones.

Once a second: the daemon's CPU time and resident memory (/proc/PID), its frame counters (from
its metrics file: ``out.speed_frames`` and the CAN output's ``can_sent``), the watchdog pings
received. The summary states and checks:

- memory: RSS growth between the end of the first minute and the end, bound ``--rss-growth-mib``
  (default 8 MiB), and its slope in MiB/h (a least-squares line through every sample of that
  span, so one late allocation does not read as a leak the way the end points can);
- output rate: speed frames per second in each minute; drift = largest minute's deviation from
  the configured 50 Hz, bound ``--rate-drift`` (default 1 %); the mean rate (a line through the
  frame counter over the same span) and its trend in Hz/h (a line through the per-minute rates:
  a rate that sinks as the run goes on, which the largest minute's deviation can miss);
- watchdog: the largest gap between pings and the number of gaps longer than WATCHDOG_USEC
  (each one a restart by systemd), bound 0;
- CPU: mean and 99th percentile of the per-second CPU percentage (of one core);
- the daemon stops on SIGTERM with exit status 0.

The summary is printed and written as JSON (``--json``, default build/reliability/soak.json),
which ``tools/reliability_report.py`` includes in its table. Exit status 0 when every bound held.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

from odonetlab.faults import inputs as fi
from odonetlab.faults.daemon_proc import Feeder, NotifyListener, proc_sample, read_metrics, reap, start_daemon, write_config
from odonetlab.faults.model import standin_model
from odonetlab.faults.serial_proxy import open_pty

REPO = Path(__file__).resolve().parents[1]

DEFAULT_JSON = REPO / "build" / "reliability" / "soak.json"


def unit_watchdog_usec(unit: Path = REPO / "systemd" / "odonetd.service") -> int:
    m = re.search(r"^WatchdogSec=(\d+)(ms|s|min)?\s*$", unit.read_text(), re.M)
    if not m:
        return 5_000_000
    mult = {"ms": 1_000, "s": 1_000_000, None: 1_000_000, "min": 60_000_000}[m.group(2)]
    return int(m.group(1)) * mult


def _fit_slope(t: list[float], y: list[float]) -> float:
    if len(t) < 2:
        return float("nan")
    tm = sum(t) / len(t)
    ym = sum(y) / len(y)
    den = sum((a - tm) ** 2 for a in t)
    return sum((a - tm) * (b - ym) for a, b in zip(t, y)) / den if den else float("nan")


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def soak(minutes: float, workdir: Path, *, rss_growth_mib: float, rate_drift: float, log=print) -> dict:
    duration = minutes * 60.0
    log(f"soak: simulating a {duration + 30:.0f} s drive ...")
    drive, _ = fi.simulate_drive(workdir / "drive", fi.long_scenario(duration + 30.0), seed=3)
    records = fi.records_of(drive)
    model = standin_model(workdir / "model")
    imu_m, imu_s, imu_path = open_pty()
    gnss_m, gnss_s, gnss_path = open_pty()
    cfg = write_config(workdir, model, imu_path, gnss_path,
                       output={"interface": "virtual", "channel": f"soak-{os.getpid()}"},
                       persistence={"save_period_s": 60.0}, health={"metrics_period_s": 0.25})
    wd_usec = unit_watchdog_usec()
    notify = NotifyListener(workdir / "notify.sock")
    log(f"soak: starting the daemon (WATCHDOG_USEC={wd_usec}), log {workdir / 'daemon.log'}")
    t_start = time.monotonic()
    d = start_daemon(cfg, notify.path, watchdog_usec=wd_usec, log_path=workdir / "daemon.log", cwd=workdir)
    samples: list[dict] = []
    result: dict = {"minutes": minutes, "watchdog_usec": wd_usec, "ok": False}
    feeder = None
    try:
        t_ready = notify.wait_for("READY=1", 60)
        if t_ready is None:
            raise RuntimeError(f"no READY=1 within 60 s (daemon exit {d.poll()})")
        result["start_to_ready_s"] = round(t_ready - t_start, 2)
        feeder = Feeder(records, {"imu": imu_m, "gnss": gnss_m}).start()
        t0 = time.monotonic()
        next_t = t0 + 1.0
        last_print = t0
        while time.monotonic() - t0 < duration:
            time.sleep(max(0.0, next_t - time.monotonic()))
            next_t += 1.0
            if d.poll() is not None:
                raise RuntimeError(f"the daemon exited with {d.returncode} during the soak")
            ps = proc_sample(d.pid)
            m = read_metrics(workdir / "metrics.json") or {}
            c = m.get("counters", {})
            samples.append({
                "t": round(time.monotonic() - t0, 3), "cpu_s": ps.cpu_s, "rss_kib": ps.rss_kib, "threads": ps.threads,
                "speed_frames": c.get("out.speed_frames", 0), "can_sent": m.get("can_sent", 0),
                "can_queue": m.get("can_queue", 0), "input_errors": m.get("input_errors", 0),
                "pings": len(notify.pings(t_ready)),
            })
            if time.monotonic() - last_print >= 60:
                last_print = time.monotonic()
                s = samples[-1]
                log(f"soak: {s['t']:.0f} s, RSS {s['rss_kib'] / 1024:.1f} MiB, {s['speed_frames']} speed frames, "
                    f"{s['pings']} watchdog pings")
        feeder.stop()
        m = read_metrics(workdir / "metrics.json") or {}
        result["counters_end"] = {k: v for k, v in m.get("counters", {}).items() if v}
        result["states_end"] = m.get("states", {})
        result["feeder_lag_s"] = round(feeder.elapsed() - (feeder.log.marks["imu"][-1][0] - feeder.started), 3) if feeder.log.marks["imu"] else None
        t_term = time.monotonic()
        d.send_signal(signal.SIGTERM)
        rc = d.wait(timeout=30)
        result["stop_s"] = round(time.monotonic() - t_term, 2)
        result["exit_status"] = rc
    finally:
        reap(d, feeder)
        pings = notify.pings()
        notify.close()
        for fd in (imu_m, imu_s, gnss_m, gnss_s):
            os.close(fd)
    # -- summary
    warm = [s for s in samples if s["t"] >= min(60.0, duration / 2)]
    cpu_pct = [100.0 * (b["cpu_s"] - a["cpu_s"]) / (b["t"] - a["t"]) for a, b in zip(samples, samples[1:]) if b["t"] > a["t"]]
    rss0 = warm[0]["rss_kib"] if warm else float("nan")
    rss1 = warm[-1]["rss_kib"] if warm else float("nan")
    slope = _fit_slope([s["t"] / 60 for s in warm], [s["rss_kib"] / 1024 for s in warm])
    per_min = []  # slope of a line through the minute's samples (the metrics file is up to 0.25 s old)
    for k in range(int(duration // 60)):
        mm = [s for s in samples if k * 60 <= s["t"] <= (k + 1) * 60]
        if len(mm) > 10:
            per_min.append(_fit_slope([s["t"] for s in mm], [s["speed_frames"] for s in mm]))
    first_full = per_min[1:] or per_min  # the first minute holds the alignment
    drift = max((abs(r - 50.0) / 50.0 for r in first_full), default=float("nan"))
    rate_mean = _fit_slope([s["t"] for s in warm], [s["speed_frames"] for s in warm])
    trend = _fit_slope([k + 1.5 for k in range(len(first_full))], first_full) * 60.0 if len(first_full) >= 2 else float("nan")
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    wd_s = wd_usec / 1e6
    misses = sum(1 for g in gaps if g > wd_s)
    result.update(
        samples=len(samples),
        rss_mib_after_1min=round(rss0 / 1024, 2), rss_mib_end=round(rss1 / 1024, 2),
        rss_growth_mib=round((rss1 - rss0) / 1024, 2), rss_slope_mib_per_min=round(slope, 4),
        rss_slope_mib_per_h=round(slope * 60.0, 3),
        rate_mean_hz=round(rate_mean, 4), rate_trend_hz_per_h=round(trend, 4),
        rss_growth_bound_mib=rss_growth_mib,
        speed_rate_per_min_hz=[round(r, 3) for r in per_min], rate_drift=round(drift, 5), rate_drift_bound=rate_drift,
        watchdog_pings=len(pings), watchdog_max_gap_s=round(max(gaps), 3) if gaps else None,
        watchdog_interval_s=wd_s / 2, watchdog_misses=misses,
        cpu_pct_mean=round(sum(cpu_pct) / len(cpu_pct), 2) if cpu_pct else None,
        cpu_pct_p99=round(_pct(cpu_pct, 0.99), 2) if cpu_pct else None,
        threads_max=max((s["threads"] for s in samples), default=None),
        can_queue_max=max((s["can_queue"] for s in samples), default=None),
        input_errors=samples[-1]["input_errors"] if samples else None,
        series=samples,
    )
    result["ok"] = bool(
        result.get("exit_status") == 0 and misses == 0 and gaps
        and result["rss_growth_mib"] <= rss_growth_mib and math.isfinite(drift) and drift <= rate_drift
    )
    return result


def summary_lines(r: dict) -> list[str]:
    return [
        f"soak {r['minutes']:g} min: {'PASS' if r['ok'] else 'FAIL'}",
        f"  start to READY {r.get('start_to_ready_s')} s; stop on SIGTERM {r.get('stop_s')} s, exit {r.get('exit_status')}",
        f"  RSS {r['rss_mib_after_1min']} MiB after 1 min -> {r['rss_mib_end']} MiB at the end: growth "
        f"{r['rss_growth_mib']} MiB (bound {r['rss_growth_bound_mib']}), slope {r['rss_slope_mib_per_h']} MiB/h "
        f"(least squares over {r['samples']} samples)",
        f"  speed frames per second, per minute: {r['speed_rate_per_min_hz']}; drift from 50 Hz {100 * r['rate_drift']:.3f} % "
        f"(bound {100 * r['rate_drift_bound']:g} %); mean {r['rate_mean_hz']} Hz, trend {r['rate_trend_hz_per_h']} Hz/h",
        f"  watchdog: {r['watchdog_pings']} pings every {r['watchdog_interval_s']:g} s, largest gap {r['watchdog_max_gap_s']} s, "
        f"misses (gap > WATCHDOG_USEC) {r['watchdog_misses']}",
        f"  CPU {r['cpu_pct_mean']} % mean, {r['cpu_pct_p99']} % p99 (of one core); threads <= {r['threads_max']}; "
        f"CAN queue <= {r['can_queue_max']}; input errors {r['input_errors']}",
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Soak the daemon in real time (see the module docstring).")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"where the result goes (default {DEFAULT_JSON})")
    ap.add_argument("--rss-growth-mib", type=float, default=8.0)
    ap.add_argument("--rate-drift", type=float, default=0.01)
    ap.add_argument("--keep", action="store_true", help="keep the work folder (daemon log, recording)")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="odonetd-soak-"))
    t0 = time.time()
    r = soak(a.minutes, work, rss_growth_mib=a.rss_growth_mib, rate_drift=a.rate_drift)
    r["finished_at"] = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime())
    r["wall_s"] = round(time.time() - t0, 1)
    r["command"] = "tools/soak.py " + " ".join(argv if argv is not None else sys.argv[1:])
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(r, indent=1) + "\n")
    print("\n".join(summary_lines(r)))
    print(f"(written to {a.json}; work folder {work}{'' if a.keep else ', removed'})")
    if not a.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
