"""The daemon in real time for 32 s: IMU frames at 50 Hz on one pty, a real receiver's UBX stream
(../shared/data/ubx/gnssimu-walk0827-rtk.ubx: NAV-PVT at 4 Hz with RXM-RAWX, SFRBX) on a second
pty, frames out on python-can's virtual bus. No input frame lost, one speed frame per IMU sample,
the output rate held; the jitter is measured and printed.

The byte streams are written by a separate process (so the writer's timing does not share the
daemon's interpreter); the IMU is the demo drive's, the receiver's stream is the real log, so
the filter sees inconsistent motion (it is a throughput and timing test, not an accuracy one).
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import uuid

import can
import numpy as np

from odonetd.config import config_from_mapping
from odonetd.daemon import Daemon
from odonetd.gnss.ubx_stream import UbxFramer, UbxStream
from odonetd.io.notify import SystemdNotifier

from daemon_helpers import with_model
from daemon_helpers import FEEDER, make_pty, write_schedule
from test_daemon import schedule

SECONDS = 32.0


def ubx_schedule(path, seconds: float) -> list[tuple[float, str, bytes]]:
    """The log cut into epochs (everything up to and including each NAV-PVT), paced by iTOW."""
    data = path.read_bytes()
    framer = UbxFramer()
    frames = framer.feed(data)
    out, chunk, t0 = [], b"", None
    for raw in frames:
        chunk += raw
        if raw[2:4] == b"\x01\x07":  # NAV-PVT
            itow = int.from_bytes(raw[6:10], "little")
            t0 = itow if t0 is None else t0
            t = (itow - t0) / 1000.0 + 0.05
            if t > seconds:
                break
            out.append((t, "gnss", chunk))
            chunk = b""
    return out


def test_32_s_real_time_on_ptys(tmp_path, tiny_model, sim_drive, ubx_dir):
    imu_m, imu_name = make_pty()
    gnss_m, gnss_name = make_pty()
    channel = f"rt-{uuid.uuid4().hex[:8]}"
    cfg = config_from_mapping(with_model({
        "inputs": {"imu": {"port": imu_name, "idle_reopen_s": 0.0}, "gnss": {"port": gnss_name, "idle_reopen_s": 0.0}},
        "output": {"interface": "virtual", "channel": channel},
        "recorder": {"enabled": False},
        "persistence": {"state_file": str(tmp_path / "state.json"), "save_period_s": 3600.0},
        "health": {"metrics_file": str(tmp_path / "metrics.json")},
        # a known mounting: before (or without) a filter solution the network speed is sent
        "nav": {"imu": {"sample_convention": "average"}, "mounting": {"euler_deg": [0.0, 1.5, 2.0], "status": "fine"}},
    }, *tiny_model))
    imu = [e for e in schedule(sim_drive[1], SECONDS) if e[1] == "imu"]
    gnss = ubx_schedule(ubx_dir / "gnssimu-walk0827-rtk.ubx", SECONDS)
    sched = sorted(imu + gnss, key=lambda e: e[0])
    sched_file = tmp_path / "sched.pkl"
    write_schedule(sched_file, sched)
    n_imu_samples = sum(1 for _, s, d in imu if s == "imu" and d[3] == 0x01)
    n_imu_frames = sum(1 for _, s, _ in imu if s == "imu")
    n_ubx = len(UbxFramer().feed(b"".join(d for _, s, d in gnss)))
    n_pvt = sum(1 for m in UbxStream().feed(b"".join(d for _, s, d in gnss)) if m.identity == "NAV-PVT")
    listener = can.Bus(interface="virtual", channel=channel)

    async def main() -> Daemon:
        d = Daemon(cfg, notifier=SystemdNotifier(environ={}))
        task = asyncio.ensure_future(d.run())
        await asyncio.wait_for(d.ready.wait(), 30)
        feeder = await asyncio.create_subprocess_exec(sys.executable, "-c", FEEDER, str(sched_file), str(imu_m),
                                                      str(gnss_m), pass_fds=(imu_m, gnss_m))
        assert await feeder.wait() == 0
        await asyncio.sleep(0.5)
        d.stop()
        await task
        return d

    try:
        d = asyncio.run(main())
    finally:
        os.close(imu_m)
        os.close(gnss_m)
    msgs = []
    while (m := listener.recv(timeout=0)) is not None:
        msgs.append(m)
    listener.shutdown()
    core = d.core
    lc = core.imu_decoder.counters
    # nothing lost on the way in
    assert lc.frames_ok == n_imu_frames and lc.sequence_gap == 0 and lc.bad_checksum == 0
    assert core.ubx.counters.frames_ok == n_ubx and core.ubx.counters.parse_errors == 0
    assert core.fixes.counters.pvt == n_pvt
    assert core.health.get("time.pps_paired") >= SECONDS - 4  # PPS paired with the log's NAV-PVT
    # one speed frame per IMU sample, all of them on the bus
    from firmware_protocol import can_frames as cf

    speed = [m for m in msgs if m.arbitration_id == cf.frame_ids()["ODONETD_SPEED"]]
    assert core.health.get("out.speed_frames") == len(speed)
    assert d.output.sent == len(msgs) and d.health.get("can.dropped_queue_full") == 0
    # one frame per 20 ms slot: per IMU sample, plus 'not available' ones while the IMU is silent
    # for > 0.2 s (after the end, or when this shared machine stalls a process: the slots they
    # fill are not sent again when the late samples arrive)
    silent = core.health.get("out.speed_not_available")
    assert n_imu_samples - 3 <= len(speed) <= n_imu_samples + silent + 3, (len(speed), silent, n_imu_samples)
    assert len(speed) - silent >= n_imu_samples - silent - 3
    first_valid = next(i for i, m in enumerate(speed) if cf.decode_speed(bytes(m.data)).valid)
    driven = [m for m in speed[first_valid:] if cf.decode_speed(bytes(m.data)).speed_mps is not None]
    t = np.array([m.timestamp for m in driven])  # python-can virtual bus: wall time of the send
    steady = np.diff(t)
    mean_interval = (t[-1] - t[0]) / (len(t) - 1)
    jitter_ms = np.abs(steady - 0.02) * 1e3
    figures = {
        "speed_frames": int(len(speed)), "not_available_frames": int(silent),
        "mean_interval_ms": round(float(mean_interval) * 1e3, 3),
        "jitter_ms_p50": round(float(np.percentile(jitter_ms, 50)), 3),
        "jitter_ms_p99": round(float(np.percentile(jitter_ms, 99)), 3),
        "max_interval_ms": round(float(steady.max()) * 1e3, 3),
        "processing_us": d.snapshot()["timing_us"], "overruns": d.health.get("timing.overrun"),
        "load_avg_1min": os.getloadavg()[0],
    }
    print("\nreal-time pty run:", json.dumps(figures))
    (tmp_path / "figures.json").write_text(json.dumps(figures))
    assert abs(mean_interval - 0.02) < 0.0005
    # loose bounds: this CI machine is shared (the figures above are the measurement)
    assert np.percentile(jitter_ms, 99) < 50.0 and steady.max() < 0.5
