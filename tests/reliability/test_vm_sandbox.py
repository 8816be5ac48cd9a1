"""The unit's sandbox under systemd's own implementation (:mod:`faults.vm_sandbox`): systemd as PID 1
of a QEMU guest runs systemd/odonetd.service (one drop-in: the checkout's interpreter, ptys for
the serial ports); the daemon must reach READY=1, infer with onnxruntime and put frames on vcan0
under every directive, and each thing the directives forbid must fail in a unit made of the same
directives while it works in a plain process (the negative controls; table in
docs/reliability.md).

Skipped only when QEMU is missing and cannot be installed; CI=true or ODONETD_VCAN_REQUIRE=1
turns that skip into a failure. The two host tests check the pieces that decide the verdict:
the probe unit keeps every sandbox directive of the unit, and the judge reports a forbidden
attempt that succeeded and a daemon that did not run.
"""

from __future__ import annotations

import os

import pytest

from odonetlab.faults import vm_sandbox as vs


def _required() -> bool:
    return os.environ.get("ODONETD_VCAN_REQUIRE") == "1" or os.environ.get("CI") == "true"


def test_the_daemon_runs_under_the_units_sandbox_and_the_sandbox_refuses(tmp_path):
    if os.environ.get("ODONETD_VCAN_GUEST") == "1":
        pytest.skip("already inside a QEMU guest: not booting another one")
    reason = vs.vcan_guest.cannot_prepare_reason() if not vs.vcan_guest.shutil.which(vs.vcan_guest.QEMU) else None
    if reason is not None:
        if _required():
            pytest.fail(f"CI (or ODONETD_VCAN_REQUIRE=1) needs the sandbox check, but {reason}")
        pytest.skip(reason)
    try:
        check = vs.run_check(tmp_path, feed_s=15.0)
    except vs.vcan_guest.PrepareError as exc:
        if _required():
            raise
        pytest.skip(f"the guest kernel could not be fetched: {exc}")
    print("\n" + "\n".join(check.lines()))
    assert not check.failures, "\n".join(check.failures) + "\n" + check.console_tail
    assert len(check.exercised) >= len(vs.FORBIDDEN) + len(vs.ALLOWED)


def test_the_probe_unit_keeps_every_sandbox_directive_of_the_unit():
    text = vs.UNIT.read_text()
    probe = vs.probe_unit(text, "/usr/bin/python3", "/x/probe.py")
    dropped = ("Type=", "ExecStart=", "WatchdogSec=", "Restart=", "RestartSec=", "NotifyAccess=", "TimeoutStartSec=")
    kept = [ln for ln in text.splitlines() if "=" in ln and not ln.startswith(("#", *dropped))]
    assert kept and all(ln in probe.splitlines() for ln in kept)
    for directive in ("MemoryDenyWriteExecute=yes", "RestrictAddressFamilies=AF_UNIX AF_CAN", "NoNewPrivileges=yes"):
        assert directive in probe.splitlines()
    assert "Type=oneshot" in probe and "ExecStart=/usr/bin/python3 /x/probe.py" in probe


def test_the_judge_reports_a_forbidden_attempt_that_worked_and_a_daemon_that_did_not_run():
    plain = {k: "ok" for k in list(vs.FORBIDDEN) + list(vs.ALLOWED)}
    boxed = {k: want or "EPERM" for k, (_d, want) in vs.FORBIDDEN.items()}
    boxed.update({k: "ok" for k in vs.ALLOWED})
    status = {"NoNewPrivs": "1", "CapBnd": "0" * 16, "CapEff": "0" * 16}
    good = {
        "probe_plain": {"attempts": plain, "status": {}},
        "probe_sandboxed": {"attempts": boxed, "status": status,
                            "cgroup": {"memory.max": str(512 << 20), "pids.max": "32"}},
        "start": {"rc": 0, "ActiveState": "active"}, "running": {"SubState": "running", "NRestarts": "0"},
        "daemon_status": {"NoNewPrivs": "1", "Seccomp": "2", "CapBnd": "0" * 16, "Uid": "995\t995\t995\t995"},
        "odonetd_uid": 995, "daemon_maps": {"onnxruntime": ["/x/libonnxruntime.so"], "wx_mappings": []},
        "metrics": {"counters": {"speed.outputs": 10, "out.speed_frames": 10}}, "can_frames": {"0x2A0": 60},
        "stop": {"Result": "success", "ExecMainStatus": "0"},
    }
    failures, exercised = vs.judge(good)
    assert failures == [] and len(exercised) >= len(vs.FORBIDDEN)
    bad = {**good, "probe_sandboxed": {**good["probe_sandboxed"],
                                       "attempts": {**boxed, "mmap W+X": "ok", "socket AF_INET6 udp": "ok"}},
           "running": {"SubState": "auto-restart", "NRestarts": "1"}}
    failures, _ = vs.judge(bad)
    assert any("MemoryDenyWriteExecute" in f for f in failures)
    assert any("AF_INET6" in f for f in failures)
    assert any("not running without restarts" in f for f in failures)
