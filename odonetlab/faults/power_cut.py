"""Power cuts: ``odonetd run`` killed with SIGKILL at random moments while it records.

Each cycle forks a fresh ``odonetd run --config`` (:class:`faults.daemon_proc.ForkServer`) on
two ptys, waits for READY=1, writes the simulated drive in real time from a random point, and
kills the daemon after a random time (one cycle in eight before READY, during start-up). The
recording folder and state file are shared by all cycles, as on a box that loses power again
and again. After each kill it checks (and :class:`PowerCutResult` holds):

- every recording file of the cycle reads back (a torn last record is the only damage allowed,
  and is skipped), and its bytes of each input are exactly a prefix of what was written;
- how much input was missing: the age at the kill of the oldest byte written but not recorded;
- the state file loads (or does not exist yet), and the daemon's own start found the previous
  one loadable (no ``persist.load_refused`` in its metrics);
- READY=1: the time from the fork to the datagram (``ready_latency_s``), whether it came at all
  within ``READY_WAIT_S`` and whether its STATUS said an input had not opened.

SIGKILL ends the process, not the kernel: data written and not yet fsync'ed survives it. This
checks the user-space side (flush period, atomic rename, torn records), not the disk.
"""

from __future__ import annotations

import os
import random
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from odonetlab.faults.daemon_proc import Feeder, ForkServer, NotifyListener, alive, read_metrics, write_config
from odonetlab.faults.serial_proxy import open_pty

from odonetd.persist import try_load_state
from odonetd.recorder import FILE_MAGIC, ReadStats, read_recording


@dataclass
class PowerCutResult:
    cycles: int = 0
    kills_before_ready: int = 0
    cycles_with_data: int = 0
    worst_loss_s: float = 0.0
    torn_tails: int = 0
    empty_files: int = 0
    state_present: int = 0
    failures: list[str] = field(default_factory=list)
    config: Path | None = None
    rec_dir: Path | None = None
    temp_leftovers: int = 0
    ready_missing: int = 0  # READY=1 not received within READY_WAIT_S although the daemon ran
    ready_latency_s: list[float] = field(default_factory=list)  # fork -> READY=1, per cycle that waited for it
    ready_degraded: int = 0  # READY=1 whose STATUS says an input did not open
    wall_s: float = 0.0


READY_WAIT_S = 12.0  # how long a cycle waits for READY=1 (the daemon's own READY_WAIT_S is 10 s)


def _recorded(files: list[Path]) -> tuple[dict[str, bytes], ReadStats]:
    stats = ReadStats()
    got = {"imu": bytearray(), "gnss": bytearray()}
    for f in files:
        for r in read_recording(f, stats):
            if r.source in got:
                got[r.source] += r.payload
    return {k: bytes(v) for k, v in got.items()}, stats


