"""The guest side of the sandbox check (run by :mod:`faults.vm_sandbox` as a systemd unit).

    python -m odonetlab.faults.vm_sandbox_guest /run/vm-results/plan.json

Runs in the guest whose PID 1 is the host root's systemd (``tools/vcan_guest.py``'s systemd
mode), as root, outside any sandbox. In order, each result into ``/run/vm-results``:

1. ``odonetlab/faults/sandbox_probe.py`` as a plain process of the odonetd user (RLIMIT_RTPRIO 1,
   so that only the sandbox keeps it from SCHED_FIFO: the control), as plain root (for
   reference), then as ``odonetd-probe.service``, a unit with the [Service] directives of
   systemd/odonetd.service (``probe-sandboxed.json``); journald is started for the journal;
0. the install steps: ``systemd-sysusers`` and ``systemd-tmpfiles --create`` with the project's
   files (the odonetd user, its folders, the config's owner and mode);
2. two ptys (the IMU and GNSS ports), the daemon's config (SocketCAN on ``vcan0``), then
   ``systemctl start odonetd.service`` (Type=notify: it is active once READY=1 came), a drive
   written to the ptys at ``speed`` times real time for ``feed_s``, while a raw CAN socket counts
   the daemon's frames on vcan0;
3. what systemd and the kernel say of the running daemon (``systemctl show``, its
   /proc/PID/status and maps, its metrics file), ``systemctl stop`` and the exit status;
4. ``result.json``, the exit code in ``rc`` (0: every step ran; the host judges), power off.
"""

from __future__ import annotations

import grp
import json
import os
import pwd
import socket
import stat
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from vm_power_cut_guest import read_records  # noqa: E402

OUT = Path("/run/vm-results")


def sh(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout, check=False)


def show(unit: str, *props: str) -> dict:
    res = sh("systemctl", "show", unit, *[f"--property={p}" for p in props])
    return dict(line.split("=", 1) for line in res.stdout.splitlines() if "=" in line)


class CanCounter(threading.Thread):
    """Counts the frames on ``channel`` by CAN id (a raw socket of this unsandboxed process)."""

    def __init__(self, channel: str) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.bind((channel,))
        self.sock.settimeout(0.5)
        self.by_id: dict[str, int] = {}
        self.stop = False

    def run(self) -> None:
        while not self.stop:
            try:
                frame = self.sock.recv(16)
            except socket.timeout:
                continue
            can_id = struct.unpack_from("<I", frame)[0] & 0x1FFFFFFF
            key = f"0x{can_id:X}"
            self.by_id[key] = self.by_id.get(key, 0) + 1


