"""Least privilege: the unit's sandbox, and what the daemon really does when it runs.

- ``systemd-analyze security --offline=yes`` rates systemd/odonetd.service at most 2.0;
- the unit runs as an unprivileged user, keeps no capability, allows only AF_UNIX / AF_CAN
  (/ AF_NETLINK) sockets and denies IP;
- ``odonetd run`` (a subprocess; as user nobody when the tests run as root) for a few seconds on
  two ptys with a NOTIFY_SOCKET: every socket it holds (/proc/PID/fd against /proc/net) is
  AF_UNIX, every socket it creates (Python audit hook ``socket.__new__``) is AF_UNIX or AF_CAN,
  every file it opens for writing, renames, creates or removes is under its state, log and
  runtime folders (audit hook), and nothing appears in its HOME or working folder (which also
  catches writes by C libraries the audit hook cannot see; TMPDIR is private under the unit);
- a config or model file that other users can write is refused at start with one line.

This kernel has no CAN, so the daemon writes its frames to a candump log in its log folder.
"""

from __future__ import annotations

import configparser
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from odonetlab.faults.daemon_proc import NotifyListener, socket_families, write_config
from odonetlab.faults.serial_proxy import open_pty

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "systemd" / "odonetd.service"

AUDIT_LAUNCHER = r"""
import json, os, sys
log = os.fdopen(int(sys.argv[1]), "w", buffering=1)
W = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
def hook(event, args):
    try:
        if event == "open":
            path, mode, flags = args
            w = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (isinstance(flags, int) and flags & W)
            if w and not isinstance(path, int):
                log.write(json.dumps(["open-write", os.fsdecode(path)]) + "\n")
        elif event in ("os.rename", "os.replace", "os.link", "os.symlink"):
            log.write(json.dumps([event, os.fsdecode(args[0]), os.fsdecode(args[1])]) + "\n")
        elif event in ("os.mkdir", "os.remove", "os.rmdir", "os.chmod", "os.truncate", "os.chown"):
            if not isinstance(args[0], int):
                log.write(json.dumps([event, os.fsdecode(args[0])]) + "\n")
        elif event == "socket.__new__":
            log.write(json.dumps(["socket", int(args[1])]) + "\n")
        elif event in ("socket.connect", "socket.bind", "socket.sendto"):
            log.write(json.dumps([event, repr(args[-1])]) + "\n")
    except Exception as exc:
        log.write(json.dumps(["hook-error", repr(exc)]) + "\n")
sys.addaudithook(hook)
from odonetd.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _unit():
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read_string(UNIT.read_text())
    return cp["Service"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_systemd_analyze_exposure_is_at_most_2():
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(UNIT)], capture_output=True, text=True,
                       timeout=60)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    print(f"\nexposure level {m.group(1)}")
    assert float(m.group(1)) <= 2.0, r.stdout


def test_the_unit_runs_unprivileged_without_network():
    s = _unit()
    assert s.get("User") not in (None, "", "root", "0") and s.get("Group") not in (None, "", "root", "0")
    assert s.get("CapabilityBoundingSet", None) == "" and s.get("AmbientCapabilities", "") == ""
    assert s.get("NoNewPrivileges") == "yes"
    fams = set(s["RestrictAddressFamilies"].split())
    assert fams <= {"AF_UNIX", "AF_CAN", "AF_NETLINK"} and "AF_CAN" in fams
    assert s.get("IPAddressDeny") == "any" and s.get("ProtectSystem") == "strict"
    assert "ReadWritePaths" not in s  # only the State/Logs/RuntimeDirectory are writable


def test_the_unit_disables_onnxruntime_telemetry():
    """onnxruntime 1.32 writes a telemetry database under $HOME/.cache/Microsoft/ at import
    unless ORT_DISABLE_TELEMETRY=1: the unit (and the daemon) must turn it off."""
    env = " ".join(v for k, v in _unit().items() if k == "Environment")
    assert "ORT_DISABLE_TELEMETRY=1" in env


def _as_nobody() -> tuple[int, int] | None:
    """(uid, gid) of nobody when running as root and that user can run this interpreter (a
    pyenv build under /root cannot be), else None: then the daemon runs as this user."""
    if os.geteuid() != 0:
        return None
    try:
        subprocess.run([sys.executable, "-c", "pass"], user=65534, group=65534, extra_groups=[], cwd="/",
                       check=True, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return 65534, 65534


@pytest.fixture()
def request_cleanup():
    folders: list[Path] = []
    yield folders
    for f in folders:
        shutil.rmtree(f, ignore_errors=True)


def test_the_running_daemon_uses_only_unix_sockets_and_writes_only_its_folders(request_cleanup, standin, base_drive):
    ids = _as_nobody()
    # a folder user nobody can reach (pytest's tmp_path sits under a 0700 folder)
    root = Path(tempfile.mkdtemp(prefix="odonetd-lp-"))
    os.chmod(root, 0o755)
    request_cleanup.append(root)
    for sub in ("state", "log", "run", "home", "tmp", "cwd", "model", "etc"):
        (root / sub).mkdir(parents=True)
    model = tuple(Path(shutil.copy(p, root / "model")) for p in standin)
    imu_m, imu_s, imu_path = open_pty()
    gnss_m, gnss_s, gnss_path = open_pty()
    cfg = write_config(root / "etc", model, imu_path, gnss_path,
                       output={"interface": "candump-log", "log_path": str(root / "log" / "can.log")},
                       recorder={"directory": str(root / "log" / "rec"), "flush_period_s": 0.5},
                       persistence={"state_file": str(root / "state" / "state.json"), "save_period_s": 1.0},
                       health={"metrics_file": str(root / "run" / "metrics.json")})
    cfg.chmod(0o644)
    if ids:
        for dirpath, dirs, files in os.walk(root):
            for n in dirs + files:
                p = os.path.join(dirpath, n)
                if not p.startswith(str(root / "etc")) and not p.startswith(str(root / "model")):
                    os.chown(p, *ids)
        os.chown(root, 0, 0)
        for pth in (imu_path, gnss_path):
            os.chown(pth, *ids)
    notify = NotifyListener(root / "notify.sock")
    if ids:
        os.chmod(notify.path, 0o777)
    audit_r, audit_w = os.pipe()
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
    env.update(HOME=str(root / "home"), TMPDIR=str(root / "tmp"), XDG_CACHE_HOME=str(root / "home" / ".cache"),
               NOTIFY_SOCKET=str(notify.path), WATCHDOG_USEC="1000000", PYTHONDONTWRITEBYTECODE="1")
    kw = {"user": ids[0], "group": ids[1], "extra_groups": []} if ids else {}
    d = subprocess.Popen([sys.executable, "-c", AUDIT_LAUNCHER, str(audit_w), "run", "--config", str(cfg)],
                         pass_fds=(audit_w,), env=env, cwd=root / "cwd", stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, **kw)
    os.close(audit_w)
    families: dict[int, str] = {}
    try:
        assert notify.wait_for("READY=1", 30), d.poll()
        records = [r for r in base_drive[2] if r.source in ("imu", "gnss")]
        t0 = time.monotonic()
        rec0 = records[0].t_rx
        for r in records:
            if r.t_rx - rec0 > 3.0:
                break
            dt = (r.t_rx - rec0) - (time.monotonic() - t0)
            if dt > 0:
                time.sleep(dt)
            os.write(imu_m if r.source == "imu" else gnss_m, r.data)
            if len(families) < 50:
                families.update(socket_families(d.pid))
        families.update(socket_families(d.pid))
        d.send_signal(15)
        out, _ = d.communicate(timeout=30)
    finally:
        if d.poll() is None:
            d.kill()
        notify.close()
        for fd in (imu_m, imu_s, gnss_m, gnss_s):
            os.close(fd)
    with os.fdopen(audit_r) as fh:
        events = [json.loads(ln) for ln in fh if ln.strip()]
    assert d.returncode == 0, out.decode(errors="replace")[-3000:]
    print(f"\nran as uid {ids[0] if ids else os.geteuid()}; sockets held: {sorted(set(families.values()))}; "
          f"{len(events)} audited file/socket events")
    # sockets
    assert families and set(families.values()) <= {"AF_UNIX"}, families
    created = {e[1] for e in events if e[0] == "socket"}
    assert created <= {int(socket.AF_UNIX), 29}, created  # 29 = AF_CAN
    assert not [e for e in events if e[0] == "socket.connect"], events
    # writes
    allowed = [str(root / "state"), str(root / "log"), str(root / "run")]
    ports = {imu_path, gnss_path}

    def ok(p: str) -> bool:
        rp = os.path.realpath(p)
        return p in ports or rp in ports or any(rp == a or rp.startswith(a + os.sep) for a in allowed)

    bad = [e for e in events if e[0] not in ("socket", "socket.bind", "socket.sendto", "hook-error")
           and not all(ok(p) for p in e[1:])]
    assert not bad, bad
    assert not [e for e in events if e[0] == "hook-error"], events
    # onnxruntime writes $TMPDIR/.ses (a session id) whatever its settings: harmless under the
    # unit's PrivateTmp=yes (asserted below); HOME and the working folder must stay untouched
    tmp_files = [str(p.relative_to(root)) for p in (root / "tmp").rglob("*")]
    print(f"files in TMPDIR (private under the unit): {tmp_files}")
    assert _unit().get("PrivateTmp") == "yes"
    strays = [str(p) for sub in ("home", "cwd") for p in (root / sub).rglob("*")]
    assert not strays, f"the daemon (or a library it loads) wrote outside its folders: {strays}"
    assert (root / "state" / "state.json").is_file() and (root / "log" / "can.log").is_file()


@pytest.mark.parametrize("what,mode", [("config", 0o666), ("config", 0o620), ("model", 0o646), ("card", 0o662)])
def test_a_file_writable_by_other_users_is_refused(tmp_path, standin, what, mode):
    model = tuple(Path(shutil.copy(p, tmp_path)) for p in standin)
    cfg = write_config(tmp_path, model, "/dev/null", "/dev/null")
    target = {"config": cfg, "model": model[0], "card": model[1]}[what]
    os.chmod(target, mode)
    if what == "config" and mode & 0o020:
        os.chown(target, -1, 65534)  # a group other than root's
    r = subprocess.run([sys.executable, "-m", "odonetd", "run", "--config", str(cfg)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "writable" in ln]
    assert lines and str(target.name) in lines[-1], r.stderr
