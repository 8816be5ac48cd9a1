"""READY=1 is one datagram: the daemon sends it again until it could be sent.

The daemon runs in-process on two real ptys with ``NOTIFY_SOCKET`` naming a socket that does
not exist yet (the send fails: ENOENT); the socket is bound after the first try, and the retry
(every ``READY_RETRY_S``) must reach it.
"""

from __future__ import annotations

import asyncio
import os
import socket
import time
import uuid

from odonetd.config import config_from_mapping
from odonetd.daemon import READY_RETRY_S, Daemon
from odonetd.io.notify import SystemdNotifier

from daemon_helpers import make_pty, with_model


def test_a_ready_that_could_not_be_sent_is_sent_again(tmp_path, tiny_model):
    imu_m, imu_port = make_pty()
    gnss_m, gnss_port = make_pty()
    cfg = config_from_mapping(with_model({
        "inputs": {"imu": {"port": imu_port, "idle_reopen_s": 0.0}, "gnss": {"port": gnss_port, "idle_reopen_s": 0.0}},
        "output": {"interface": "virtual", "channel": f"ready-{uuid.uuid4().hex[:8]}"},
        "recorder": {"enabled": False},
        "persistence": {"state_file": str(tmp_path / "state.json")},
        "health": {"metrics_file": str(tmp_path / "metrics.json")},
    }, *tiny_model))
    path = tmp_path / "notify.sock"  # not bound yet
    d = Daemon(cfg, notifier=SystemdNotifier(socket_path=str(path)))

    async def main():
        run = asyncio.ensure_future(d.run())
        await asyncio.wait_for(d.ready.wait(), 10.0)
        assert d.health.get("notify.ready_failed") == 1 and d.notifier.sent == 0, d.notifier.last_error
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(str(path))
        sock.setblocking(False)
        t0 = time.monotonic()
        got = await asyncio.wait_for(asyncio.get_running_loop().sock_recv(sock, 4096), 3 * READY_RETRY_S)
        waited = time.monotonic() - t0
        sent = d.notifier.sent
        d.stop()
        rc = await asyncio.wait_for(run, 10.0)
        sock.close()
        return got, waited, sent, rc

    try:
        got, waited, sent, rc = asyncio.run(main())
    finally:
        os.close(imu_m)
        os.close(gnss_m)
    assert got == b"READY=1\nSTATUS=running"
    assert waited <= 1.5 * READY_RETRY_S and sent == 1  # sent again once, then no more READY
    assert rc == 0
