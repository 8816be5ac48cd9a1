"""Log lines carry their syslog priority (``<N>``) when stderr is the journal's stream.

A real process with a real pipe as stderr: ``JOURNAL_STREAM`` names that pipe's device and inode
as systemd names the journal stream it connects a service to.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys

from odonetd.io.journal import JournalFormatter, make_formatter, stream_is_journal, syslog_priority

SCRIPT = r"""
import logging
from odonetd.cli import _setup_logging
_setup_logging("debug")
log = logging.getLogger("odonetd.test")
log.debug("d"); log.info("i"); log.warning("w"); log.error("e"); log.critical("c")
try:
    raise ValueError("boom")
except ValueError:
    log.exception("failed")
"""


def _run(journal_stream: str | None) -> list[str]:
    r, w = os.pipe()
    st = os.fstat(w)
    env = {k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"}
    if journal_stream == "this pipe":
        env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
    elif journal_stream is not None:
        env["JOURNAL_STREAM"] = journal_stream
    p = subprocess.Popen([sys.executable, "-c", SCRIPT], stderr=w, stdout=subprocess.DEVNULL, env=env)
    os.close(w)
    with os.fdopen(r) as fh:
        text = fh.read()
    assert p.wait(timeout=120) == 0, text
    return text.splitlines()


def test_under_the_journal_every_line_starts_with_its_priority():
    lines = _run("this pipe")
    assert lines[:5] == ["<7>DEBUG odonetd.test: d", "<6>INFO odonetd.test: i", "<4>WARNING odonetd.test: w",
                         "<3>ERROR odonetd.test: e", "<2>CRITICAL odonetd.test: c"]
    trace = lines[5:]
    assert trace[0] == "<3>ERROR odonetd.test: failed" and trace[-1] == "<3>ValueError: boom"
    assert len(trace) >= 3 and all(ln.startswith("<3>") for ln in trace), trace


def test_elsewhere_the_lines_stay_plain():
    for env in (None, "1:2", "garbage"):  # no journal; the journal's stream is another one; unreadable
        lines = _run(env)
        assert lines[0] == "DEBUG odonetd.test: d" and not any(ln.startswith("<") for ln in lines), (env, lines)


def test_priorities_of_the_levels_and_the_formatter_choice(tmp_path):
    assert [syslog_priority(x) for x in (logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR,
                                         logging.CRITICAL, logging.INFO + 5, 1)] == [7, 6, 4, 3, 2, 6, 7]
    with open(tmp_path / "f", "w") as fh:
        st = os.fstat(fh.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert stream_is_journal(fh, env) and isinstance(make_formatter("%(message)s", fh, env), JournalFormatter)
        assert not isinstance(make_formatter("%(message)s", fh, {}), JournalFormatter)
