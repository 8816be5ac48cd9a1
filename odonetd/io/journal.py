"""Log lines with their syslog priority for the systemd journal (sd-daemon ``<N>`` prefixes).

Under systemd, stderr is a stream to journald, which gives every line the unit's default
priority (info) unless the line starts with ``<N>`` (``SyslogLevelPrefix=yes``, the default).
systemd announces that stream in ``JOURNAL_STREAM=DEV:INODE``; when it names the stream this
process writes its logs to, :class:`JournalFormatter` starts every line of a record (a
traceback's lines too) with the record's priority, so ``journalctl -p warning -u odonetd``
shows the warnings and errors only. Anywhere else (a terminal, a file, a pipe) lines stay plain.
"""

from __future__ import annotations

import logging
import os
from typing import IO

# syslog(3) priorities (sd-daemon.h SD_CRIT ... SD_DEBUG) of the logging levels.
PRIORITIES: tuple[tuple[int, int], ...] = (
    (logging.CRITICAL, 2),
    (logging.ERROR, 3),
    (logging.WARNING, 4),
    (logging.INFO, 6),
    (logging.DEBUG, 7),
)


def syslog_priority(levelno: int) -> int:
    """The syslog priority of a logging level (a level between two takes the lower one's)."""
    for level, prio in PRIORITIES:
        if levelno >= level:
            return prio
    return 7


def stream_is_journal(stream: IO[str], environ: dict[str, str] | None = None) -> bool:
    """True when ``JOURNAL_STREAM`` names the device and inode of ``stream``'s file descriptor."""
    env = os.environ if environ is None else environ
    value = env.get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep or not dev.isdigit() or not ino.isdigit():
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (int(dev), int(ino))


class JournalFormatter(logging.Formatter):
    """A formatter that puts ``<N>`` (the record's syslog priority) before every line."""

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).split("\n"))


def make_formatter(fmt: str, stream: IO[str], environ: dict[str, str] | None = None) -> logging.Formatter:
    """:class:`JournalFormatter` when ``stream`` is the journal's stream, else a plain formatter."""
    return JournalFormatter(fmt) if stream_is_journal(stream, environ) else logging.Formatter(fmt)
