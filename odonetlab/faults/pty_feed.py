"""Real serial ports for the daemon without hardware: pty pairs, and a feeder process that writes a
schedule of recorded bytes into them at real time (used by tests/daemon and tools/bench.py).

    imu_master, imu_port = make_pty()          # the daemon opens imu_port like a UART
    write_schedule(path, [(t_s, "imu" | "gnss", bytes), ...])
    subprocess.run([sys.executable, "-c", FEEDER, str(path), str(imu_master), str(gnss_master)])
"""

from __future__ import annotations

import os
import pickle
import tty
from pathlib import Path

# runs as ``python -c FEEDER SCHEDULE IMU_FD GNSS_FD`` (the master fds are inherited with pass_fds)
FEEDER = r"""
import os, pickle, sys, time
sched = pickle.load(open(sys.argv[1], "rb"))
fds = {"imu": int(sys.argv[2]), "gnss": int(sys.argv[3])}
t0 = time.monotonic()
for t, src, data in sched:
    d = t - (time.monotonic() - t0)
    if d > 0:
        time.sleep(d)
    os.write(fds[src], data)
"""


def make_pty() -> tuple[int, str]:
    """A pty in raw mode: (master fd to write into, slave device path for the daemon)."""
    m, s = os.openpty()
    tty.setraw(m)
    name = os.ttyname(s)
    os.close(s)
    return m, name


def write_schedule(path: Path, schedule: list[tuple[float, str, bytes]]) -> Path:
    """Write ``[(seconds from start, "imu" | "gnss", bytes)]`` for :data:`FEEDER`."""
    with open(path, "wb") as f:
        pickle.dump(schedule, f)
    return Path(path)
