"""The daemon's loop counts and survives every exception of its work, pings the watchdog only while
the pipeline works, and saves its state off the loop.

The daemon runs in this process (:class:`odonetd.daemon.Daemon`: the real core with the stand-in
model, python-can's virtual bus, two pty pairs, a real NOTIFY_SOCKET). Faults are injected where a
bug would sit: one IMU sample whose processing raises (the core's ``feed_imu_sample``), a recorder
whose ``write`` raises, a frame the output refuses with an exception, a core that raises on every
IMU sample. The slow disk of the state-save test is a ``save_state`` that sleeps before it writes
the real file: what is tested is the loop, which must not wait for it.
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from odonetlab.faults.daemon_proc import Feeder, NotifyListener
from odonetlab.faults.inputs import RX0_S, box_config
from odonetlab.faults.serial_proxy import open_pty

from firmware_protocol import can_frames as cf
from firmware_protocol.imu_link import ImuSample, decode_frame
from odonetd.config import config_from_mapping
from odonetd.daemon import Daemon
from odonetd.io.notify import SystemdNotifier

SPEED_ID = cf.frame_ids()["ODONETD_SPEED"]


class Box:
    """A daemon in this process on two ptys and a virtual CAN channel."""

    def __init__(self, tmp_path, model, watchdog_usec: int | None = None, **sections) -> None:
        self.imu_m, self.imu_s, imu_path = open_pty()
        self.gnss_m, self.gnss_s, gnss_path = open_pty()
        self.channel = f"loop-{uuid.uuid4().hex[:8]}"
        base = {
            "inputs": {"imu": {"port": imu_path, "idle_reopen_s": 0.0}, "gnss": {"port": gnss_path, "idle_reopen_s": 0.0}},
            "output": {"interface": "virtual", "channel": self.channel},
            "recorder": {"enabled": True, "directory": str(tmp_path / "rec"), "flush_period_s": 0.5},
            "persistence": {"state_file": str(tmp_path / "state.json"), "save_period_s": 3600.0},
            "health": {"metrics_file": str(tmp_path / "metrics.json")},
        }
        for k, v in sections.items():
            base.setdefault(k, {}).update(v)
        self.cfg = config_from_mapping(box_config(model[0], model[1], **base))
        tmp_path.mkdir(parents=True, exist_ok=True)
        # a short path: AF_UNIX addresses hold at most 107 bytes
        self.notify = NotifyListener(Path(tempfile.gettempdir()) / f"odonetd-notify-{uuid.uuid4().hex[:8]}.sock")
        env = {"NOTIFY_SOCKET": str(self.notify.path)}
        if watchdog_usec is not None:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
        self.daemon = Daemon(self.cfg, notifier=SystemdNotifier(environ=env))
        self.bus = can.Bus(interface="virtual", channel=self.channel)

    def frames(self) -> list[can.Message]:
        out = []
        while (m := self.bus.recv(timeout=0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self.bus.shutdown()
        self.notify.close()
        for fd in (self.imu_m, self.imu_s, self.gnss_m, self.gnss_s):
            try:
                os.close(fd)
            except OSError:
                pass


@pytest.fixture()
def box_factory(tmp_path, standin):
    made = []

    def make(**kw) -> Box:
        b = Box(tmp_path / f"box{len(made)}", standin, **kw)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


def _imu_chunk(records, t0: float, n: int) -> tuple[bytes, list[int]]:
    """The bytes of the first ``n`` IMU records from drive time ``t0`` (one chunk, as a burst read
    gives it) and the sequence numbers of the IMU samples in it."""
    recs = [r for r in records if r.source == "imu" and r.t_rx - RX0_S >= t0][:n]
    seqs = [m.seq for r in recs if isinstance(m := decode_frame(r.data), ImuSample)]
    return b"".join(r.data for r in recs), seqs


def _prime(d: Daemon, records, until_s: float) -> float:
    """Feed the records up to drive time ``until_s`` through the daemon's data path; returns the
    receive time of the last one."""
    t = 0.0
    for r in records:
        if r.t_rx - RX0_S >= until_s:
            break
        if r.source in ("imu", "gnss"):
            d._on_data(r.source, r.data, r.t_rx)
            t = r.t_rx
    return t


def test_one_raising_sample_keeps_the_rest_of_its_chunk_and_its_frames(box_factory, base_drive):
    """A chunk of 40 IMU frames in which the processing of one sample raises: the 39 others are
    processed and their speed frames go out; the exception is counted once. (Before, the whole
    chunk's frames were dropped with it.)"""
    records = base_drive[2]
    b = box_factory()
    d = b.daemon
    d.prepare()
    t_rx = _prime(d, records, 8.0)
    b.frames()
    chunk, seqs = _imu_chunk(records, 8.0, 40)
    assert len(seqs) >= 35
    bad_seq = seqs[len(seqs) // 2]
    real = d.core.feed_imu_sample

    def faulty(msg, t):
        if msg.seq == bad_seq:
            raise RuntimeError(f"injected fault at sample seq {bad_seq}")
        return real(msg, t)

    d.core.feed_imu_sample = faulty
    n_speed0 = d.health.get("out.speed_frames")
    d._on_data("imu", chunk, t_rx + 0.8)
    d.output.flush(timeout_s=1.0)
    speed = [m for m in b.frames() if m.arbitration_id == SPEED_ID]
    assert len(speed) == len(seqs) - 1
    assert d.health.get("out.speed_frames") - n_speed0 == len(seqs) - 1
    assert d.health.get("core.exceptions") == 1 and d.health.get("loop.exceptions") == 1
    d.output.close()


def test_a_raising_recorder_and_a_refused_frame_are_counted_and_the_rest_goes_on(box_factory, base_drive):
    records = base_drive[2]
    b = box_factory()
    d = b.daemon
    d.prepare()
    t_rx = _prime(d, records, 8.0)
    b.frames()
    chunk, seqs = _imu_chunk(records, 8.0, 20)

    def broken_write(source, data, t):
        raise OSError(28, "No space left on device (injected)")

    d.recorder.write = broken_write
    real_submit = d.output.submit
    refused = []

    def submit(frame):
        if not refused and frame.name == "speed":
            refused.append(frame)
            raise RuntimeError("injected: the output refuses this frame")
        return real_submit(frame)

    d.output.submit = submit
    n_speed0 = d.health.get("out.speed_frames")
    d._on_data("imu", chunk, t_rx + 0.4)
    d.output.flush(timeout_s=1.0)
    speed = [m for m in b.frames() if m.arbitration_id == SPEED_ID]
    assert d.health.get("recorder.exceptions") == 1 and d.health.get("output.exceptions") == 1
    assert d.health.get("loop.exceptions") == 2 and d.health.get("core.exceptions") == 0
    assert d.health.get("out.speed_frames") - n_speed0 == len(seqs)  # the core saw the whole chunk
    assert len(speed) == len(seqs) - 1  # every frame but the refused one is on the bus
    d.output.close()


def test_watchdog_pings_only_while_the_pipeline_works(box_factory, base_drive):
    """WATCHDOG_USEC 0.4 s (a ping slot every 0.2 s). No input at all: pinged, STATUS "no input".
    Input processed: pinged. A core that raises on every IMU sample while the IMU streams: no ping
    (systemd would restart the service). The IMU silent again: pinged again."""
    records = base_drive[2]
    b = box_factory(watchdog_usec=400_000)
    d = b.daemon
    phases: dict[str, tuple[float, float]] = {}
    real = None

    def raising(msg, t):
        raise RuntimeError("injected: every IMU sample raises")

    def drive():
        nonlocal real
        t = time.monotonic()
        time.sleep(1.5)
        phases["no input"] = (t, time.monotonic())
        feeder = Feeder([r for r in records if r.t_rx - RX0_S < 3.0], {"imu": b.imu_m, "gnss": b.gnss_m}).start()
        t = time.monotonic()
        feeder.done.wait(10)
        phases["running"] = (t, time.monotonic())
        real = d.core.feed_imu_sample
        d.core.feed_imu_sample = raising
        feeder = Feeder([r for r in records if 3.0 <= r.t_rx - RX0_S < 5.0], {"imu": b.imu_m, "gnss": b.gnss_m}).start()
        t = time.monotonic()
        feeder.done.wait(10)
        phases["failing"] = (t, time.monotonic())
        time.sleep(1.5)
        phases["no input again"] = (phases["failing"][1], time.monotonic())
        d.stop()

    async def main():
        task = asyncio.ensure_future(d.run())
        await asyncio.wait_for(d.ready.wait(), 30)
        th = threading.Thread(target=drive, daemon=True)
        th.start()
        await task
        th.join(5)

    asyncio.run(main())
    pings = b.notify.pings()

    def pings_in(name: str, skip_s: float = 0.45) -> int:
        t0, t1 = phases[name]
        return sum(t0 + skip_s <= t < t1 for t in pings)

    counts = {k: pings_in(k) for k in phases}
    print("\nwatchdog pings per phase:", counts, "withheld", d.health.get("watchdog.withheld"))
    assert counts["no input"] >= 3 and counts["running"] >= 6 and counts["no input again"] >= 3, counts  # slots of 0.2 s
    assert counts["failing"] == 0, counts
    assert d.health.get("watchdog.withheld") >= 5
    statuses = [g for _, g in b.notify.got if "STATUS=running, no input" in g]
    assert statuses, b.notify.got
    assert d.health.get("core.exceptions") >= 50
    assert d.health.states["pipeline"] == "no input"


def test_state_saves_do_not_stall_the_loop(box_factory, base_drive, monkeypatch):
    """A disk that takes 0.6 s for a save (the save sleeps, then writes the real file): saved every
    second (the shortest period the config allows) while the IMU streams, the loop's largest gap stays far below a save's duration and the
    speed frames keep their rate; the file is written by a worker thread and loads."""
    import odonetd.daemon as daemon_mod
    from odonetd.persist import load_state

    real_save = daemon_mod.save_state
    threads = []

    def slow_save(path, state, t_s):
        threads.append(threading.current_thread().name)
        time.sleep(0.6)
        real_save(path, state, t_s)

    monkeypatch.setattr(daemon_mod, "save_state", slow_save)
    records = base_drive[2]
    b = box_factory(persistence={"save_period_s": 1.0})
    d = b.daemon
    gaps = []

    async def probe():
        last = time.monotonic()
        while True:
            await asyncio.sleep(0.005)
            now = time.monotonic()
            gaps.append(now - last)
            last = now

    async def main():
        task = asyncio.ensure_future(d.run())
        await asyncio.wait_for(d.ready.wait(), 30)
        pr = asyncio.ensure_future(probe())
        feeder = Feeder([r for r in records if r.t_rx - RX0_S < 5.0], {"imu": b.imu_m, "gnss": b.gnss_m}).start()
        while not feeder.done.is_set():
            await asyncio.sleep(0.05)
        pr.cancel()
        d.stop()
        await task

    asyncio.run(main())
    print(f"\nsaves {d.health.get('persist.saved')}, loop's largest gap {max(gaps) * 1e3:.0f} ms while saving")
    assert d.health.get("persist.saved") >= 3  # 5 s of input, one every 1 s + 0.6 s, and the one at the stop
    assert threads and all(name != threading.main_thread().name for name in threads), threads
    assert max(gaps) < 0.25, max(gaps)
    assert load_state(b.cfg.persistence.state_file).state


def test_the_recorder_flushes_while_the_loop_is_busy_with_a_long_chunk(box_factory, base_drive):
    """A chunk whose processing keeps the loop busy for 2 s: its bytes (recorded as the chunk is
    read, before the core) are written and fsync'ed by the recorder's own flush thread within
    ``flush_period_s`` (0.5 s) + 0.3 s, while the loop is still busy. (Before, the flush was a
    task of the loop, so nothing was written until the chunk was done: a power cut during a
    long chunk lost more than the flush period.)"""
    records = base_drive[2]
    b = box_factory()
    d = b.daemon
    chunk, seqs = _imu_chunk(records, 8.0, 40)
    samples: list[tuple[float, int]] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            samples.append((time.monotonic(), d.recorder.bytes_written))
            time.sleep(0.02)

    async def main():
        task = asyncio.ensure_future(d.run())
        await asyncio.wait_for(d.ready.wait(), 30)
        await asyncio.sleep(1.2)  # the start note flushed
        real = d.core.feed_imu_sample

        def slow(msg, t):
            time.sleep(2.0 / len(seqs))
            return real(msg, t)

        d.core.feed_imu_sample = slow
        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        await asyncio.sleep(0.1)
        t0 = time.monotonic()
        d._on_data("imu", chunk, t0)  # on the loop: it is busy until the chunk is processed
        t1 = time.monotonic()
        d.core.feed_imu_sample = real
        await asyncio.sleep(0.1)
        stop.set()
        sampler.join()
        d.stop()
        await task
        return t0, t1

    t0, t1 = asyncio.run(main())
    before = max(n for t, n in samples if t < t0)
    done = next((t for t, n in samples if n >= before + len(chunk)), None)
    print(f"\nloop busy {t1 - t0:.2f} s; the chunk's {len(chunk)} bytes written "
          f"{'never' if done is None else f'{done - t0:.2f} s'} after it was read")
    assert t1 - t0 >= 1.8
    assert done is not None and done - t0 <= 0.5 + 0.3 and done < t1, (done and done - t0, t1 - t0)