def run_power_cuts(workdir: Path, model, records, cycles: int, *, loss_bound_s: float = 1.1, seed: int = 8,
                   fork_server: ForkServer | None = None, log=lambda *_: None) -> PowerCutResult:
    t_start = time.monotonic()
    workdir = Path(workdir)
    rng = random.Random(seed)
    own = fork_server is None
    fs = fork_server or ForkServer()
    imu_m, imu_s, imu_path = open_pty()
    gnss_m, gnss_s, gnss_path = open_pty()
    cfg = write_config(workdir, model, imu_path, gnss_path, persistence={"save_period_s": 1.0},
                       health={"metrics_period_s": 0.1})
    notify = NotifyListener(workdir / "notify.sock")
    rec_dir, state = workdir / "rec", workdir / "state.json"
    span = records[-1].t_rx - records[0].t_rx
    res = PowerCutResult(config=cfg, rec_dir=rec_dir)
    try:
        for cycle in range(cycles):
            before = {p.name for p in rec_dir.glob("*.orec")} if rec_dir.exists() else set()
            t_fork = time.monotonic()
            pid = fs.run(cfg, workdir / "daemon.log", notify.path)
            feeder = None
            if cycle % 8 == 7:
                time.sleep(rng.uniform(0.0, 0.3))
                res.kills_before_ready += notify.wait_for("READY=1", 0, since=t_fork) is None
            else:
                t_ready = notify.wait_for("READY=1", READY_WAIT_S, since=t_fork)
                if t_ready is None:
                    if not alive(pid):
                        res.failures.append(f"cycle {cycle}: the daemon died before READY=1")
                        continue
                    res.ready_missing += 1  # it runs but the datagram did not come
                else:
                    res.ready_latency_s.append(t_ready - t_fork)
                    res.ready_degraded += any(t >= t_fork and "READY=1" in g and "degraded" in g
                                              for t, g in list(notify.got))
                feeder = Feeder(records, {"imu": imu_m, "gnss": gnss_m}, t_offset_s=rng.uniform(0.0, span - 5.0)).start()
                time.sleep(rng.uniform(0.05, 2.2))
            if not alive(pid):
                res.failures.append(f"cycle {cycle}: the daemon died by itself")
            os.kill(pid, signal.SIGKILL)
            t_kill = time.monotonic()
            if feeder is not None:
                feeder.stop()
            for _ in range(200):
                if not alive(pid):
                    break
                time.sleep(0.005)
            ended = fs.reap()
            if ended.get(pid, signal.SIGKILL) & 0x7F != signal.SIGKILL:
                res.failures.append(f"cycle {cycle}: exit status {ended.get(pid)}")
            res.cycles += 1
            st, why = try_load_state(state)
            if st is None and "first start" not in (why or ""):
                res.failures.append(f"cycle {cycle}: state file refused: {why}")
            res.state_present += st is not None
            m = read_metrics(workdir / "metrics.json") or {}
            if m.get("counters", {}).get("persist.load_refused", 0):
                res.failures.append(f"cycle {cycle}: the daemon refused the saved state at start")
            files = sorted(p for p in rec_dir.glob("*.orec") if p.name not in before) if rec_dir.exists() else []
            for f in files:
                if f.stat().st_size < len(FILE_MAGIC):  # killed between creating and writing it
                    res.empty_files += 1
                    f.unlink()
            files = [f for f in files if f.exists()]
            try:
                got, stats = _recorded(files)
            except Exception as exc:  # the recording must always read back
                res.failures.append(f"cycle {cycle}: reading the recording raised {exc!r}")
                continue
            if stats.corrupt or stats.bad_files or stats.torn_tail > len(files):
                res.failures.append(f"cycle {cycle}: damaged recording {stats}")
            res.torn_tails += stats.torn_tail
            if feeder is None:
                continue
            for src in ("imu", "gnss"):
                rec, out = got[src], bytes(feeder.log.data[src])
                if out[: len(rec)] != rec:
                    res.failures.append(f"cycle {cycle} {src}: the recording is not a prefix of the input")
                    continue
                must = feeder.log.bytes_before(src, t_kill - loss_bound_s)
                if len(rec) < must:
                    res.failures.append(f"cycle {cycle} {src}: {must - len(rec)} bytes older than {loss_bound_s} s lost")
                missing = [t for t, k in feeder.log.marks[src] if k > len(rec)]
                if missing:
                    res.worst_loss_s = max(res.worst_loss_s, t_kill - missing[0])
            res.cycles_with_data += bool(got["imu"])
            if cycle % 10 == 9:
                log(f"power cut {cycle + 1}/{cycles}: worst loss {res.worst_loss_s:.3f} s")
    finally:
        notify.close()
        for fd in (imu_m, imu_s, gnss_m, gnss_s):
            os.close(fd)
        if own:
            fs.close()
    res.temp_leftovers = len(list(workdir.glob(".state.json.*.tmp")))
    res.wall_s = time.monotonic() - t_start
    return res
