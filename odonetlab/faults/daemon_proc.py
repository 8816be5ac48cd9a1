"""Running the real daemon (``odonetd run --config ...``) as a subprocess for fault tests.

- :func:`write_config`: a config file for a box on given serial ports, with its state, log,
  recording and metrics paths in one folder (mode 0600, as the daemon requires);
- :class:`NotifyListener`: systemd's end of ``NOTIFY_SOCKET`` (a datagram socket read by a
  thread; every datagram timestamped);
- :func:`start_daemon`: ``python -m odonetd run`` with NOTIFY_SOCKET and WATCHDOG_USEC;
- :class:`ForkServer`: a process that has imported the daemon once and forks a fresh
  ``odonetd run`` per request (about 50 ms instead of 1.5 s of interpreter and onnxruntime
  start-up), for the power-cut test's dozens of start / SIGKILL cycles;
- :class:`Feeder`: writes records to file descriptors at their recorded spacing (real time), in
  a thread, logging what was written when;
- :func:`proc_sample`: CPU time and resident memory from /proc; :func:`socket_families`: the
  address families of a process's sockets from /proc/PID/fd and /proc/net.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import yaml

from odonetlab.faults.inputs import box_config

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


def write_config(folder: str | Path, model: tuple[Path, Path], imu_port: str, gnss_port: str, *,
                 output: dict | None = None, **sections) -> Path:
    """``folder/odonetd.yaml`` for the simulated box on ``imu_port`` / ``gnss_port``.

    Defaults: CAN output to ``folder/can.log`` (candump), recorder in ``folder/rec`` flushed
    every second, state in ``folder/state.json`` saved every 2 s, metrics every 0.2 s.
    ``sections`` are merged into the top-level sections (dicts are updated one level deep).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    base = {
        "inputs": {"imu": {"port": imu_port}, "gnss": {"port": gnss_port}},
        "output": output or {"interface": "candump-log", "log_path": str(folder / "can.log"), "channel": "can0"},
        "recorder": {"enabled": True, "directory": str(folder / "rec"), "flush_period_s": 1.0},
        "persistence": {"state_file": str(folder / "state.json"), "save_period_s": 2.0},
        "health": {"metrics_file": str(folder / "metrics.json"), "metrics_period_s": 0.2},
    }
    for k, v in sections.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            for kk, vv in v.items():
                if isinstance(vv, dict) and isinstance(base[k].get(kk), dict):
                    base[k][kk] = {**base[k][kk], **vv}
                else:
                    base[k][kk] = vv
        else:
            base[k] = v
    cfg = box_config(model[0], model[1], **base)
    path = folder / "odonetd.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    path.chmod(0o600)
    return path


