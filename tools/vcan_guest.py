#!/usr/bin/env python3
"""Run a command on a real SocketCAN ``vcan0``, even on a host whose kernel has no CAN: a launcher
of :mod:`odonetlab.faults.vcan_guest` (its docstring says how; stdlib only, so it is run by path
and works before the repository is installed).

    python tools/vcan_guest.py fetch
    python tools/vcan_guest.py run -- CMD...
"""

import runpy
from pathlib import Path

if __name__ == "__main__":
    runpy.run_path(str(Path(__file__).resolve().parents[1] / "odonetlab" / "faults" / "vcan_guest.py"), run_name="__main__")
