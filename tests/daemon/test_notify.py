"""sd_notify over a real AF_UNIX datagram socket."""

from __future__ import annotations

import os
import socket
import uuid

import pytest

from odonetd.io.notify import SystemdNotifier


@pytest.fixture()
def listener(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield str(path), sock
    sock.close()


def test_ready_watchdog_stopping_arrive_as_datagrams(listener):
    path, sock = listener
    n = SystemdNotifier(environ={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("model loaded, inputs open")
    assert sock.recv(4096) == b"READY=1\nSTATUS=model loaded, inputs open"
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    assert n.sent == 3 and n.failed == 0
    n.close()


def test_abstract_socket_name(tmp_path):
    name = f"odonetd-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        n = SystemdNotifier(environ={"NOTIFY_SOCKET": "@" + name})
        assert n.status("replaying")
        assert sock.recv(4096) == b"STATUS=replaying"
    finally:
        sock.close()


def test_without_notify_socket_is_a_no_op():
    n = SystemdNotifier(environ={})
    assert not n.enabled
    assert n.ready() is False
    assert n.sent == 0 and n.failed == 0


def test_a_vanished_socket_is_counted_not_raised(tmp_path):
    n = SystemdNotifier(environ={"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert n.watchdog() is False
    assert n.failed == 1 and "FileNotFoundError" in n.last_error


def test_value_with_newline_is_refused(listener):
    path, _ = listener
    with pytest.raises(ValueError):
        SystemdNotifier(environ={"NOTIFY_SOCKET": path}).status("two\nlines")


def test_watchdog_interval_is_half_of_watchdog_usec():
    me = str(os.getpid())
    assert SystemdNotifier(environ={"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": me}).watchdog_interval_s == 2.5
    assert SystemdNotifier(environ={"WATCHDOG_USEC": "4000000"}).watchdog_interval_s == 2.0
    # meant for another process, absent or garbage: no watchdog
    assert SystemdNotifier(environ={"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}).watchdog_interval_s is None
    assert SystemdNotifier(environ={}).watchdog_interval_s is None
    assert SystemdNotifier(environ={"WATCHDOG_USEC": "x"}).watchdog_interval_s is None
