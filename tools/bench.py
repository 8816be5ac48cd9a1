#!/usr/bin/env python3
"""Benchmark of the processing core and the daemon.

    python tools/bench.py --json                 # all figures, one JSON object on stdout
    python tools/bench.py --realtime-s 30        # longer real-time run
    python tools/bench.py --json --worst-over REC.orec...   # also the worst single sample of recordings

Figures:

- ``pipeline_us_per_sample``: p50 / p99 of the time of one ``ProcessingCore.feed("imu", frame)``
  call carrying one IMU_SAMPLE frame: decode, time map, filter step, cleaning, OdoNet inference,
  speed frame encoded (bytes in to CAN frame out), over the demo drive (5,800 samples);
- ``replay_samples_per_s``: IMU samples per second of wall time replaying the demo drive's
  recording through the core as fast as possible (GNSS included);
- ``realtime_cpu_pct`` / ``rss_mb``: CPU (user + system, % of one core) and peak resident memory
  of an ``odonetd run`` process fed in real time on two ptys (IMU 50 Hz + UBX) for
  ``--realtime-s`` seconds, frames to a candump log, the metrics file at the shipped period; read
  from /proc;
- ``first_frame_s``: from starting that process to its first valid speed frame (Python start-up,
  model load, opening the inputs, the window's one second of samples; the inputs start
  streaming when the process says READY=1 on its sd_notify socket, as it does to systemd, once
  it holds both ports open); ``first_frame_after_data_s`` from the first input byte. The instant
  of the first valid frame is the daemon's own (``first_valid_frame_unix`` of its metrics file);
  that frame is the receiver's ground speed where a fix comes before the network's window is
  full (``core.output_before_nav``).

- ``worst_over`` (with ``--worst-over``): recordings (``tools/drive_to_recording.py``, e.g. of the
  development drives with GNSS outages) replayed through the core as fast as possible, the default
  configuration (a new box); per recording the samples and the p50 / p99 / max of the time of one
  ``feed`` call carrying IMU samples (wall time; ``p99_cpu_us`` / ``max_cpu_us`` the same in this
  thread's CPU time, which leaves out the time the process was not running on a loaded machine),
  and the max of one carrying UBX bytes; ``max_us`` / ``max_cpu_us`` the worst IMU one over all.

The replays build their core, then settle the heap as ``odonetd run`` does once started
(:func:`odonetd.daemon.settle_heap`: what exists is collected or frozen). The model is the shipped
``models/odonet.onnx`` unless ``--onnx``/``--card`` name another.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from odonetd.config import config_from_mapping  # noqa: E402
from odonetd.core import ProcessingCore, load_model  # noqa: E402
from odonetd.daemon import settle_heap  # noqa: E402
from odonetd.io.demo import ANTENNA_FROM_IMU_V, IMU_FROM_AXLE_V, MOUNTING_DEG, ensure_demo_drive  # noqa: E402
from odonetd.recorder import read_recording  # noqa: E402

from odonetlab.faults.pty_feed import FEEDER, make_pty, write_schedule  # noqa: E402


def cfg_mapping(onnx: Path, card: Path) -> dict:
    return {
        "speed": {"model": {"onnx_path": str(onnx), "card_path": str(card)}},
        "nav": {"imu": {"sample_convention": "average"},
                "lever_arms": {"gnss_antenna_v_m": list(ANTENNA_FROM_IMU_V), "wheel_point_v_m": [-x for x in IMU_FROM_AXLE_V]},
                "mounting": {"euler_deg": list(MOUNTING_DEG), "status": "fine"}},
    }


def bench_core(records, onnx: Path, card: Path) -> dict:
    cfg = config_from_mapping(cfg_mapping(onnx, card))
    core = ProcessingCore(cfg, load_model(cfg))
    settle_heap()  # as the daemon does once started
    per: list[float] = []
    n_imu = 0
    t0 = time.perf_counter()
    for r in records:
        if r.source == "note":
            continue
        a = time.perf_counter()
        outs = core.feed(r.source, r.payload, r.t_rx)
        b = time.perf_counter()
        core.tick(r.t_rx)
        if r.source == "imu" and r.payload[3] == 0x01:  # an IMU_SAMPLE frame
            n_imu += 1
            if any(getattr(o, "name", "") == "speed" for o in outs):
                per.append((b - a) * 1e6)
    wall = time.perf_counter() - t0
    return {
        "pipeline_us_per_sample": {"p50": round(float(np.percentile(per, 50)), 1),
                                   "p99": round(float(np.percentile(per, 99)), 1)},
        "replay_samples_per_s": round(n_imu / wall, 1),
        "samples": n_imu,
    }


def bench_worst(paths: list[Path], onnx: Path, card: Path) -> dict:
    """The worst single sample over recordings replayed through the core (module docstring)."""
    per_rec = {}
    for path in paths:
        cfg = config_from_mapping({"speed": {"model": {"onnx_path": str(onnx), "card_path": str(card)}}})
        core = ProcessingCore(cfg, load_model(cfg))
        settle_heap()  # as the daemon does once started
        imu_us: list[float] = []
        imu_cpu_us: list[float] = []
        gnss_max = 0.0
        for r in read_recording(path):
            if r.source == "note":
                continue
            a, a_cpu = time.perf_counter(), time.thread_time()
            core.feed(r.source, r.payload, r.t_rx)
            b, b_cpu = time.perf_counter(), time.thread_time()
            core.tick(r.t_rx)
            if r.source == "imu":
                imu_us.append((b - a) * 1e6)
                imu_cpu_us.append((b_cpu - a_cpu) * 1e6)
            else:
                gnss_max = max(gnss_max, (b - a) * 1e6)
        x, c = np.array(imu_us), np.array(imu_cpu_us)
        per_rec[path.stem] = {"samples": int(x.size), "p50_us": round(float(np.percentile(x, 50)), 1),
                              "p99_us": round(float(np.percentile(x, 99)), 1), "max_us": round(float(x.max()), 1),
                              "p99_cpu_us": round(float(np.percentile(c, 99)), 1), "max_cpu_us": round(float(c.max()), 1),
                              "max_gnss_us": round(gnss_max, 1)}
    return {"recordings": per_rec, "max_us": max(v["max_us"] for v in per_rec.values()),
            "max_cpu_us": max(v["max_cpu_us"] for v in per_rec.values())}


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def bench_realtime(records, onnx: Path, card: Path, seconds: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="odonetd-bench-"))
    ptys = {}
    for name in ("imu", "gnss"):
        ptys[name] = make_pty()
    m = cfg_mapping(onnx, card)
    m.update({
        "inputs": {"imu": {"port": ptys["imu"][1], "idle_reopen_s": 0.0}, "gnss": {"port": ptys["gnss"][1], "idle_reopen_s": 0.0}},
        "output": {"interface": "candump-log", "log_path": str(tmp / "can.log")},
        "recorder": {"enabled": True, "directory": str(tmp / "rec")},
        "persistence": {"state_file": str(tmp / "state.json")},
        "health": {"metrics_file": str(tmp / "metrics.json")},  # rewritten at the shipped period
    })
    cfg_path = tmp / "odonetd.yaml"
    cfg_path.write_text(yaml.safe_dump(m))
    recs = [r for r in records if r.source != "note"]
    t_first = recs[0].t_rx
    sched = [(r.t_rx - t_first, r.source, r.payload) for r in recs if r.t_rx - t_first <= seconds]
    sched_file = tmp / "sched.pkl"
    write_schedule(sched_file, sched)
    # the daemon says READY=1 (sd_notify, as to systemd) once it holds both ports open
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp / "notify.sock"))
    notify.settimeout(0.02)
    t_start, t_start_unix = time.monotonic(), time.time()
    d = subprocess.Popen([sys.executable, "-m", "odonetd", "run", "--config", str(cfg_path)], cwd=tmp,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         env={**os.environ, "NOTIFY_SOCKET": str(tmp / "notify.sock")})
    feeder = None
    first_data_unix = None
    cpu0 = None
    rss = 0.0
    try:
        while time.monotonic() - t_start < 60:
            if d.poll() is not None:
                raise RuntimeError(f"odonetd run exited: {d.stderr.read().decode()[-500:]}")
            try:
                if b"READY=1" in notify.recv(4096).split(b"\n"):
                    break
            except socket.timeout:
                pass
        else:
            raise RuntimeError("odonetd run sent no READY=1 within 60 s")
        first_data_unix = time.time()
        feeder = subprocess.Popen([sys.executable, "-c", FEEDER, str(sched_file), str(ptys["imu"][0]), str(ptys["gnss"][0])],
                                  pass_fds=(ptys["imu"][0], ptys["gnss"][0]))
        warm_at = time.monotonic() + 5.0  # CPU measured after the start-up transient
        while feeder.poll() is None:
            now = time.monotonic()
            if cpu0 is None and now >= warm_at:
                cpu0 = (now, _proc_cpu_s(d.pid))
            rss = max(rss, _proc_rss_mb(d.pid))
            time.sleep(0.02)
        cpu1 = (time.monotonic(), _proc_cpu_s(d.pid))
        rss = max(rss, _proc_rss_mb(d.pid))
        time.sleep(1.5)  # one more metrics file (its period is the shipped 1 s)
        first_frame_unix = json.loads((tmp / "metrics.json").read_text()).get("first_valid_frame_unix")
    finally:
        notify.close()
        if feeder is not None and feeder.poll() is None:
            feeder.kill()
        d.send_signal(signal.SIGTERM)
        try:
            d.wait(timeout=20)
        except subprocess.TimeoutExpired:
            d.kill()
        for mfd, _ in ptys.values():
            os.close(mfd)
    cpu_pct = 100.0 * (cpu1[1] - cpu0[1]) / (cpu1[0] - cpu0[0]) if cpu0 else float("nan")
    return {
        "realtime_cpu_pct": round(cpu_pct, 1),
        "rss_mb": round(rss, 1),
        "first_frame_s": round(first_frame_unix - t_start_unix, 2) if first_frame_unix else None,
        "first_frame_after_data_s": round(first_frame_unix - first_data_unix, 2) if first_frame_unix else None,
        "realtime_s": seconds,
        "daemon_exit": d.returncode,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--onnx", type=Path, default=REPO / "models" / "odonet.onnx")
    ap.add_argument("--card", type=Path, default=REPO / "models" / "odonet.json")
    ap.add_argument("--realtime-s", type=float, default=20.0, help="length of the real-time run (0: skip it)")
    ap.add_argument("--worst-over", type=Path, nargs="+", default=[], metavar="REC",
                    help="recordings (tools/drive_to_recording.py) to replay for the worst single sample")
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.ERROR)
    if not args.onnx.is_file():
        print(f"bench: no model at {args.onnx} (train one, or give --onnx/--card)", file=sys.stderr)
        return 1
    _, rec = ensure_demo_drive()
    records = list(read_recording(rec))
    out = bench_core(records, args.onnx, args.card)
    if args.realtime_s > 0:
        out.update(bench_realtime(records, args.onnx, args.card, args.realtime_s))
    if args.worst_over:
        out["worst_over"] = bench_worst(args.worst_over, args.onnx, args.card)
    out["machine"] = f"{os.uname().machine}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
