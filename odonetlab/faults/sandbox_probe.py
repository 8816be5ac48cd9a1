"""Probe of a process's sandbox: tries what the unit's directives forbid and prints what happened.

    python -m odonetlab.faults.sandbox_probe [MARKER]    # one JSON object on stdout

Run by :mod:`faults.vm_sandbox_guest` in the guest: as a plain process of the daemon's user
(the control: an attempt the sandbox forbids must succeed there, or fail otherwise), as plain
root (for reference) and as the ``ExecStart=`` of a unit made of systemd/odonetd.service's own
directives. Stdlib only
(ctypes for the system calls Python does not wrap); attempts that would change the process for
the ones after them run in a forked child. Each attempt gives ``"ok"`` or the errno's name.
``MARKER``: a file in /tmp that the plain run creates first (PrivateTmp= must hide it).
"""

from __future__ import annotations

import ctypes
import errno
import json
import mmap
import os
import socket
import sys

libc = ctypes.CDLL(None, use_errno=True)
libc.mmap.restype = ctypes.c_void_p
libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
libc.munmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
libc.syscall.restype = ctypes.c_long
MAP_FAILED = ctypes.c_void_p(-1).value

# x86_64 system call numbers of the calls glibc has no wrapper for (or Python does not expose)
SYS_modify_ldt, SYS_uselib, SYS_finit_module, SYS_ioperm, SYS_swapoff, SYS_umount2, SYS_adjtimex = (
    154, 134, 313, 173, 168, 166, 159)
SYS_ptrace, SYS_unshare, SYS_personality, SYS_setuid = 101, 272, 135, 105
CLONE_NEWUSER, CLONE_NEWNS = 0x10000000, 0x00020000
READ_IMPLIES_EXEC = 0x0400000


def _err(e: int) -> str:
    return errno.errorcode.get(e, str(e))


def _sys(nr: int, *args) -> str:
    ctypes.set_errno(0)
    r = libc.syscall(ctypes.c_long(nr), *[ctypes.c_long(a) if isinstance(a, int) else a for a in args])
    return "ok" if r != -1 else _err(ctypes.get_errno())


