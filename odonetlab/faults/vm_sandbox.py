"""The unit's sandbox under systemd's own implementation: systemd/odonetd.service run by systemd as
PID 1 of a QEMU guest, with onnxruntime loaded and inferring, and a probe of what it forbids.

    python -m odonetlab.faults.vm_sandbox [--json OUT.json]

The guest is ``tools/vcan_guest.py``'s (Debian's kernel under QEMU TCG, vcan0, the host root
read-only over 9p) in its systemd mode: PID 1 is the host root's ``/lib/systemd/systemd``,
started on ``sandbox-check.target``. The units (in the guest's /run/systemd/system):

- ``odonetd.service``: systemd/odonetd.service as it is, with one drop-in for what differs from a
  box: ``ExecStart=`` this checkout's virtualenv (same arguments; when its base interpreter is
  under /root, as pyenv's is, the system's python of that version with the virtualenv's
  packages on PYTHONPATH: :func:`unit_python`), ``DeviceAllow=char-pts rw``
  (ptys stand for the serial ports, which ``DevicePolicy=closed`` would refuse),
  ``DefaultDependencies=no`` (no sysinit.target of a read-only root to wait for),
  ``TimeoutStartSec=240`` (the interpreter and onnxruntime start 20 to 60 s under emulation,
  the unit allows 60) and its output to the results share. The user and folders come from systemd/odonetd.sysusers and
  odonetd.tmpfiles through ``systemd-sysusers`` and ``systemd-tmpfiles`` (the install steps),
  in a writable copy of the host's /etc;
- ``odonetd-probe.service``: the same [Service] directives (plus ``LimitRTPRIO=1``, as the
  control run has), made from that file by
  :func:`probe_unit` (Type=oneshot, no watchdog or restart), running
  ``odonetlab/faults/sandbox_probe.py``;
- ``sandbox-check.service`` (``faults/vm_sandbox_guest.py``, root, unsandboxed): runs the probe
  plainly and as the probe unit, starts odonetd.service on two ptys with SocketCAN output on
  vcan0, writes a drive to the ptys, counts the frames on vcan0, asks systemd and /proc about
  the daemon, stops it, powers off.

:func:`judge` says what must hold (``Check.failures``): the daemon reached ``active (running)``
through READY=1, with no restart, sent speed frames on vcan0 made with the model's outputs,
ran with NoNewPrivs, an empty capability bounding set, seccomp filters, as odonetd, with
onnxruntime mapped and no W+X mapping, and stopped with exit 0; every probe attempt the
directives forbid failed in the unit and not in the plain run (the negative controls).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

from odonetlab.faults import vcan_guest  # noqa: E402
from odonetlab.faults.vm_power_cut_guest import write_records  # noqa: E402

UNIT = REPO / "systemd" / "odonetd.service"
RESULTS = "/run/vm-results"  # where the guest sees the results share

# attempt -> (directive, what the sandboxed run must give); the plain run as the same user must
# give something else (the negative control)
FORBIDDEN = {
    "socket AF_INET tcp": ("RestrictAddressFamilies=AF_UNIX AF_CAN", "EAFNOSUPPORT"),
    "socket AF_INET6 udp": ("RestrictAddressFamilies=AF_UNIX AF_CAN", "EAFNOSUPPORT"),
    "socket AF_PACKET raw": ("RestrictAddressFamilies=AF_UNIX AF_CAN", "EAFNOSUPPORT"),
    "socket AF_NETLINK route": ("RestrictAddressFamilies=AF_UNIX AF_CAN", "EAFNOSUPPORT"),
    "mmap W+X": ("MemoryDenyWriteExecute=yes", "EPERM"),
    "mprotect RW -> RX": ("MemoryDenyWriteExecute=yes", "EPERM"),
    "personality READ_IMPLIES_EXEC": ("LockPersonality=yes", "EPERM"),
    "unshare user namespace": ("RestrictNamespaces=yes", "EPERM"),
    "unshare user+mount namespace": ("RestrictNamespaces=yes", "EPERM"),
    "sched_setscheduler FIFO": ("RestrictRealtime=yes", "EPERM"),
    "ptrace TRACEME (@debug)": ("SystemCallFilter=~@debug", "EPERM"),
    "adjtimex read (@clock)": ("SystemCallFilter=~@clock (ProtectClock=yes)", "EPERM"),
    "modify_ldt read (@cpu-emulation)": ("SystemCallFilter=~@cpu-emulation", "EPERM"),
    "sched_setaffinity (@resources)": ("SystemCallFilter=~@resources", "EPERM"),
    "uselib /nonexistent (@obsolete)": ("SystemCallFilter=~@obsolete", "EPERM"),
    "umount2 /nonexistent (@mount)": ("SystemCallFilter=~@mount", "EPERM"),
    "ioperm off (@raw-io)": ("SystemCallFilter=~@raw-io", "EPERM"),
    "setuid own uid (@privileged)": ("SystemCallFilter=~@privileged", "EPERM"),
    "write /var/probe-open": ("ProtectSystem=strict", "EROFS"),
    "chmod u+s in the state folder": ("RestrictSUIDSGID=yes", "EPERM"),
    "list /home": ("ProtectHome=yes", "EACCES"),
    "marker in /tmp visible": ("PrivateTmp=yes", "no"),
    "open /dev/kmsg": ("ProtectKernelLogs=yes", None),  # any failure other than the plain run's
    "open a 0666 console node": ("DevicePolicy=closed", "EPERM"),
    "/proc/1 visible": ("ProtectProc=invisible", "no"),
    "/proc/meminfo visible": ("ProcSubset=pid", "no"),
}
OBSERVED = {  # attempt -> directive: reported, not judged
    "swapoff /nonexistent (@swap)": "SystemCallFilter=~@swap",  # EPERM for the user without the sandbox too
    "finit_module fd -1 (@module)": "SystemCallFilter=~@module",  # (a capability check comes first)
    "write /run/probe-open": "ProtectSystem=strict",  # writable in the unit (docs/reliability.md)
}
ALLOWED = {  # attempt -> directive: must succeed in the unit
    "socket AF_UNIX": "RestrictAddressFamilies=AF_UNIX AF_CAN",
    "socket AF_CAN raw": "RestrictAddressFamilies=AF_UNIX AF_CAN",
    "write the state folder": "StateDirectory=odonetd",
    "open /dev/null": "DevicePolicy=closed",
}


@dataclass
class Check:
    result: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    exercised: list = field(default_factory=list)  # (directive, attempt, plain, sandboxed)
    wall_s: float = 0.0
    console_tail: str = ""

    def lines(self) -> list[str]:
        r = self.result
        out = [f"{'directive':<52} {'attempt':<34} {'plain user':<12} {'in the unit':<12}"]
        for d, a, p, s in self.exercised:
            out.append(f"{d:<52} {a:<34} {p:<12} {s:<12}")
        st = r.get("daemon_status", {})
        m = r.get("metrics", {}).get("counters", {})
        out.append(f"daemon: start {r.get('start', {}).get('ActiveState')}/{r.get('start', {}).get('SubState')} "
                   f"in {r.get('start', {}).get('s')} s, running {r.get('running', {}).get('SubState')} NRestarts "
                   f"{r.get('running', {}).get('NRestarts')}; Uid {st.get('Uid')}, NoNewPrivs {st.get('NoNewPrivs')}, "
                   f"Seccomp {st.get('Seccomp')} ({st.get('Seccomp_filters')} filters), CapBnd {st.get('CapBnd')}; "
                   f"onnxruntime mapped {bool(r.get('daemon_maps', {}).get('onnxruntime'))}, W+X mappings "
                   f"{len(r.get('daemon_maps', {}).get('wx_mappings', []))}; model outputs {m.get('speed.outputs')}, "
                   f"speed frames {m.get('out.speed_frames')} (valid {m.get('out.speed_valid')}); frames on vcan0 "
                   f"{r.get('can_frames')}; stop {r.get('stop', {}).get('Result')} exit "
                   f"{r.get('stop', {}).get('ExecMainStatus')}; {self.wall_s:.0f} s")
        return out


def probe_unit(unit_text: str, python: str, probe: str) -> str:
    """odonetd.service's text with its process made a one-shot run of the probe."""
    drop = ("Type=", "ExecStart=", "WatchdogSec=", "Restart=", "RestartSec=", "NotifyAccess=", "TimeoutStartSec=")
    out = []
    for line in unit_text.splitlines():
        if line.startswith(drop):
            continue
        out.append(line)
        if line.strip() == "[Service]":
            out += ["Type=oneshot", f"ExecStart={python} {probe} /tmp/odonetd-probe-marker",
                    "LimitRTPRIO=1",  # as the plain run's: only RestrictRealtime= keeps it from SCHED_FIFO
                    f"StandardOutput=truncate:{RESULTS}/probe-sandboxed.json",
                    f"StandardError=append:{RESULTS}/probe.err"]
    return "\n".join(out) + "\n"


