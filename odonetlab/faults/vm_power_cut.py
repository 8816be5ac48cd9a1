"""Power cuts of a whole machine: ``odonetd run`` recording onto ext4 in a QEMU guest that is killed.

    python -m odonetlab.faults.vm_power_cut --cuts 20 [--seed 1] [--json OUT.json]

The guest is the one ``tools/vcan_guest.py`` boots (Debian's kernel under QEMU TCG, the host's
root read-only over 9p, this repository read-write), with one more device: a raw ext4 image
made here with ``mkfs.ext4`` and attached as a virtio-blk disk. The daemon's recording folder
and state file are on that disk, in the guest's page cache until the daemon fsyncs them; its
metrics, log and CAN log are elsewhere (tmpfs, the 9p share). QEMU's own cache cannot keep
what the guest did not write: the disk is opened with ``cache=none`` (O_DIRECT on the host
file) when the host's filesystem allows it, else ``cache=writethrough``; either way what is
still in the guest's page cache or the daemon's buffers when QEMU dies is gone, which is what
a power cut does to a box (the host's own page cache holding QEMU's completed writes plays the
disk's part: data the guest's kernel had submitted is on the "disk").

Each boot (``faults/vm_power_cut_guest.py`` in the guest) mounts the image (the kernel replays
the journal of the previous cut), copies the recording folder and state file off it to the
9p share, unmounts, runs ``e2fsck -fn``, mounts again, starts the daemon (which loads the saved
state itself), waits for READY=1 and writes a simulated drive to its two ptys in real time from
a random point, logging every write to the share. The host SIGKILLs QEMU at a random moment,
``run_s`` after feeding began, and boots again; after the last cut one more boot only reads out.
The same image is used throughout, as a box that loses power again and again.

Each cut is judged from the next boot's readout (:class:`Cut`): the recording files of the cut
read back with the project's reader (a torn last record is the only damage allowed), each
input's recorded bytes are exactly a prefix of what was written to it, and the input lost is
measured in seconds: the age at the cut of the oldest byte the daemon had read (written minus
what was still in the pty, FIONREAD at each write) but the recording lacks (``lost_s``; the
same for the oldest byte written, read or not, is ``lost_written_s``). The cut's time is the
feeder's last logged write, within one write interval of the kill. The criterion is
``loss_bound_s``: the recorder's ``flush_period_s`` plus 0.5 s for the write and the fsync under
emulation. The state file must load every time (``odonetd.persist``), the daemon of the next
boot must not refuse it, and ``e2fsck -fn`` after the kernel's journal replay must find nothing.

Under emulation the daemon runs about 20 times slower than natively: the guest has ``smp`` (2)
vCPUs and the drive is written at ``speed`` (0.5) times its pace, so that the loop keeps up.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

from odonetlab.faults import vcan_guest  # noqa: E402
from odonetlab.faults.vm_power_cut_guest import SOURCES, write_records  # noqa: E402

GUEST_SCRIPT = HERE / "vm_power_cut_guest.py"
MOUNT, RUN_DIR = "/run/pcut", "/run/pcut-run"
REC_REL, STATE_REL = "rec", "state.json"
IMAGE_MIB = 64


class VmCutError(RuntimeError):
    """A boot failed in a way that is not a finding (no QEMU, a guest that never fed)."""


@dataclass
class Cut:
    index: int
    run_s: float  # planned: kill this long after feeding began
    start_record: int
    boot_to_feed_s: float = 0.0  # host wall time from QEMU's start to feeding.json
    fed_s: float = 0.0  # guest time from the first to the last logged write
    fed_bytes: dict = field(default_factory=dict)
    recorded_bytes: dict = field(default_factory=dict)
    lost_s: float = 0.0  # age at the cut of the oldest byte the daemon had read but not recorded (both inputs)
    lost_written_s: float = 0.0  # the same for the oldest byte written to the port (includes the read lag)
    unread_max: int = 0  # most bytes of one port the daemon had not read yet, over the feeder's writes
    lost_by_source: dict = field(default_factory=dict)  # lost_s per input (its resolution: that port's write interval)
    recorded_to_s: float = 0.0  # the cut's time minus the last record's receive time
    max_lag_s: float = 0.0  # largest receive time minus write time over the recorded records
    records: int = 0
    imu_frames_fed: int = 0
    imu_frames_decoded: int = 0  # by the daemon, in its last metrics before the cut (up to 1 s old)
    files: int = 0
    torn_tail: int = 0
    corrupt: int = 0
    state: str = ""  # "loaded", "absent" or the reason it was refused
    state_refused_by_daemon: bool | None = None  # the next boot's daemon (None: no daemon ran)
    fsck_rc: int | None = None  # e2fsck -fn after the next boot's mount and unmount
    journal_recovered: bool = False  # the next mount's kernel log says it recovered the journal
    failures: list = field(default_factory=list)


@dataclass
class VmCutResult:
    cuts: list = field(default_factory=list)
    cache_mode: str = ""
    flush_period_s: float = 0.0
    save_period_s: float = 0.0
    loss_bound_s: float = 0.0
    kernel: str = ""
    boots: int = 0
    wall_s: float = 0.0
    final_fsck_rc: int | None = None
    failures: list = field(default_factory=list)

    def lost(self) -> list[float]:
        return [c.lost_s for c in self.cuts]

    def summary(self) -> dict:
        lost = self.lost()
        return {
            "cuts": len(self.cuts), "lost_s_max": max(lost, default=0.0),
            "lost_s_median": statistics.median(lost) if lost else 0.0,
            "lost_written_s_max": max((c.lost_written_s for c in self.cuts), default=0.0),
            "lost_written_s_median": statistics.median([c.lost_written_s for c in self.cuts]) if self.cuts else 0.0,
            "state_loadable": sum(c.state in ("loaded", "absent") for c in self.cuts),
            "state_loaded": sum(c.state == "loaded" for c in self.cuts),
            "journal_recovered": sum(c.journal_recovered for c in self.cuts),
            "fsck_clean": sum(c.fsck_rc == 0 for c in self.cuts),
            "torn_tails": sum(c.torn_tail for c in self.cuts), "corrupt": sum(c.corrupt for c in self.cuts),
            "max_lag_s": max((c.max_lag_s for c in self.cuts), default=0.0),
            "failures": len(self.failures) + sum(len(c.failures) for c in self.cuts),
        }

    def lines(self) -> list[str]:
        out = [f"{'cut':>3} {'run s':>6} {'fed s':>6} {'lost s':>7} {'written':>7} {'rec. to':>7} {'lag':>6} {'unread':>6} "
               f"{'imu fed/dec':>11} "
               f"{'files':>5} {'torn':>4} {'state':>8} {'fsck':>4} {'replay':>6}"]
        for c in self.cuts:
            out.append(f"{c.index:>3} {c.run_s:>6.2f} {c.fed_s:>6.2f} {c.lost_s:>7.3f} {c.lost_written_s:>7.3f} "
                       f"{c.recorded_to_s:>7.3f} {c.max_lag_s:>6.3f} {c.unread_max:>6} {c.imu_frames_fed:>5}/{c.imu_frames_decoded:<5} "
                       f"{c.files:>5} {c.torn_tail:>4} {c.state[:8]:>8} {c.fsck_rc!s:>4} "
                       f"{'yes' if c.journal_recovered else 'no':>6}" + (f"  FAIL {c.failures}" if c.failures else ""))
        s = self.summary()
        out.append(f"{s['cuts']} cuts ({self.kernel}, disk cache={self.cache_mode}, flush_period_s "
                   f"{self.flush_period_s}): input read by the daemon and lost max {s['lost_s_max']:.3f} s, median "
                   f"{s['lost_s_median']:.3f} s (bound {self.loss_bound_s} s); written and lost max "
                   f"{s['lost_written_s_max']:.3f} s, median {s['lost_written_s_median']:.3f} s; state loadable "
                   f"{s['state_loadable']}/{s['cuts']} (loaded {s['state_loaded']}); journal recovered at "
                   f"{s['journal_recovered']} mounts; e2fsck clean {s['fsck_clean']}/{s['cuts']}, final "
                   f"{self.final_fsck_rc}; torn last records {s['torn_tails']}, corrupt {s['corrupt']}; "
                   f"{self.boots} boots in {self.wall_s:.0f} s")
        return out


def cannot_run_reason() -> str | None:
    """None if QEMU (or a way to install it) and mkfs.ext4 are here, else why not."""
    if not vcan_guest.shutil.which(vcan_guest.QEMU):
        try:
            vcan_guest.Apt().check_usable()
        except vcan_guest.PrepareError as exc:
            return f"{vcan_guest.QEMU} is missing and cannot be installed: {exc}"
    if mkfs() is None:
        return "neither mkfs.ext4 nor mke2fs (e2fsprogs) is installed"
    return None


def mkfs() -> str | None:
    for name in ("mkfs.ext4", "mke2fs"):
        path = vcan_guest.shutil.which(name) or next((p for p in (f"/sbin/{name}", f"/usr/sbin/{name}")
                                                      if os.access(p, os.X_OK)), None)
        if path:
            return path
    return None


def make_image(path: Path, mib: int = IMAGE_MIB) -> None:
    with open(path, "wb") as fh:
        fh.truncate(mib << 20)
    tool = mkfs()
    if tool is None:
        raise VmCutError("neither mkfs.ext4 nor mke2fs (e2fsprogs) is installed")
    args = [tool, "-F", "-q", "-E", "lazy_itable_init=0,lazy_journal_init=0"]
    if tool.endswith("mke2fs"):
        args += ["-t", "ext4"]
    res = subprocess.run([*args, str(path)], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise VmCutError(f"{' '.join(args)} {path} failed (exit {res.returncode}): {res.stderr.strip()}")


def disk_cache_mode(path: Path) -> str:
    """``none`` (O_DIRECT: QEMU bypasses the host's page cache) where this filesystem allows it."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_DIRECT)
    except OSError:
        return "writethrough"
    os.close(fd)
    return "none"


def _guest_python() -> str:
    venv = REPO / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def _config_text(folder: Path, model, flush_period_s: float, save_period_s: float) -> str:
    from odonetlab.faults.daemon_proc import write_config

    cfg = write_config(folder, model, "@IMU_PORT@", "@GNSS_PORT@",
                       output={"interface": "candump-log", "log_path": f"{RUN_DIR}/can.log", "channel": "can0"},
                       recorder={"directory": f"{MOUNT}/{REC_REL}", "flush_period_s": flush_period_s},
                       persistence={"state_file": f"{MOUNT}/{STATE_REL}", "save_period_s": save_period_s},
                       health={"metrics_file": f"{RUN_DIR}/metrics.json", "metrics_period_s": 0.5})
    return cfg.read_text()


def _feed_log(path: Path) -> list[tuple[float, int, int, int]]:
    """(t, source, bytes written so far, bytes of them not read by the daemon yet) per write."""
    out = []
    if path.is_file():
        for ln in path.read_text().splitlines():
            parts = ln.split()
            if len(parts) == 4:  # a line cut by the kill is incomplete
                out.append((float(parts[0]), int(parts[1]), int(parts[2]), int(parts[3])))
    return out


def judge_cut(cut: Cut, feed_dir: Path, readout_dir: Path, known_files: set[str], records, loss_bound_s: float) -> None:
    """Fill ``cut`` from the boot that fed (``feed_dir``) and the next boot's readout."""
    from odonetd.persist import try_load_state
    from odonetd.recorder import ReadStats, read_recording

    log = _feed_log(feed_dir / "feed.log")
    if not log:
        cut.failures.append("the feeder logged no write")
        return
    t_cut = log[-1][0]
    cut.fed_s = t_cut - log[0][0]
    cut.imu_frames_fed = sum(1 for _t, src, _n, _u in log if src == 1)
    cut.unread_max = max(u for *_x, u in log)
    with contextlib.suppress(OSError, ValueError):
        m = json.loads((feed_dir / "metrics.json").read_text())
        cut.imu_frames_decoded = int(m.get("counters", {}).get("imu.link.frames_ok", 0))
    expected = {1: bytearray(), 2: bytearray()}
    for src, _t, data in records[cut.start_record:]:
        expected[src] += data
    fed_total = {1: 0, 2: 0}
    for _t, src, total, _u in log:
        fed_total[src] = total
    rec_files = sorted(p for p in (readout_dir / "rec").glob("*.orec") if p.name not in known_files) \
        if (readout_dir / "rec").is_dir() else []
    cut.files = len(rec_files)
    stats = ReadStats()
    got = {1: bytearray(), 2: bytearray()}
    ends: dict[int, list[tuple[int, float]]] = {1: [], 2: []}
    try:
        for f in rec_files:
            for r in read_recording(f, stats):
                sid = {"imu": 1, "gnss": 2}.get(r.source)
                if sid is not None:
                    got[sid] += r.payload
                    ends[sid].append((len(got[sid]), r.t_rx))
    except Exception as exc:  # the recording must always read back
        cut.failures.append(f"reading the recording raised {exc!r}")
        return
    cut.torn_tail, cut.corrupt = stats.torn_tail, stats.corrupt
    if stats.corrupt or stats.bad_files or stats.torn_tail > max(1, len(rec_files)):
        cut.failures.append(f"damaged recording: {stats}")
    cut.records = sum(len(v) for v in ends.values())
    last_rx = max((e[-1][1] for e in ends.values() if e), default=None)
    cut.recorded_to_s = t_cut - last_rx if last_rx is not None else cut.fed_s
    lost = lost_written = 0.0
    for sid in (1, 2):
        name = SOURCES[sid]
        fed = bytes(expected[sid][:fed_total[sid]])
        rec = bytes(got[sid])
        cut.fed_bytes[name], cut.recorded_bytes[name] = len(fed), len(rec)
        if fed[:len(rec)] != rec:
            cut.failures.append(f"{name}: the recording is not a prefix of what was written")
            continue
        writes = [(t, total) for t, s, total, _u in log if s == sid]
        first_missing = next((t for t, total in writes if total > len(rec)), None)
        written_age = 0.0 if first_missing is None else t_cut - first_missing
        lost_written = max(lost_written, written_age)
        # read by the daemon: written minus its port's unread bytes, known at each write; a byte
        # first counted as read at a write was read after the write before it (the older time
        # is taken: the age is overestimated by at most one write interval) and after it was
        # written (so never older than written_age)
        prev_t = None
        cut.lost_by_source[name] = 0.0
        for t, _s, total, unread in (x for x in log if x[1] == sid):
            if total - unread > len(rec):
                cut.lost_by_source[name] = min(written_age, t_cut - (prev_t if prev_t is not None else t))
                lost = max(lost, cut.lost_by_source[name])
                break
            prev_t = t
        i = 0
        for end, t_rx in ends[sid]:  # receive time minus the time its last byte was written
            while i < len(writes) and writes[i][1] < end:
                i += 1
            if i < len(writes):
                cut.max_lag_s = max(cut.max_lag_s, t_rx - writes[i][0])
    cut.lost_s, cut.lost_written_s = lost, lost_written
    if lost > loss_bound_s:
        cut.failures.append(f"input the daemon had read more than {loss_bound_s} s before the cut lost: {lost:.3f} s")
    state_path = readout_dir / "state.json"
    if state_path.is_file():
        st, why = try_load_state(state_path)
        cut.state = "loaded" if st is not None else f"refused: {why}"
        if st is None:
            cut.failures.append(f"state file refused: {why}")
    else:
        cut.state = "absent"


def judge_readout(cut: Cut, feed_dir: Path, next_dir: Path, known_files: set[str], records,
                  loss_bound_s: float) -> None:
    """Judge ``cut`` (fed in ``feed_dir``) from the next boot's folder: its mount, e2fsck,
    readout and its daemon's view of the saved state."""
    mount_info = json.loads((next_dir / "mount.json").read_text())
    fsck = json.loads((next_dir / "fsck.json").read_text())
    cut.fsck_rc = fsck["rc"]
    if fsck["rc"] != 0:
        cut.failures.append(f"e2fsck -fn after the journal replay: exit {fsck['rc']}: {fsck['output'][-600:]}")
    cut.journal_recovered = any("recovery complete" in ln for ln in mount_info["kernel"])
    judge_cut(cut, feed_dir, next_dir / "readout", known_files, records, loss_bound_s)
    metrics = json.loads((next_dir / "metrics.json").read_text()) if (next_dir / "metrics.json").is_file() else None
    if metrics is not None:
        refused = metrics.get("counters", {}).get("persist.load_refused", 0) > 0
        cut.state_refused_by_daemon = refused
        if refused:
            cut.failures.append("the next daemon refused the saved state")


def rejudge(workdir: Path, result_json: Path) -> VmCutResult:
    """Judge again, with this code, the cuts of a run kept in ``workdir`` (``--workdir``) whose
    result is ``result_json`` (``--json``): the boots' folders hold all the evidence."""
    from odonetlab.faults.vm_power_cut_guest import read_records

    old = json.loads(Path(result_json).read_text())
    share = Path(workdir) / "share"
    records = read_records(share / "records.bin")
    res = VmCutResult(**{k: old[k] for k in ("cache_mode", "flush_period_s", "save_period_s", "loss_bound_s",
                                              "kernel", "boots", "wall_s", "final_fsck_rc", "failures")})
    for c in old["cuts"]:
        b = c["index"]
        feed_dir = share / f"boot-{b:02d}"
        known = {n for n, _size in json.loads((feed_dir / "fsck.json").read_text())["rec_files"]}
        cut = Cut(b, c["run_s"], c["start_record"], boot_to_feed_s=c["boot_to_feed_s"])
        judge_readout(cut, feed_dir, share / f"boot-{b + 1:02d}", known, records, res.loss_bound_s)
        res.cuts.append(cut)
    return res


def _boot(cmd: list[str], share: Path, image: Path, cache_mode: str, memory_mib: int, smp: int):
    return vcan_guest.prepare_boot(cmd, memory_mib=memory_mib, smp=smp, shares=(share,), extra_args=(
        "-drive", f"file={image},if=virtio,format=raw,cache={cache_mode},aio=threads"))


def run_vm_power_cuts(workdir: Path, cuts: int, *, seed: int = 1, run_s: tuple[float, float] = (1.0, 10.0),
                      flush_period_s: float = 0.5, save_period_s: float = 1.0, loss_bound_s: float | None = None,
                      boot_timeout_s: float = 300.0, memory_mib: int = 1536, smp: int = 2, speed: float = 0.5,
                      log=print) -> VmCutResult:
    """``cuts`` power cuts (``cuts + 1`` boots). Raises :class:`VmCutError` or
    ``vcan_guest.PrepareError`` when a boot cannot be made to feed at all."""
    from odonetlab.faults import inputs as fi
    from odonetlab.faults.model import standin_model

    t0 = time.monotonic()
    workdir = Path(workdir)
    share = workdir / "share"
    share.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    res = VmCutResult(flush_period_s=flush_period_s, save_period_s=save_period_s,
                      loss_bound_s=loss_bound_s if loss_bound_s is not None else flush_period_s + 0.5)
    model = standin_model(share / "model")
    drive, _ = fi.simulate_drive(workdir / "drive")
    recs = [(r.source, r.t_rx, r.data) for r in fi.records_of(drive) if r.source in ("imu", "gnss")]
    write_records(share / "records.bin", recs)
    records = [({"imu": 1, "gnss": 2}[s], t, d) for s, t, d in recs]
    span = records[-1][1] - records[0][1]
    config = _config_text(workdir / "cfg", model, flush_period_s, save_period_s)
    image = workdir / "disk.img"
    make_image(image)
    res.cache_mode = disk_cache_mode(image)
    known: set[str] = set()
    pending: Cut | None = None
    for b in range(cuts + 1):
        out = share / f"boot-{b:02d}"
        out.mkdir()
        start = 0
        while records[start][1] - records[0][1] < rng.uniform(0.0, max(0.0, span - run_s[1] - 5.0)):
            start += 1
        plan = {"out": str(out), "mount": MOUNT, "device": "/dev/vda", "rec_dir": REC_REL, "state_file": STATE_REL,
                "readout_only": b == cuts, "run_dir": RUN_DIR, "config": config, "records": str(share / "records.bin"),
                "start": start, "ready_timeout_s": 180.0, "metrics_file": f"{RUN_DIR}/metrics.json", "speed": speed}
        (out / "plan.json").write_text(json.dumps(plan))
        boot = _boot([_guest_python(), str(GUEST_SCRIPT), str(out / "plan.json")], share, image, res.cache_mode,
                     memory_mib, smp)
        res.kernel = boot.files.kernel_release
        res.boots += 1
        t_boot = time.monotonic()
        cut = Cut(b, rng.uniform(*run_s), start) if b < cuts else None
        try:
            with open(boot.qemu_err, "wb") as err:
                proc = subprocess.Popen(boot.argv, stdin=subprocess.DEVNULL, stdout=err, stderr=err)
            try:
                fed = False
                while proc.poll() is None and time.monotonic() - t_boot < boot_timeout_s:
                    if cut is not None and (out / "feeding.json").is_file():
                        fed = True
                        break
                    time.sleep(0.05)
                if fed:
                    cut.boot_to_feed_s = time.monotonic() - t_boot
                    time.sleep(cut.run_s)
                    proc.send_signal(signal.SIGKILL)  # the power cut: no shutdown, no sync
                proc.wait(timeout=0 if fed else max(1.0, boot_timeout_s - (time.monotonic() - t_boot)))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            mount_info = json.loads((out / "mount.json").read_text()) if (out / "mount.json").is_file() else None
            fsck = json.loads((out / "fsck.json").read_text()) if (out / "fsck.json").is_file() else None
            if mount_info is None or fsck is None or mount_info["rc"] != 0:
                raise VmCutError(f"boot {b}: the image was not mounted and read out "
                                 f"(mount {mount_info}, guest rc {boot.rc()}):\n{boot.describe_failure()}")
            if pending is not None:  # the readout of the previous cut
                judge_readout(pending, share / f"boot-{b - 1:02d}", out, known, records, res.loss_bound_s)
                res.cuts.append(pending)
                log(f"cut {pending.index + 1}/{cuts}: ran {pending.fed_s:.2f} s, lost {pending.lost_s:.3f} s, "
                    f"recorded to {pending.recorded_to_s:.3f} s before the cut, state {pending.state}, "
                    f"fsck {pending.fsck_rc}, journal recovered {pending.journal_recovered}"
                    + (f", FAILURES {pending.failures}" if pending.failures else ""))
                pending = None
            known = {name for name, _size in fsck["rec_files"]}
            if b == cuts:
                res.final_fsck_rc = fsck["rc"]
                if boot.rc() != 0:
                    res.failures.append(f"the read-out boot ended with {boot.rc()}")
                break
            if not (out / "feeding.json").is_file():
                why = next((f"{p.name}: {p.read_text()}" for p in (out / "no_ready.json", out / "mount2.json")
                            if p.is_file()), f"guest rc {boot.rc()}")
                log_tail = (out / "daemon.log").read_text(errors="replace")[-2000:] if (out / "daemon.log").is_file() else ""
                raise VmCutError(f"boot {b}: the daemon never recorded ({why}); daemon log:\n{log_tail}\n"
                                 f"{boot.describe_failure()}")
            pending = cut
        finally:
            boot.cleanup()
    res.wall_s = time.monotonic() - t0
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cuts", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--run-min", type=float, default=1.0, help="shortest recording before a cut, s")
    ap.add_argument("--run-max", type=float, default=10.0, help="longest recording before a cut, s")
    ap.add_argument("--flush-period", type=float, default=0.5, help="the recorder's flush_period_s")
    ap.add_argument("--speed", type=float, default=0.5, help="feed the drive at this fraction of real time")
    ap.add_argument("--smp", type=int, default=2, help="guest vCPUs")
    ap.add_argument("--workdir", type=Path, help="keep the image and the readouts here")
    ap.add_argument("--json", type=Path, help="write the result here")
    ap.add_argument("--rejudge", type=Path, metavar="RESULT_JSON",
                    help="judge again the run kept in --workdir whose result is RESULT_JSON (no boot)")
    args = ap.parse_args(argv)
    work = args.workdir or Path(tempfile.mkdtemp(prefix="odonetd-vm-cut-"))
    try:
        if args.rejudge:
            res = rejudge(work, args.rejudge)
        else:
            res = run_vm_power_cuts(work, args.cuts, seed=args.seed, run_s=(args.run_min, args.run_max),
                                    flush_period_s=args.flush_period, speed=args.speed, smp=args.smp)
    except (VmCutError, vcan_guest.PrepareError) as exc:
        print(f"vm_power_cut: ERROR: {exc}", file=sys.stderr)
        return 2
    print("\n".join(res.lines()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": res.summary(), **asdict(res)}, indent=1))
    print(f"image and readouts: {work}")
    bad = res.failures or any(c.failures for c in res.cuts)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
