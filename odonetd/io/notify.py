"""The systemd notification protocol (sd_notify), written by hand.

A service of ``Type=notify`` tells systemd about itself by sending newline-separated
``KEY=VALUE`` assignments as one datagram to the ``AF_UNIX`` socket named in ``NOTIFY_SOCKET``
(a path, or an abstract name when it starts with ``@``). See sd_notify(3):

- ``READY=1`` once start-up is complete (model loaded, inputs open);
- ``WATCHDOG=1`` at least every half of ``WATCHDOG_USEC`` microseconds when ``WatchdogSec=``
  is set (and ``WATCHDOG_PID``, when present, names this process);
- ``STOPPING=1`` when a graceful stop begins; ``STATUS=...`` a one-line human status.

Without ``NOTIFY_SOCKET`` (run from a shell) every call is a no-op. A send that fails (systemd
gone, socket full) is counted, never raised: notification must not stop the daemon.
"""

from __future__ import annotations

import os
import socket
from typing import Mapping


def _address(name: str) -> str | bytes:
    if name.startswith("@"):
        return b"\0" + name[1:].encode()  # abstract namespace
    return name


class SystemdNotifier:
    """Sends sd_notify datagrams to ``socket_path`` (default: ``$NOTIFY_SOCKET``)."""

    def __init__(self, socket_path: str | None = None, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.socket_path = socket_path if socket_path is not None else env.get("NOTIFY_SOCKET") or None
        self.sent = 0
        self.failed = 0
        self.last_error: str | None = None
        self._sock: socket.socket | None = None
        self._watchdog_usec = _watchdog_usec(env)

    @property
    def enabled(self) -> bool:
        return self.socket_path is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send ``WATCHDOG=1`` (half of ``WATCHDOG_USEC``), or None when not asked."""
        if self._watchdog_usec is None:
            return None
        return self._watchdog_usec / 2e6

    def notify(self, **fields: object) -> bool:
        """Send ``KEY=VALUE`` lines (keyword names are upper-cased). True when it was sent."""
        if not self.enabled:
            return False
        lines = []
        for key, value in fields.items():
            text = str(value)
            if "\n" in text:
                raise ValueError(f"sd_notify: value of {key} holds a newline")
            lines.append(f"{key.upper()}={text}")
        payload = "\n".join(lines).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, _address(self.socket_path))  # type: ignore[arg-type]
        except OSError as exc:
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.close()
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify(READY=1, **({"STATUS": status} if status else {}))

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def stopping(self, status: str = "") -> bool:
        return self.notify(STOPPING=1, **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _watchdog_usec(env: Mapping[str, str]) -> int | None:
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None  # meant for another process (sd_watchdog_enabled(3))
    try:
        usec = int(raw)
    except ValueError:
        return None
    return usec if usec > 0 else None