def unit_python() -> tuple[str, str]:
    """(interpreter, PYTHONPATH) for the units: this checkout's virtualenv, run by an interpreter
    the unit's user can reach. A virtualenv whose base interpreter lives under /root or /home
    (pyenv) is out of reach under ProtectHome=yes (and /root's mode): the system's python of the
    same version runs the virtualenv's packages then."""
    venv = REPO / ".venv"
    real = (venv / "bin" / "python").resolve()
    site = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    if not str(real).startswith(("/root/", "/home/")):
        return str(venv / "bin" / "python"), ""
    system = Path(f"/usr/bin/python{sys.version_info.major}.{sys.version_info.minor}")
    if not system.exists():
        raise vcan_guest.PrepareError(f"the virtualenv's python is {real} (unreachable under ProtectHome=yes) "
                                      f"and there is no {system}")
    return str(system), f"{REPO}:{site}"


def drop_in(exec_start: str | None, pythonpath: str = "") -> str:
    lines = ["[Unit]", "DefaultDependencies=no", "", "[Service]", "DeviceAllow=char-pts rw",
             # onnxruntime's import under emulation on a shared host: 20-60 s before READY=1
             "TimeoutStartSec=240"]
    if pythonpath:
        lines.append(f"Environment=PYTHONPATH={pythonpath}")
    if exec_start:
        lines += ["ExecStart=", f"ExecStart={exec_start}", f"StandardOutput=append:{RESULTS}/odonetd.log",
                  "StandardError=inherit"]
    return "\n".join(lines) + "\n"


