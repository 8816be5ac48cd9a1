"""The guest side of a power cut under QEMU (run by :mod:`faults.vm_power_cut`, inside the guest).

    python -m odonetlab.faults.vm_power_cut_guest PLAN.json

Runs in the guest booted by ``tools/vcan_guest.py`` (chroot into the host root, this
repository's ``.venv``), as root, with the ext4 image on ``/dev/vda``. Stdlib only, so that the
guest spends its emulated CPU on the daemon. What it does, in order, each step leaving its
evidence in the plan's ``out`` folder (a 9p share: every write reaches the host at once, so it
survives the cut):

1. mount the image (the kernel replays the ext4 journal of the cut before) and note what the
   kernel said (``mount.json``: ``EXT4-fs`` lines of the kernel log);
2. copy the recording folder and the state file off the image into ``out/readout/`` (what the
   previous boot left, as a box finds it after the cut);
3. unmount and run ``e2fsck -fn`` on the device (``fsck.json``), mount again;
4. unless the plan says ``readout_only``: write the daemon's config (the ports are two ptys made
   here), start ``odonetd run`` with a NOTIFY_SOCKET, wait for READY=1, then write the plan's
   records to the ptys at their recorded spacing from record ``start``, appending after each
   write one line ``t_monotonic source bytes_so_far unread`` to ``out/feed.log`` (``unread``:
   the bytes of that port's input queue the daemon has not read yet, FIONREAD on the pty) (``speed`` below 1
   spreads them over more time: the emulated guest runs the daemon about 20 times slower
   than the host); ``out/feeding.json``
   says when feeding began. It feeds until the host kills the machine (QEMU is killed: there
   is no shutdown, the guest's page cache and the daemon's buffers are lost).

Exit codes: 0 (readout only, done), 2 mount failed, 3 the daemon exited before READY=1 or did
not send it within ``ready_timeout_s``, 4 the records ran out before the kill.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

REC = struct.Struct("<BdI")  # source (1 imu, 2 gnss), t_rx, length; then the bytes
SOURCES = {1: "imu", 2: "gnss"}


def read_records(path: str | Path) -> list[tuple[int, float, bytes]]:
    data = Path(path).read_bytes()
    out, pos = [], 0
    while pos < len(data):
        src, t, n = REC.unpack_from(data, pos)
        pos += REC.size
        out.append((src, t, data[pos:pos + n]))
        pos += n
    return out


def write_records(path: str | Path, records) -> None:
    """``records``: (source name, t_rx, bytes) for imu/gnss (the host's side of :func:`read_records`)."""
    ids = {v: k for k, v in SOURCES.items()}
    with open(path, "wb") as fh:
        for src, t, data in records:
            fh.write(REC.pack(ids[src], t, len(data)) + data)


def _json(path: Path, obj) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def _kernel_lines(after: int) -> tuple[list[str], int]:
    res = subprocess.run(["dmesg"], capture_output=True, text=True, check=False)
    lines = res.stdout.splitlines()
    return [ln for ln in lines[after:] if "EXT4-fs" in ln or "JBD2" in ln], len(lines)


def mount(dev: str, mnt: Path) -> subprocess.CompletedProcess:
    mnt.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "ext4", dev, str(mnt)], capture_output=True, text=True, check=False)


def readout(mnt: Path, rec_rel: str, state_rel: str, out: Path) -> dict:
    dest = out / "readout"
    dest.mkdir(parents=True, exist_ok=True)
    files = []
    src = mnt / rec_rel
    if src.is_dir():
        (dest / "rec").mkdir(exist_ok=True)
        for p in sorted(src.iterdir()):
            if p.is_file():
                shutil.copyfile(p, dest / "rec" / p.name)
                files.append([p.name, p.stat().st_size])
    state = mnt / state_rel
    if state.is_file():
        shutil.copyfile(state, dest / "state.json")
    others = sorted(str(p.relative_to(mnt)) for p in mnt.rglob("*") if p.is_file()
                    and p.parent != src and p != state)
    return {"rec_files": files, "state": state.is_file(), "other_files": others}