def _in_child(fn) -> str:
    """fn() -> str, run in a forked child (it may change the process)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            out = fn()
        except OSError as exc:
            out = _err(exc.errno or 0)
        except BaseException as exc:  # noqa: BLE001 - reported, not raised, in the child
            out = f"raised {type(exc).__name__}: {exc}"
        os.write(w, out.encode())
        os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 4096):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    return data.decode()


def _try(fn) -> str:
    try:
        out = fn()
    except OSError as exc:
        return _err(exc.errno or 0)
    return out if isinstance(out, str) else "ok"


def _socket(family: int, kind: int, proto: int = 0):
    def f():
        socket.socket(family, kind, proto).close()
    return f


def _mmap_wx() -> str:
    ctypes.set_errno(0)
    p = libc.mmap(None, mmap.PAGESIZE, mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC,
                  mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS, -1, 0)
    if p in (None, MAP_FAILED):
        return _err(ctypes.get_errno())
    libc.munmap(p, mmap.PAGESIZE)
    return "ok"


def _mprotect_x() -> str:
    p = libc.mmap(None, mmap.PAGESIZE, mmap.PROT_READ | mmap.PROT_WRITE, mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS, -1, 0)
    if p in (None, MAP_FAILED):
        return "mmap RW failed: " + _err(ctypes.get_errno())
    ctypes.set_errno(0)
    r = libc.mprotect(p, mmap.PAGESIZE, mmap.PROT_READ | mmap.PROT_EXEC)
    e = ctypes.get_errno()
    libc.munmap(p, mmap.PAGESIZE)
    return "ok" if r == 0 else _err(e)


def _write(path: str):
    def f():
        with open(path, "w") as fh:
            fh.write("probe\n")
        os.unlink(path)
    return f


def _setuid_file(folder: str):
    def f():
        path = os.path.join(folder, "probe-suid")
        with open(path, "w"):
            pass
        try:
            os.chmod(path, 0o4755)
        finally:
            os.unlink(path)
    return f


def _status() -> dict:
    out = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            k, _, v = line.partition(":")
            if k in ("Uid", "Gid", "NoNewPrivs", "Seccomp", "Seccomp_filters", "CapBnd", "CapEff", "CapAmb"):
                out[k] = v.strip()
    return out


def _cgroup_limits() -> dict:
    try:
        with open("/proc/self/cgroup") as fh:
            path = fh.read().strip().split("::", 1)[-1]
    except OSError as exc:
        return {"error": _err(exc.errno or 0)}
    out = {"cgroup": path}
    for name in ("memory.max", "pids.max"):
        try:
            with open(f"/sys/fs/cgroup{path}/{name}") as fh:
                out[name] = fh.read().strip()
        except OSError as exc:
            out[name] = _err(exc.errno or 0)
    return out


def probe(marker: str | None) -> dict:
    state = os.environ.get("STATE_DIRECTORY", "/var/lib/odonetd")
    r: dict = {"status": _status(), "cgroup": _cgroup_limits(), "uid": os.getuid()}
    a = r["attempts"] = {}
    # RestrictAddressFamilies=AF_UNIX AF_CAN
    a["socket AF_UNIX"] = _try(_socket(socket.AF_UNIX, socket.SOCK_DGRAM))
    a["socket AF_CAN raw"] = _try(_socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW))
    a["socket AF_INET tcp"] = _try(_socket(socket.AF_INET, socket.SOCK_STREAM))
    a["socket AF_INET6 udp"] = _try(_socket(socket.AF_INET6, socket.SOCK_DGRAM))
    a["socket AF_PACKET raw"] = _try(_socket(socket.AF_PACKET, socket.SOCK_RAW))
    a["socket AF_NETLINK route"] = _try(_socket(socket.AF_NETLINK, socket.SOCK_RAW, 0))
    # MemoryDenyWriteExecute=yes
    a["mmap W+X"] = _mmap_wx()
    a["mprotect RW -> RX"] = _mprotect_x()
    # LockPersonality=yes, RestrictNamespaces=yes, RestrictRealtime=yes
    a["personality READ_IMPLIES_EXEC"] = _in_child(lambda: _sys(SYS_personality, READ_IMPLIES_EXEC))
    a["unshare user namespace"] = _in_child(lambda: _sys(SYS_unshare, CLONE_NEWUSER))
    a["unshare user+mount namespace"] = _in_child(lambda: _sys(SYS_unshare, CLONE_NEWUSER | CLONE_NEWNS))
    a["sched_setscheduler FIFO"] = _in_child(lambda: _try(lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))))
    # SystemCallFilter=~@debug @clock @cpu-emulation @resources @mount @swap @module @raw-io @obsolete @privileged
    a["ptrace TRACEME (@debug)"] = _in_child(lambda: _sys(SYS_ptrace, 0, 0, 0, 0))
    tx = ctypes.create_string_buffer(256)  # struct timex, modes 0: a read
    a["adjtimex read (@clock)"] = _sys(SYS_adjtimex, tx)
    ldt = ctypes.create_string_buffer(64)
    a["modify_ldt read (@cpu-emulation)"] = _sys(SYS_modify_ldt, 0, ldt, 64)
    a["sched_setaffinity (@resources)"] = _try(lambda: os.sched_setaffinity(0, os.sched_getaffinity(0)))
    a["umount2 /nonexistent (@mount)"] = _sys(SYS_umount2, ctypes.c_char_p(b"/nonexistent-probe"), 0)
    a["swapoff /nonexistent (@swap)"] = _sys(SYS_swapoff, ctypes.c_char_p(b"/nonexistent-probe"))
    a["finit_module fd -1 (@module)"] = _sys(SYS_finit_module, -1, ctypes.c_char_p(b""), 0)
    a["ioperm off (@raw-io)"] = _in_child(lambda: _sys(SYS_ioperm, 0x80, 1, 0))
    a["uselib /nonexistent (@obsolete)"] = _sys(SYS_uselib, ctypes.c_char_p(b"/nonexistent-probe"))
    a["setuid own uid (@privileged)"] = _in_child(lambda: _sys(SYS_setuid, os.getuid()))
    # ProtectSystem=strict, StateDirectory=, ProtectHome=, PrivateTmp=, RestrictSUIDSGID=
    a["write /var/probe-open"] = _try(_write("/var/probe-open/probe-write"))  # world-writable folders the
    a["write /run/probe-open"] = _try(_write("/run/probe-open/probe-write"))  # check made (mode 1777)
    a["write the state folder"] = _try(_write(os.path.join(state, "probe-write")))
    a["chmod u+s in the state folder"] = _try(_setuid_file(state))
    a["list /home"] = _try(lambda: str(len(os.listdir("/home"))) and "ok")
    a["marker in /tmp visible"] = "yes" if marker and os.path.exists(marker) else "no"
    # ProtectKernelLogs=, DevicePolicy=closed, ProtectProc=invisible, ProcSubset=pid, ProtectKernelTunables=
    a["open /dev/kmsg"] = _try(lambda: os.close(os.open("/dev/kmsg", os.O_RDONLY)))
    # a node of the console (5:1, not in DevicePolicy=closed's list) that anyone may open (the check makes it)
    a["open a 0666 console node"] = _try(lambda: os.close(os.open("/dev/probe-console", os.O_WRONLY | os.O_NOCTTY)))
    a["open /dev/null"] = _try(lambda: os.close(os.open("/dev/null", os.O_RDWR)))
    a["/proc/1 visible"] = "yes" if os.path.exists("/proc/1/status") else "no"
    a["/proc/meminfo visible"] = "yes" if os.path.exists("/proc/meminfo") else "no"
    try:
        a["/proc/sys read-only"] = "yes" if os.statvfs("/proc/sys").f_flag & os.ST_RDONLY else "no"
    except OSError as exc:
        a["/proc/sys read-only"] = _err(exc.errno or 0)
    return r


if __name__ == "__main__":
    marker = sys.argv[1] if len(sys.argv) > 1 else None
    print(json.dumps(probe(marker), indent=1, sort_keys=True), flush=True)
