"""README.md "Installing on a box", followed literally into a scratch root.

The first shell block of that section is run as written with ``DESTDIR`` naming a scratch
folder, from a copy of the source tree; then the result is checked: the files and their modes,
the user and group that ``systemd-sysusers`` made from ``systemd/odonetd.sysusers``, the owners
and modes ``systemd-tmpfiles`` gave the folders and the configuration, that the service's user
can read the configuration and others cannot, that the installed (non-editable) package finds
its model, and that ``systemd-analyze verify`` accepts the installed unit with its drop-in.
Only the dependencies come from the test interpreter (install_helpers.seed_venv), so no network
is needed beyond the build backend.
"""

from __future__ import annotations

import configparser
import os
import re
import shutil
import stat
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from install_helpers import REPO, copy_source_tree, seed_venv, site_packages, user_env

SECTION = "## Installing on a box"
TOOLS = ("systemd-sysusers", "systemd-tmpfiles")


def readme_blocks(section: str) -> list[str]:
    """The ```sh blocks of one ``## `` section of README.md, in order."""
    text = (REPO / "README.md").read_text()
    assert text.count(f"\n{section}\n") == 1, f"README.md: no single section {section!r}"
    body = text.split(f"\n{section}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^```sh\n(.*?)^```$", body, flags=re.S | re.M)


@dataclass(frozen=True)
class Box:
    root: Path
    src: Path
    output: str
    uid: int
    gid: int


def _ids(root: Path, db: str, name: str) -> list[str]:
    for line in (root / "etc" / db).read_text().splitlines():
        fields = line.split(":")
        if fields[0] == name:
            return fields
    raise AssertionError(f"{root / 'etc' / db}: no entry {name!r}")


@pytest.fixture(scope="module")
def box():
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed: the install steps need them")
    if os.geteuid() != 0:
        pytest.skip("the install steps run as root (they give files to the user odonetd)")
    # a folder the service's user can reach (pytest's tmp_path sits under a 0700 folder)
    work = Path(tempfile.mkdtemp(prefix="odonetd-box-"))
    os.chmod(work, 0o755)
    try:
        root = work / "root"
        root.mkdir()
        src = copy_source_tree(work / "src")
        # the block's own `python3 -m venv` finds this one and keeps it: it only adds the
        # dependencies of the test interpreter, the package is installed by the block's pip
        seed_venv(root / "opt" / "odonetd")
        block = readme_blocks(SECTION)[0]
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=src, capture_output=True, text=True,
                           timeout=600, env=user_env(work, DESTDIR=str(root)))
        assert r.returncode == 0, f"the README block failed:\n{block}\n{r.stdout}\n{r.stderr}"
        uid = int(_ids(root, "passwd", "odonetd")[2])
        gid = int(_ids(root, "group", "odonetd")[2])
        yield Box(root, src, r.stdout + r.stderr, uid, gid)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _mode_owner(p: Path) -> tuple[str, int, int]:
    st = p.lstat()
    return oct(stat.S_IMODE(st.st_mode)), st.st_uid, st.st_gid


def test_the_block_is_the_one_that_is_documented():
    blocks = readme_blocks(SECTION)
    assert len(blocks) >= 2, "the section has the install block and the start block"
    first = blocks[0]
    for needle in ("systemd-sysusers", "systemd-tmpfiles", "pip\" install", "check-config --model"):
        assert needle in first
    assert "systemctl" not in first  # what acts on the running system is in the second block
    assert "systemctl enable --now odonetd" in blocks[1]