class NotifyListener:
    """systemd's end of NOTIFY_SOCKET: receives and timestamps every datagram in a thread."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.path))
        self.sock.settimeout(0.05)
        self.got: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True, name="notify")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            # stamped when it came, after recv returns: a stamp taken before the call (as in
            # ``(time.monotonic(), recv())``) is up to the 50 ms timeout early, so a READY=1 that
            # came within 50 ms of a fork read as older than the fork and was ignored
            self.got.append((time.monotonic(), data.decode(errors="replace")))

    def wait_for(self, text: str, timeout: float, since: float = 0.0) -> float | None:
        """Monotonic time of the first datagram after ``since`` holding ``text``, or None."""
        end = time.monotonic() + timeout
        while True:
            for t, g in list(self.got):
                if t >= since and text in g:
                    return t
            if time.monotonic() >= end:
                return None
            time.sleep(0.01)

    def pings(self, since: float = 0.0) -> list[float]:
        return [t for t, g in list(self.got) if t >= since and "WATCHDOG=1" in g.split("\n")]

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=1)
        self.sock.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def daemon_env(notify_path: str | Path | None, watchdog_usec: int | None = None, **extra: str) -> dict:
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    env.pop("WATCHDOG_USEC", None)
    env.pop("WATCHDOG_PID", None)
    if notify_path is not None:
        env["NOTIFY_SOCKET"] = str(notify_path)
    if watchdog_usec is not None:
        env["WATCHDOG_USEC"] = str(int(watchdog_usec))
    env.update(extra)
    return env


def start_daemon(config: str | Path, notify_path: str | Path | None = None, *, watchdog_usec: int | None = None,
                 cwd: str | Path | None = None, log_path: str | Path | None = None,
                 argv_prefix: Iterable[str] | None = None, **env_extra: str) -> subprocess.Popen:
    """``python -m odonetd run --config CONFIG`` (stdout+stderr to ``log_path`` or a pipe)."""
    argv = [*(argv_prefix or (PYTHON, "-m", "odonetd")), "run", "--config", str(config)]
    out = open(log_path, "wb") if log_path is not None else subprocess.PIPE
    try:
        return subprocess.Popen(argv, env=daemon_env(notify_path, watchdog_usec, **env_extra), stdout=out,
                                stderr=subprocess.STDOUT, cwd=str(cwd) if cwd else None)
    finally:
        if log_path is not None:
            out.close()


# ---------------------------------------------------------------------------------------------
# Fork server

_FORK_SERVER = r"""
import os, sys, signal, json
# what `odonetd run` imports, loaded once here
import numpy, onnxruntime, can, serial, yaml, pyubx2  # noqa
import odonetd.cli, odonetd.daemon, odonetd.core, odonetd.speed.model, odonetd.io.can_output  # noqa
signal.signal(signal.SIGCHLD, signal.SIG_DFL)
print("ready", flush=True)
for line in sys.stdin:
    req = json.loads(line)
    if req.get("cmd") == "reap":
        out = []
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            out.append([pid, status])
        print(json.dumps(out), flush=True)
        continue
    pid = os.fork()
    if pid == 0:
        try:
            os.setsid()
            for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(k, None)
            os.environ.update(req.get("env", {}))
            fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
            os.dup2(fd, 1); os.dup2(fd, 2); os.close(fd)
            devnull = os.open(os.devnull, os.O_RDONLY); os.dup2(devnull, 0); os.close(devnull)
            sys.stdin = open(os.devnull)
            sys.argv = ["odonetd", *req["argv"]]
            rc = odonetd.cli.main(req["argv"])
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else 1
        except BaseException:
            import traceback; traceback.print_exc(); rc = 70
        sys.stdout.flush(); sys.stderr.flush()
        os._exit(int(rc or 0))
    print(pid, flush=True)
"""


class ForkServer:
    """Forks ``odonetd run`` children from a process that imported the daemon once."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([PYTHON, "-c", _FORK_SERVER], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=str(REPO))
        line = self.proc.stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"fork server did not start: {line!r}")
        self.children: set[int] = set()

    def run(self, config: str | Path, log: str | Path, notify_path: str | Path | None = None,
            watchdog_usec: int | None = None) -> int:
        env = {}
        if notify_path is not None:
            env["NOTIFY_SOCKET"] = str(notify_path)
        if watchdog_usec is not None:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
        self.proc.stdin.write(json.dumps({"argv": ["run", "--config", str(config)], "env": env,
                                          "log": str(log)}) + "\n")
        self.proc.stdin.flush()
        pid = int(self.proc.stdout.readline())
        self.children.add(pid)
        return pid

    def reap(self) -> dict[int, int]:
        """Exit statuses (as os.waitpid gives them) of the children that ended."""
        self.proc.stdin.write('{"cmd": "reap"}\n')
        self.proc.stdin.flush()
        done = {int(p): int(s) for p, s in json.loads(self.proc.stdout.readline())}
        self.children -= set(done)
        return done

    def close(self) -> None:
        for pid in list(self.children):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()


def reap(daemon: subprocess.Popen, feeder: "Feeder | None" = None) -> None:
    """The teardown of a run, whatever happened in it: the feeder stopped, the daemon killed and
    waited for if it still runs."""
    if feeder is not None:
        feeder.stop()
    if daemon.poll() is None:
        daemon.kill()
        daemon.wait()


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


# ---------------------------------------------------------------------------------------------
# Feeding


@dataclass
class FeedLog:
    """What a feeder wrote: per source, (monotonic time after the write, bytes so far)."""

    marks: dict[str, list[tuple[float, int]]] = field(default_factory=lambda: {"imu": [], "gnss": []})
    data: dict[str, bytearray] = field(default_factory=lambda: {"imu": bytearray(), "gnss": bytearray()})

    def bytes_before(self, source: str, t: float) -> int:
        n = 0
        for tm, k in self.marks[source]:
            if tm > t:
                break
            n = k
        return n


