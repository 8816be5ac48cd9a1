"""The deployment files in systemd/ agree with each other and with the configuration's defaults."""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from odonetd.config import Config

SYSTEMD = Path(__file__).resolve().parents[2] / "systemd"


def _ini(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read_string(path.read_text())
    return cp


def _rows(path: Path) -> list[list[str]]:
    return [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def test_the_unit_names_no_can_interface_and_has_no_reload_it_does_not_do():
    text = (SYSTEMD / "odonetd.service").read_text()
    unit = _ini(SYSTEMD / "odonetd.service")
    assert "can0" not in text.split("[Service]")[0].split("[Unit]")[1]  # the drop-in's job
    assert "ExecReload" not in unit["Service"]
    assert unit["Service"]["ExecStart"].split()[:2] == ["/opt/odonetd/bin/odonetd", "run"]


def test_the_drop_in_waits_for_the_default_channel():
    channel = Config().output.channel
    dropin = _ini(SYSTEMD / "odonetd.service.d" / f"{channel}.conf")
    device = f"sys-subsystem-net-devices-{channel}.device"
    assert dropin["Unit"]["Wants"] == device and dropin["Unit"]["After"] == device
    assert "BindsTo" not in dropin["Unit"]  # the daemon reopens an interface that comes back


def test_the_network_file_sets_a_bit_rate_and_restarts_after_bus_off():
    net = _ini(SYSTEMD / "80-can0.network")
    assert net["Match"]["Name"] == Config().output.channel
    assert re.fullmatch(r"\d+K?", net["CAN"]["BitRate"])
    assert re.fullmatch(r"\d+(ms|s)", net["CAN"]["RestartSec"]) and not net["CAN"]["RestartSec"].startswith("0")
    assert net["Link"]["RequiredForOnline"] == "no"


def test_the_udev_rules_make_the_configured_ports():
    rules = [ln for ln in (SYSTEMD / "99-odonetd-serial.rules").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    links = {m for ln in rules for m in re.findall(r'SYMLINK\+="([^"]+)"', ln)}
    c = Config().inputs
    assert links == {c.imu.port.name, c.gnss.port.name} and str(c.imu.port.parent) == "/dev"
    for ln in rules:
        assert 'SUBSYSTEM=="tty"' in ln and 'GROUP="dialout"' in ln
        assert "REPLACE-" in ln  # an example: the placeholders are there to be replaced
        for key, value in re.findall(r'(\w+(?:\{\w+\})?)(?:==|\+=|=)"([^"]*)"', ln):
            assert value, (key, ln)


def test_the_tmpfiles_lines_give_each_default_folder_its_owner_and_mode():
    rows = {r[1]: r for r in _rows(SYSTEMD / "odonetd.tmpfiles")}
    c = Config()
    unit = _ini(SYSTEMD / "odonetd.service")["Service"]
    for folder in (c.persistence.state_file.parent, c.recorder.directory, c.speed.label_store.directory,
                   c.output.log_path.parent):
        assert str(folder) in rows, folder
        assert rows[str(folder)][3:5] == ["odonetd", "odonetd"]
    assert rows["/var/lib/odonetd"][2] == unit["StateDirectoryMode"]
    assert rows["/var/log/odonetd"][2] == unit["LogsDirectoryMode"]
    assert rows["/etc/odonetd"][2] == unit["ConfigurationDirectoryMode"]
    assert rows["/etc/odonetd/odonetd.yaml"][:5] == ["z", "/etc/odonetd/odonetd.yaml", "0640", "root", "odonetd"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_the_unit_and_its_drop_in_verify_apart_from_the_uninstalled_binary(tmp_path):
    (tmp_path / "odonetd.service.d").mkdir()
    shutil.copy(SYSTEMD / "odonetd.service", tmp_path)
    shutil.copy(SYSTEMD / "odonetd.service.d" / "can0.conf", tmp_path / "odonetd.service.d")
    r = subprocess.run(["systemd-analyze", "verify", str(tmp_path / "odonetd.service")], capture_output=True,
                       text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip() and "is not executable" not in ln]
    assert not problems, problems