def test_the_user_and_group_come_from_the_sysusers_file(box):
    pw = _ids(box.root, "passwd", "odonetd")
    assert pw[0] == "odonetd" and pw[5] == "/var/lib/odonetd" and pw[6] == "/usr/sbin/nologin", pw
    assert 0 < box.uid < 1000 and 0 < box.gid < 1000  # a system user
    lines = [ln.split() for ln in (REPO / "systemd" / "odonetd.sysusers").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert [ln[:2] for ln in lines] == [["u", "odonetd"]]
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read(box.root / "etc/systemd/system/odonetd.service")
    assert unit["Service"]["User"] == "odonetd" and unit["Service"]["Group"] == "odonetd"


def test_files_folders_owners_and_modes(box):
    r, u, g = box.root, box.uid, box.gid
    want = {
        "etc/odonetd": ("0o755", 0, 0),
        "etc/odonetd/odonetd.yaml": ("0o640", 0, g),
        "var/lib/odonetd": ("0o700", u, g),
        "var/lib/odonetd/labels": ("0o700", u, g),
        "var/log/odonetd": ("0o750", u, g),
        "var/log/odonetd/recordings": ("0o750", u, g),
        "etc/systemd/system/odonetd.service": ("0o644", 0, 0),
        "etc/systemd/system/odonetd.service.d/can0.conf": ("0o644", 0, 0),
        "etc/systemd/network/80-can0.network": ("0o644", 0, 0),
        "etc/udev/rules.d/99-odonetd-serial.rules": ("0o644", 0, 0),
        "usr/lib/sysusers.d/odonetd.conf": ("0o644", 0, 0),
        "usr/lib/tmpfiles.d/odonetd.conf": ("0o644", 0, 0),
        "usr/share/doc/odonetd/README.md": ("0o644", 0, 0),
    }
    got = {k: _mode_owner(r / k) for k in want}
    assert got == want
    assert (r / "etc/odonetd/odonetd.yaml").read_bytes() == (REPO / "systemd/odonetd.yaml").read_bytes()
    assert os.readlink(r / "usr/local/bin/odonetd") == "/opt/odonetd/bin/odonetd"
    assert f"OK {r}/etc/odonetd/odonetd.yaml" in box.output


def _can_read_as(path: Path, uid: int, gid: int) -> bool:
    pid = os.fork()
    if pid == 0:  # the child drops to that user and tries
        try:
            os.setgroups([])
            os.setgid(gid)
            os.setuid(uid)
            with open(path, "rb") as fh:
                fh.read(1)
            os._exit(0)
        except BaseException:
            os._exit(1)
    return os.waitpid(pid, 0)[1] == 0


def test_the_service_user_reads_the_config_and_no_one_else_does(box):
    cfg = box.root / "etc/odonetd/odonetd.yaml"
    assert _can_read_as(cfg, box.uid, box.gid)
    assert not _can_read_as(cfg, box.uid + 1, box.gid + 1)  # another unprivileged user


def test_the_installed_package_is_not_editable_and_finds_its_model(box, tmp_path):
    venv = box.root / "opt" / "odonetd"
    pkg = site_packages(venv) / "odonetd"
    assert (pkg / "models" / "odonet.onnx").is_file() and not list(site_packages(venv).glob("__editable__*"))
    r = subprocess.run([str(venv / "bin" / "odonetd"), "--version"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120, env=user_env(tmp_path))
    assert r.returncode == 0 and f"model {pkg / 'models' / 'odonet.onnx'} sha256 " in r.stdout, r.stdout + r.stderr


def test_the_upgrade_keeps_an_edited_configuration(box):
    cfg = box.root / "etc/odonetd/odonetd.yaml"
    edited = cfg.read_text() + "\n# edited on the box\n"
    cfg.write_text(edited)
    block = readme_blocks(SECTION)[0]
    config_lines = "\n".join(ln for ln in block.splitlines() if "odonetd.yaml" in ln and "check-config" not in ln)
    assert config_lines.startswith("test -e ")
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", config_lines], cwd=box.src, capture_output=True, text=True,
                       timeout=60, env=user_env(box.root.parent, DESTDIR=str(box.root)))
    assert r.returncode == 0, r.stderr
    assert cfg.read_text() == edited


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verifies_the_installed_unit_with_its_drop_in(box):
    """Verified inside the root, so the ExecStart= binary is the installed one; the root gets this
    machine's own units (sysinit.target and the rest a box has)."""
    units = Path("/usr/lib/systemd/system")
    if not (units / "sysinit.target").is_file():
        pytest.skip(f"{units} has no sysinit.target: no system units to verify against")
    shutil.copytree(units, box.root / "usr/lib/systemd/system", symlinks=True, dirs_exist_ok=True)
    verify = ["systemd-analyze", "verify", f"--root={box.root}", "/etc/systemd/system/odonetd.service"]
    r = subprocess.run(verify, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and not (r.stdout + r.stderr).strip(), r.stdout + r.stderr
    # the drop-in is read: a key systemd does not know in it is reported
    dropin = box.root / "etc/systemd/system/odonetd.service.d/can0.conf"
    text = dropin.read_text()
    try:
        dropin.write_text(text + "NoSuchKey=1\n")
        r = subprocess.run(verify, capture_output=True, text=True, timeout=120)
        assert "can0.conf" in r.stderr and "NoSuchKey" in r.stderr, r.stderr
    finally:
        dropin.write_text(text)