class Feeder(threading.Thread):
    def __init__(self, records, fds: dict[int, int], log_path: Path, speed: float = 1.0,
                 slaves: dict[int, int] | None = None) -> None:
        super().__init__(daemon=True, name="feeder")
        self.records, self.fds, self.speed = records, fds, speed
        self.slaves = slaves or {}
        self.log_fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self.error: str | None = None

    def run(self) -> None:
        totals = {1: 0, 2: 0}
        t0_rec = self.records[0][1]
        t0 = time.monotonic()
        try:
            for src, t, data in self.records:
                d = (t - t0_rec) / self.speed - (time.monotonic() - t0)
                if d > 0:
                    time.sleep(d)
                view = memoryview(data)
                while view:
                    view = view[os.write(self.fds[src], view):]
                totals[src] += len(data)
                unread = 0
                if src in self.slaves:  # bytes written that the daemon has not read yet (the pty's input queue)
                    unread = struct.unpack("i", fcntl.ioctl(self.slaves[src], termios.FIONREAD, b"\0" * 4))[0]
                os.write(self.log_fd, f"{time.monotonic():.6f} {src} {totals[src]} {unread}\n".encode())
        except OSError as exc:
            self.error = f"{type(exc).__name__}: {exc}"


def _threads(pid: int) -> list[dict]:
    """The daemon's threads as the kernel sees them: name, state, where it waits."""
    out = []
    for task in sorted(Path(f"/proc/{pid}/task").glob("*")):
        info = {"tid": task.name}
        for key in ("comm", "wchan", "stack"):
            try:
                info[key] = (task / key).read_text().strip()
            except OSError:
                pass
        try:
            info["state"] = (task / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            pass
        out.append(info)
    return out


def main(argv: list[str]) -> int:
    plan = json.loads(Path(argv[0]).read_text())
    out = Path(plan["out"])
    out.mkdir(parents=True, exist_ok=True)
    mnt = Path(plan["mount"])
    dev = plan["device"]

    _, n0 = _kernel_lines(0)
    t_mount = time.monotonic()
    res = mount(dev, mnt)
    mount_s = time.monotonic() - t_mount
    lines, n1 = _kernel_lines(n0)
    _json(out / "mount.json", {"rc": res.returncode, "stderr": res.stderr, "kernel": lines, "mount_s": mount_s})
    if res.returncode != 0:
        return 2
    info = readout(mnt, plan["rec_dir"], plan["state_file"], out)
    subprocess.run(["umount", str(mnt)], check=True)
    fsck = subprocess.run(["e2fsck", "-fn", dev], capture_output=True, text=True, check=False)
    _json(out / "fsck.json", {"rc": fsck.returncode, "output": fsck.stdout + fsck.stderr, **info})
    if plan.get("readout_only"):
        return 0
    res = mount(dev, mnt)
    if res.returncode != 0:
        _json(out / "mount2.json", {"rc": res.returncode, "stderr": res.stderr})
        return 2

    run = Path(plan["run_dir"])
    run.mkdir(parents=True, exist_ok=True)
    fds, names, slaves = {}, {}, {}
    for src in (1, 2):
        m, s = os.openpty()
        fds[src], names[src], slaves[src] = m, os.ttyname(s), s
    cfg_text = plan["config"].replace("@IMU_PORT@", names[1]).replace("@GNSS_PORT@", names[2])
    cfg = run / "odonetd.yaml"
    cfg.write_text(cfg_text)
    cfg.chmod(0o600)
    notify_path = run / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify_path))
    env = {**os.environ, "NOTIFY_SOCKET": str(notify_path)}
    t_start = time.monotonic()
    with open(out / "daemon.log", "wb") as log:
        daemon = subprocess.Popen([sys.executable, "-m", "odonetd", "run", "--config", str(cfg)], env=env,
                                  stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    sock.settimeout(0.5)
    ready = None
    while ready is None and time.monotonic() - t_start < plan["ready_timeout_s"] and daemon.poll() is None:
        try:
            if b"READY=1" in sock.recv(4096):
                ready = time.monotonic()
        except socket.timeout:
            pass
    if ready is None:
        _json(out / "no_ready.json", {"daemon_exit": daemon.poll(), "waited_s": time.monotonic() - t_start})
        return 3
    records = read_records(plan["records"])[plan["start"]:]
    feeder = Feeder(records, fds, out / "feed.log", plan.get("speed", 1.0), slaves)
    _json(out / "feeding.json", {"t_feed": time.monotonic(), "t_daemon_start": t_start, "t_ready": ready,
                                 "start": plan["start"], "pid": daemon.pid, "ports": names})
    feeder.start()
    n = 0
    while feeder.is_alive():
        feeder.join(1.0)
        n += 1
        metrics = Path(plan["metrics_file"])
        if metrics.is_file():  # the daemon's own counters (on tmpfs), for the host to read
            shutil.copyfile(metrics, out / "metrics.tmp")
            os.replace(out / "metrics.tmp", out / "metrics.json")
        if n % 3 == 0:
            _json(out / "threads.json", {"t": time.monotonic(), "threads": _threads(daemon.pid)})
    _json(out / "feed_end.json", {"error": feeder.error, "t": time.monotonic()})
    return 4


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