def main(argv: list[str]) -> int:
    plan = json.loads(Path(argv[0]).read_text())
    res: dict = {"steps": []}

    def step(name: str) -> None:
        res["steps"].append([name, round(time.monotonic(), 2)])
        (OUT / "result.json").write_text(json.dumps(res, indent=1))

    try:
        step("install")
        res["install"] = {name: [r.returncode, r.stdout + r.stderr] for name, r in (
            ("sysusers", sh("systemd-sysusers", plan["sysusers"])),)}
        cfg = Path("/etc/odonetd/odonetd.yaml")
        cfg.parent.mkdir(mode=0o755, exist_ok=True)
        cfg.write_text("# written by the sandbox check\n")
        tmpf = sh("systemd-tmpfiles", "--create", plan["tmpfiles"])
        res["install"]["tmpfiles"] = [tmpf.returncode, tmpf.stdout + tmpf.stderr]
        res["odonetd_uid"] = pwd.getpwnam("odonetd").pw_uid
        dialout = grp.getgrnam("dialout").gr_gid
        sh("systemctl", "start", "systemd-journald.socket", "systemd-journald.service")
        step("probe")
        for folder in ("/var/probe-open", "/run/probe-open"):  # writable by anyone, but for ProtectSystem=
            os.makedirs(folder, exist_ok=True)
            os.chmod(folder, 0o1777)
        marker = "/tmp/odonetd-probe-marker"
        Path(marker).write_text("made by the plain run\n")
        probe = [plan["python"], plan["probe"], marker]
        os.mknod("/dev/probe-console", 0o666 | stat.S_IFCHR, os.makedev(5, 1))
        os.chmod("/dev/probe-console", 0o666)
        for key, prefix in (("probe_root", []), ("probe_plain", [
                "prlimit", "--rtprio=1:1", "--", "setpriv", "--reuid=odonetd", "--regid=odonetd", "--init-groups"])):
            plain = sh(*prefix, *probe)
            res[key] = json.loads(plain.stdout) if plain.returncode == 0 else {"error": plain.stderr}
        started = sh("systemctl", "start", "odonetd-probe.service", timeout=300)
        res["probe_unit"] = {"start_rc": started.returncode, "stderr": started.stderr,
                             **show("odonetd-probe.service", "Result", "ExecMainStatus")}
        try:
            res["probe_sandboxed"] = json.loads((OUT / "probe-sandboxed.json").read_text())
        except (OSError, ValueError) as exc:
            res["probe_sandboxed"] = {"error": repr(exc)}

        step("daemon")
        fds, names = {}, {}
        for src in (1, 2):
            m, s = os.openpty()
            fds[src], names[src] = m, os.ttyname(s)
            os.chown(names[src], 0, dialout)  # as udev gives the box's ports (SupplementaryGroups=dialout)
            os.chmod(names[src], 0o660)
        cfg.write_text(plan["config"].replace("@IMU_PORT@", names[1]).replace("@GNSS_PORT@", names[2]))
        os.chown(cfg, 0, grp.getgrnam("odonetd").gr_gid)  # odonetd.tmpfiles: 0640 root:odonetd
        cfg.chmod(0o640)
        can = CanCounter(plan["can_channel"])
        can.start()
        t0 = time.monotonic()
        started = sh("systemctl", "start", "odonetd.service", timeout=plan["ready_timeout_s"])
        res["start"] = {"rc": started.returncode, "stderr": started.stderr, "s": round(time.monotonic() - t0, 2),
                        **show("odonetd.service", "ActiveState", "SubState", "MainPID", "StatusText")}
        if started.returncode == 0:
            records = read_records(plan["records"])
            t0_rec, t_feed = records[0][1], time.monotonic()
            for src, t, data in records:
                if t - t0_rec > plan["feed_s"] * plan["speed"]:
                    break
                d = (t - t0_rec) / plan["speed"] - (time.monotonic() - t_feed)
                if d > 0:
                    time.sleep(d)
                os.write(fds[src], data)
            step("running")
            info = show("odonetd.service", "ActiveState", "SubState", "MainPID", "NRestarts", "StatusText",
                        "WatchdogTimestampMonotonic", "ControlGroup")
            res["running"] = info
            pid = int(info.get("MainPID", "0") or 0)
            if pid:
                status = Path(f"/proc/{pid}/status").read_text()
                res["daemon_status"] = {k: v.strip() for k, _, v in (ln.partition(":") for ln in status.splitlines())
                                        if k in ("Uid", "Gid", "Groups", "NoNewPrivs", "Seccomp", "Seccomp_filters",
                                                 "CapBnd", "CapEff", "CapPrm", "CapAmb")}
                maps = Path(f"/proc/{pid}/maps").read_text().splitlines()
                res["daemon_maps"] = {
                    "onnxruntime": sorted({ln.split()[-1] for ln in maps if "onnxruntime" in ln and "/" in ln}),
                    "wx_mappings": [ln for ln in maps if len(ln.split()) > 1 and "w" in ln.split()[1]
                                    and "x" in ln.split()[1]],
                }
            try:
                res["metrics"] = json.loads(Path(plan["metrics_file"]).read_text())
            except (OSError, ValueError) as exc:
                res["metrics"] = {"error": repr(exc)}
            step("stop")
            stopped = sh("systemctl", "stop", "odonetd.service", timeout=60)
            res["stop"] = {"rc": stopped.returncode, **show("odonetd.service", "Result", "ExecMainStatus",
                                                             "ExecMainCode", "NRestarts")}
        can.stop = True
        can.join(2)
        res["can_frames"] = can.by_id
        res["journal"] = sh("journalctl", "-u", "odonetd.service", "-u", "odonetd-probe.service", "--no-pager",
                            "-o", "short-monotonic").stdout[-6000:]
        step("done")
        rc = 0
    except Exception as exc:  # reported to the host, which fails the check
        res["error"] = repr(exc)
        rc = 1
    (OUT / "result.json").write_text(json.dumps(res, indent=1))
    (OUT / "rc.tmp").write_text(f"{rc}\n")
    os.replace(OUT / "rc.tmp", OUT / "rc")
    sh("systemctl", "poweroff", "--force", "--force")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
