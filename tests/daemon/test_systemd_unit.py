"""systemd/odonetd.service: Type=notify with a watchdog, hardened (exposure <= 2.0), verified."""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "odonetd.service"


def _unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read_string(UNIT.read_text())
    return cp


def test_unit_declares_notify_watchdog_user_and_directories():
    s = _unit()["Service"]
    assert s["Type"] == "notify"
    assert re.fullmatch(r"\d+s?", s["WatchdogSec"])
    assert s["User"] == "odonetd" and s["KillSignal"] == "SIGTERM"
    for key in ("StateDirectory", "LogsDirectory", "ConfigurationDirectory", "RuntimeDirectory"):
        assert s[key] == "odonetd"
    assert "--config /etc/odonetd/odonetd.yaml" in s["ExecStart"]
    fam = s["RestrictAddressFamilies"].split()
    assert "AF_CAN" in fam and "AF_UNIX" in fam and not {"AF_INET", "AF_INET6", "AF_PACKET"} & set(fam)
    assert s["CapabilityBoundingSet"] == ""
    assert _unit()["Install"]["WantedBy"] == "multi-user.target"


def test_the_default_paths_match_the_unit_directories():
    from odonetd.config import Config

    c = Config()
    assert str(c.persistence.state_file).startswith("/var/lib/odonetd/")
    assert str(c.recorder.directory).startswith("/var/log/odonetd/")
    assert str(c.health.metrics_file).startswith("/run/odonetd/")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_exposure_level_is_at_most_2():
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(UNIT)], capture_output=True, text=True,
                       timeout=60)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 2.0, r.stdout


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_unit_verifies_apart_from_the_uninstalled_binary():
    r = subprocess.run(["systemd-analyze", "verify", str(UNIT)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines()
                if ln.strip() and "is not executable" not in ln and "No such file" not in ln]
    assert not problems, problems
