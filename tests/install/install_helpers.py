"""Installing the project as a user would: from a copy of the source tree into fresh virtualenvs.

The virtualenvs get the project's dependencies from the interpreter running the tests (a ``.pth``
file naming its site-packages: what ``--system-site-packages`` does for a system Python), so a
test downloads at most the build backend and installs nothing but this project; the project
itself is installed by the command under test, never by this file.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
IGNORED_TOP = {".git", ".venv", "build", "dist", "out", ".cache", ".pytest_cache", ".hypothesis"}


def copy_source_tree(dest: Path) -> Path:
    """The files a clone of the working tree has (tracked, and untracked but not ignored)."""
    try:
        names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                               capture_output=True, timeout=60).stdout.decode().split("\0")
    except (OSError, subprocess.SubprocessError):
        names = None
    if names is None:  # no git: everything but the ignored build and cache folders
        shutil.copytree(REPO, dest, ignore=lambda d, n: [x for x in n if x in IGNORED_TOP or x == "__pycache__"
                                                         or x.endswith(".egg-info")])
        return dest
    for name in filter(None, names):
        src = REPO / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def python3() -> str:
    """The ``python3`` a user's shell finds (the one the README's commands run)."""
    return shutil.which("python3") or sys.executable


def seed_venv(venv: Path) -> Path:
    """A fresh virtualenv at ``venv`` that sees this interpreter's packages (not this project)."""
    subprocess.run([python3(), "-m", "venv", str(venv)], check=True, capture_output=True, timeout=120)
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site_packages(venv) / "zz-odonetd-test-deps.pth").write_text("".join(f"{p}\n" for p in paths))
    return venv


def site_packages(venv: Path) -> Path:
    found = sorted(venv.glob("lib/python3*/site-packages"))
    assert found, f"{venv}: no lib/python3*/site-packages"
    return found[0]


def user_env(tmp: Path, **extra: str) -> dict[str, str]:
    """The environment of a user's shell, less anything that would show the source tree (PYTHONPATH)
    or another virtualenv; its own cache folder (the demo drive, pip's cache); pip installs this
    project alone (the dependencies are the test interpreter's, :func:`seed_venv`)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "JOURNAL_STREAM")}
    env.update(XDG_CACHE_HOME=str(tmp / "cache"), PIP_NO_DEPS="1")
    env.update(extra)
    return env