def units(python: str) -> dict[str, str]:
    """The guest's units; ``python`` runs the (unsandboxed) check service."""
    probe = str(HERE / "sandbox_probe.py")
    text = UNIT.read_text()
    upy, pythonpath = unit_python()
    return {
        "odonetd.service": text,
        "odonetd.service.d/50-vm-check.conf": drop_in(
            f"{upy} -m odonetd run --config /etc/odonetd/odonetd.yaml" if pythonpath else
            f"{REPO}/.venv/bin/odonetd run --config /etc/odonetd/odonetd.yaml", pythonpath),
        "odonetd-probe.service": probe_unit(text, upy, probe),
        "odonetd-probe.service.d/50-vm-check.conf": drop_in(None, pythonpath),
        "sandbox-check.service": "\n".join([
            "[Unit]", "DefaultDependencies=no", "", "[Service]", "Type=simple", f"WorkingDirectory={REPO}",
            f"ExecStart={python} {HERE / 'vm_sandbox_guest.py'} {RESULTS}/plan.json",
            f"StandardOutput=append:{RESULTS}/output", f"StandardError=append:{RESULTS}/output", ""]),
        "sandbox-check.target": "[Unit]\nDescription=odonetd sandbox check\nRequires=sandbox-check.service\n",
    }


def judge(result: dict) -> tuple[list[str], list[tuple[str, str, str, str]]]:
    failures: list[str] = []
    exercised = []
    if "error" in result:
        failures.append(f"the guest check raised: {result['error']}")
    plain = result.get("probe_plain", {}).get("attempts", {})
    boxed = result.get("probe_sandboxed", {}).get("attempts", {})
    if not plain or not boxed:
        failures.append(f"a probe gave nothing: plain {result.get('probe_plain')}, unit {result.get('probe_sandboxed')} "
                        f"({result.get('probe_unit')})")
    for attempt, (directive, want) in FORBIDDEN.items():
        p, s = plain.get(attempt, "?"), boxed.get(attempt, "?")
        exercised.append((directive, attempt, p, s))
        if s == p or (want is not None and s != want) or s in ("ok", "yes"):
            failures.append(f"{directive}: {attempt}: plain {p}, in the unit {s} (want {want or 'a failure'})")
    for attempt, directive in ALLOWED.items():
        s = boxed.get(attempt, "?")
        exercised.append((directive, attempt, plain.get(attempt, "?"), s))
        if s != "ok":
            failures.append(f"{directive}: {attempt} must work in the unit, gave {s}")
    for attempt, directive in OBSERVED.items():
        exercised.append((f"{directive} (observed)", attempt, plain.get(attempt, "?"), boxed.get(attempt, "?")))
    st = result.get("probe_sandboxed", {}).get("status", {})
    for key, want in (("NoNewPrivs", "1"), ("CapBnd", "0000000000000000"), ("CapEff", "0000000000000000")):
        exercised.append((f"status {key}", "/proc/self/status", result.get("probe_plain", {}).get("status", {}).get(key, "?"),
                          st.get(key, "?")))
    cg = result.get("probe_sandboxed", {}).get("cgroup", {})
    exercised.append(("MemoryMax=512M", "memory.max of its cgroup", "-", cg.get("memory.max", "?")))
    exercised.append(("TasksMax=32", "pids.max of its cgroup", "-", cg.get("pids.max", "?")))
    if cg.get("memory.max") != str(512 << 20) or cg.get("pids.max") != "32":
        failures.append(f"cgroup limits not applied: {cg}")

    start, running = result.get("start", {}), result.get("running", {})
    if start.get("rc") != 0 or start.get("ActiveState") != "active":
        failures.append(f"odonetd.service did not start: {start}")
    if running.get("SubState") != "running" or running.get("NRestarts") != "0":
        failures.append(f"odonetd.service not running without restarts after the drive: {running}")
    ds = result.get("daemon_status", {})
    if ds.get("NoNewPrivs") != "1" or ds.get("Seccomp") != "2" or ds.get("CapBnd") != "0000000000000000":
        failures.append(f"the daemon's process is not sandboxed as the unit says: {ds}")
    uid = str(result.get("odonetd_uid"))
    if not uid.isdigit() or ds.get("Uid", "").split() != [uid] * 4:
        failures.append(f"the daemon does not run as odonetd ({uid}): Uid {ds.get('Uid')}")
    maps = result.get("daemon_maps", {})
    if not maps.get("onnxruntime"):
        failures.append("onnxruntime is not mapped in the daemon")
    if maps.get("wx_mappings"):
        failures.append(f"W+X mappings in the daemon: {maps['wx_mappings']}")
    c = result.get("metrics", {}).get("counters", {})
    if not c.get("speed.outputs", 0) or not c.get("out.speed_frames", 0):
        failures.append(f"the model made no output or no speed frame went out: speed.outputs {c.get('speed.outputs')}, "
                        f"out.speed_frames {c.get('out.speed_frames')}")
    if sum(result.get("can_frames", {}).values()) < 50:
        failures.append(f"fewer than 50 frames on vcan0: {result.get('can_frames')}")
    stop = result.get("stop", {})
    if stop.get("Result") != "success" or stop.get("ExecMainStatus") != "0":
        failures.append(f"the daemon did not stop cleanly: {stop}")
    return failures, exercised