class Feeder:
    """Writes ``records`` (imu/gnss) to ``sinks`` at their recorded spacing, in a thread.

    ``sinks`` maps a source to a file descriptor or to a callable taking bytes (a proxy's send).
    ``speed`` > 1 feeds faster than real time. ``t_offset_s`` skips the records before that drive
    time. The log of what was written is in :attr:`log`.
    """

    def __init__(self, records, sinks: dict, *, speed: float = 1.0, t_offset_s: float = 0.0,
                 loop: bool = False) -> None:
        self.records = [r for r in records if r.source in sinks]
        t0 = self.records[0].t_rx if self.records else 0.0
        self.records = [r for r in self.records if r.t_rx - t0 >= t_offset_s]
        self.sinks = sinks
        self.speed = speed
        self.log = FeedLog()
        self.errors: list[str] = []
        self._stop = threading.Event()
        self.started: float | None = None
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="feeder")

    def _write(self, source: str, data: bytes) -> None:
        sink = self.sinks[source]
        if callable(sink):
            sink(data)
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(sink, view)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            view = view[n:]

    def _run(self) -> None:
        if not self.records:
            self.done.set()
            return
        t0_rec = self.records[0].t_rx
        self.started = t0 = time.monotonic()
        try:
            for r in self.records:
                if self._stop.is_set():
                    break
                d = (r.t_rx - t0_rec) / self.speed - (time.monotonic() - t0)
                if d > 0 and self._stop.wait(d):
                    break
                self._write(r.source, r.data)
                buf = self.log.data[r.source]
                buf += r.data
                self.log.marks[r.source].append((time.monotonic(), len(buf)))
        except OSError as exc:
            self.errors.append(f"{type(exc).__name__}: {exc}")
        finally:
            self.done.set()

    def start(self) -> "Feeder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def elapsed(self) -> float:
        return 0.0 if self.started is None else time.monotonic() - self.started


# ---------------------------------------------------------------------------------------------
# /proc


@dataclass(frozen=True)
class ProcSample:
    t: float
    cpu_s: float  # user + system time of the process
    rss_kib: int
    threads: int


def proc_sample(pid: int) -> ProcSample | None:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            parts = fh.read().rsplit(")", 1)[1].split()
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    tick = os.sysconf("SC_CLK_TCK")
    cpu = (int(parts[11]) + int(parts[12])) / tick
    rss = threads = 0
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    return ProcSample(time.monotonic(), cpu, rss, threads)


_NET_TABLES = {
    "tcp": "AF_INET", "udp": "AF_INET", "raw": "AF_INET", "udplite": "AF_INET",
    "tcp6": "AF_INET6", "udp6": "AF_INET6", "raw6": "AF_INET6", "udplite6": "AF_INET6",
    "unix": "AF_UNIX", "netlink": "AF_NETLINK", "packet": "AF_PACKET",
}


def _inodes_of(table: str, pid: int) -> set[int]:
    p = Path(f"/proc/{pid}/net/{table}")
    try:
        lines = p.read_text().splitlines()[1:]
    except OSError:
        return set()
    out = set()
    for ln in lines:
        cols = ln.split()
        if table == "unix":
            idx = 6
        elif table == "netlink":
            idx = 9
        elif table == "packet":
            idx = 8
        else:
            idx = 9
        if len(cols) > idx and cols[idx].isdigit():
            out.add(int(cols[idx]))
    return out


def socket_families(pid: int) -> dict[int, str]:
    """inode -> address family of every socket the process holds ("unknown" when the inode is
    in no /proc/net table this kernel has, e.g. AF_CAN without CAN support)."""
    socks = []
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            socks.append(int(target[8:-1]))
    fam_of: dict[int, str] = {}
    for table, fam in _NET_TABLES.items():
        for ino in _inodes_of(table, pid):
            fam_of.setdefault(ino, fam)
    can = Path(f"/proc/{pid}/net/can/rcvlist_all")
    return {ino: fam_of.get(ino, "AF_CAN?" if can.exists() else "unknown") for ino in socks}


def read_metrics(path: str | Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


__all__ = ["Feeder", "FeedLog", "ForkServer", "NotifyListener", "ProcSample", "alive", "daemon_env",
           "proc_sample", "read_metrics", "socket_families", "start_daemon", "write_config"]
