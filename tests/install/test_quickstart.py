"""README.md "Quickstart": its first command, as written, in a copy of the source tree.

(The second command is what .ci/run runs verbatim.) The virtualenv the command creates is made
first with the test interpreter's dependencies (install_helpers.seed_venv), which the command's
`python3 -m venv .venv` keeps; the project itself is installed by the command's pip.
"""

from __future__ import annotations

import re
import subprocess

from install_helpers import REPO, copy_source_tree, seed_venv, user_env

CI_COMMAND = "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test,train]' && .venv/bin/python -m pytest"


def _quickstart() -> list[str]:
    text = (REPO / "README.md").read_text()
    body = text.split("\n## Quickstart\n", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"^```sh\n(.*?)^```$", body, flags=re.S | re.M)]


def test_the_second_command_is_the_one_ci_runs():
    blocks = _quickstart()
    assert len(blocks) == 2 and blocks[1] == CI_COMMAND
    assert CI_COMMAND in (REPO / ".ci" / "run").read_text().splitlines()


def test_the_first_command_installs_and_runs_the_demo(tmp_path):
    command = _quickstart()[0]
    assert command.endswith("odonetd demo")
    src = copy_source_tree(tmp_path / "odonetd")
    seed_venv(src / ".venv")
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", command], cwd=src, capture_output=True, text=True,
                       timeout=600, env=user_env(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "frames received on the bus" in r.stdout and "0 failed their CRC" in r.stdout, r.stdout
    assert "Wheel-rotation line" in r.stdout.splitlines()[-1]