def run_check(workdir: Path, *, feed_s: float = 20.0, speed: float = 0.3, timeout_s: float = 600.0, smp: int = 2,
              log=print) -> Check:
    from odonetlab.faults import inputs as fi
    from odonetlab.faults.daemon_proc import write_config
    from odonetlab.faults.model import standin_model

    t0 = time.monotonic()
    workdir = Path(workdir)
    python = str(REPO / ".venv" / "bin" / "python") if (REPO / ".venv" / "bin" / "python").exists() else sys.executable
    boot = vcan_guest.prepare_boot([], memory_mib=2048, smp=smp, units=units(python), systemd_unit="sandbox-check.target",
                                   kernel_args="fstab=0 systemd.show_status=1 systemd.log_target=console")
    check = Check()
    try:
        model = standin_model(boot.results / "model")
        for p in model:
            p.chmod(0o644)
        host_model = tuple(Path(RESULTS) / "model" / p.name for p in model)
        drive, _ = fi.simulate_drive(workdir / "drive")
        write_records(boot.results / "records.bin",
                      [(r.source, r.t_rx, r.data) for r in fi.records_of(drive) if r.source in ("imu", "gnss")])
        cfg = write_config(workdir / "cfg", host_model, "@IMU_PORT@", "@GNSS_PORT@",
                           output={"interface": "socketcan", "channel": "vcan0"},
                           recorder={"directory": "/var/log/odonetd/recordings", "flush_period_s": 0.5},
                           persistence={"state_file": "/var/lib/odonetd/state.json", "save_period_s": 2.0},
                           health={"metrics_file": "/run/odonetd/metrics.json", "metrics_period_s": 0.5})
        plan = {"python": unit_python()[0], "probe": str(HERE / "sandbox_probe.py"), "config": cfg.read_text(),
                "sysusers": str(REPO / "systemd" / "odonetd.sysusers"),
                "tmpfiles": str(REPO / "systemd" / "odonetd.tmpfiles"),
                "records": f"{RESULTS}/records.bin", "feed_s": feed_s, "speed": speed, "can_channel": "vcan0",
                "ready_timeout_s": 240.0, "metrics_file": "/run/odonetd/metrics.json"}
        (boot.results / "plan.json").write_text(json.dumps(plan))
        boot.results.chmod(0o755)  # the daemon's user reads the model there (/run/vm-results in the guest)
        log(f"booting {boot.files.kernel_release} with systemd as PID 1 (QEMU TCG)")
        with open(boot.qemu_err, "wb") as err:
            try:
                subprocess.run(boot.argv, stdin=subprocess.DEVNULL, stdout=err, stderr=err, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                check.failures.append(f"the guest ran past {timeout_s} s")
        rc = boot.rc()
        try:
            check.result = json.loads((boot.results / "result.json").read_text())
        except (OSError, ValueError) as exc:
            check.failures.append(f"no result from the guest ({exc!r}); rc {rc}\n{boot.describe_failure()}")
        if rc != 0 and not check.failures:
            check.failures.append(f"the guest check ended with {rc}")
        for name in ("odonetd.log", "output", "probe.err"):
            p = boot.results / name
            if p.is_file():
                check.result[f"file:{name}"] = p.read_text(errors="replace")[-4000:]
        check.console_tail = vcan_guest._tail(boot.console, 80)
        if check.result:
            f, check.exercised = judge(check.result)
            check.failures += f
    finally:
        shutil.rmtree(workdir / "drive", ignore_errors=True)
        boot.cleanup()
    check.wall_s = time.monotonic() - t0
    return check


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the guest's result and the verdict here")
    ap.add_argument("--feed-s", type=float, default=20.0, help="seconds of writing the drive to the daemon")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="odonetd-vm-sandbox-"))
    try:
        check = run_check(work, feed_s=args.feed_s)
    except vcan_guest.PrepareError as exc:
        print(f"vm_sandbox: ERROR: {exc}", file=sys.stderr)
        return 2
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("\n".join(check.lines()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"failures": check.failures, "exercised": check.exercised,
                                         "result": check.result, "console_tail": check.console_tail}, indent=1))
    if check.failures:
        print("FAILURES:\n- " + "\n- ".join(check.failures))
        if not check.result:
            print(check.console_tail)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
