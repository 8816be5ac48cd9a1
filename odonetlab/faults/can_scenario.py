"""The CAN-fault session: the daemon (in this process, its real asyncio loop, serial inputs on
ptys) sending through a :class:`~faults.can_env.CanEnvironment` that refuses, goes down, goes
away and goes bus-off, one after another.

:class:`odonetd.daemon.Daemon` is prepared from a real config, then its CAN output is rebuilt on
the environment (``PythonCanBackend(factory=env.open_bus)``, the same :class:`CanOutput` with
the same queue limits as ``make_can_output`` uses); everything else is the daemon as it runs.
A listener on the environment's wire (python-can ``virtual``) receives what gets out; every
frame is decoded with the DBC (cantools) and the E2E checks of ``firmware_protocol``.

Per phase: the counters of the class, the largest CAN queue seen (sampled every 10 ms), frames
on the wire, and after the phase the time until frames reach the wire again (``resume_s``).
Used by tests/reliability/test_can_faults.py and tools/reliability_report.py.
"""

from __future__ import annotations

import asyncio
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import can

from firmware_protocol import can_frames as cf
from odonetlab.faults.can_env import CanEnvironment
from odonetlab.faults.daemon_proc import Feeder
from odonetlab.faults.inputs import box_config
from odonetlab.faults.serial_proxy import open_pty

DBC = Path(cf.__file__).resolve().parent / "odonetd.dbc"

PHASES = (  # (mode, seconds)
    ("up", 2.0), ("full", 2.0), ("up", 1.5), ("down", 2.0), ("up", 1.5), ("gone", 2.5), ("up", 2.0),
    ("bus-off", 2.0), ("up", 2.0),
)
CLASS_COUNTERS = {
    "full": ("can.tx_full",),
    "down": ("can.bus_down",),
    "gone": ("can.send_failed", "can.open_failures"),
    "bus-off": ("can.bus_off", "can.error_frames"),
}


@dataclass
class PhaseResult:
    mode: str
    t0: float
    t1: float
    counts: dict[str, int] = field(default_factory=dict)
    queue_max: int = 0
    on_wire: int = 0
    resume_s: float | None = None  # after this phase (a fault), until a frame is on the wire again

    @property
    def counted(self) -> int:
        return sum(self.counts.get(k, 0) for k in CLASS_COUNTERS.get(self.mode, ()))


@dataclass
class CanSession:
    phases: list[PhaseResult]
    queue_max_cfg: int
    exceptions: int
    frames_rx: int
    decode_errors: int
    e2e_errors: int
    counter_jumps: int
    env_stats: dict
    state_log: list[str]
    loop_max_gap_s: float


def run_can_session(workdir: Path, model, records, *, phases=PHASES, log=lambda *_: None) -> CanSession:
    import cantools

    from odonetd.config import config_from_mapping
    from odonetd.daemon import Daemon
    from odonetd.io.can_output import CanOutput, PythonCanBackend
    from odonetd.io.notify import SystemdNotifier

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    db = cantools.database.load_file(str(DBC))
    imu_m, imu_s, imu_path = open_pty()
    gnss_m, gnss_s, gnss_path = open_pty()
    channel = f"rel-can-{uuid.uuid4().hex[:8]}"
    cfg = config_from_mapping(box_config(model[0], model[1], **{
        "inputs": {"imu": {"port": imu_path}, "gnss": {"port": gnss_path}},
        "output": {"interface": "virtual", "channel": channel + "-unused"},
        "recorder": {"enabled": False},
        "persistence": {"state_file": str(workdir / "state.json"), "load_at_start": False},
        "health": {"metrics_file": str(workdir / "metrics.json")},
    }))
    env = CanEnvironment(channel).start()
    listener = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    d = Daemon(cfg, notifier=SystemdNotifier(socket_path=None, environ={}))
    d.prepare()
    o = cfg.output
    d.output.close()
    d.output = CanOutput(PythonCanBackend("faulty", channel, factory=env.open_bus), health=d.health,
                         queue_max=o.queue_max, max_age_s=o.max_age_s, retry_period_s=o.retry_period_s,
                         reopen_period_s=o.reopen_period_s)
    d.output.open()
    results: list[PhaseResult] = []
    rx: list[tuple[float, can.Message]] = []
    loop_gaps: list[float] = []

    def drain() -> None:
        while True:
            m = listener.recv(timeout=0)
            if m is None:
                return
            rx.append((time.monotonic(), m))

    async def control() -> None:
        await asyncio.wait_for(d.ready.wait(), 30)
        feeder = Feeder(records, {"imu": imu_m, "gnss": gnss_m}).start()
        last = time.monotonic()
        try:
            for mode, dur in phases:
                env.set_mode(mode)
                before = dict(d.health.counters)
                res = PhaseResult(mode, time.monotonic(), 0.0)
                log(f"CAN {mode} for {dur} s")
                end = res.t0 + dur
                while time.monotonic() < end:
                    await asyncio.sleep(0.01)
                    now = time.monotonic()
                    loop_gaps.append(now - last)
                    last = now
                    res.queue_max = max(res.queue_max, len(d.output.queue))
                    drain()
                res.t1 = time.monotonic()
                res.counts = {k: v - before.get(k, 0) for k, v in d.health.counters.items() if v != before.get(k, 0)}
                res.on_wire = sum(1 for t, _ in rx if res.t0 <= t < res.t1)
                results.append(res)
        finally:
            feeder.stop()
            d.stop()

    async def main() -> None:
        task = asyncio.ensure_future(d.run())
        try:
            await control()
        finally:
            await asyncio.wait_for(task, 30)

    try:
        asyncio.run(main())
        time.sleep(0.05)
        drain()
    finally:
        env.close()
        listener.shutdown()
        for fd in (imu_m, imu_s, gnss_m, gnss_s):
            import os

            os.close(fd)
    for i, r in enumerate(results):
        if r.mode != "up" and i + 1 < len(results):
            after = [t for t, _ in rx if t >= r.t1]
            r.resume_s = (after[0] - r.t1) if after else None
    # decode everything that got out: DBC + E2E CRC + alive counters
    ids = cf.frame_ids(cfg.output.can_base_id)
    names = {v: k for k, v in ids.items()}
    decode_errors = e2e_errors = jumps = 0
    last_counter: dict[int, int] = {}
    for _, m in rx:
        name = names.get(m.arbitration_id)
        if name is None:
            decode_errors += 1
            continue
        try:
            db.decode_message(m.arbitration_id, bytes(m.data))
            fr = {"ODONETD_SPEED": cf.decode_speed, "ODONETD_STATUS": cf.decode_status,
                  "ODONETD_PSEUDO_ODO": cf.decode_pseudo_odo}[name](bytes(m.data))
        except cf.E2EError:
            e2e_errors += 1
            continue
        except Exception:
            decode_errors += 1
            continue
        prev = last_counter.get(m.arbitration_id)
        if prev is not None and (fr.counter - prev) % 16 != 1:
            jumps += 1  # frames dropped while the bus refused: the consumer sees a counter jump
        last_counter[m.arbitration_id] = fr.counter
    return CanSession(results, o.queue_max, d.health.get("core.exceptions"), len(rx), decode_errors, e2e_errors, jumps,
                      env.stats.as_dict(), [], max(loop_gaps, default=0.0))
