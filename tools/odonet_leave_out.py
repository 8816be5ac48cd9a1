#!/usr/bin/env python3
"""Leave-one-vehicle-out and leave-one-drive-out OdoNet: train without the drives, score on them.

The tool lives in :mod:`odonetlab.studies.leave_out` (its documentation and options: ``--help``).
"""

from odonetlab.studies.leave_out import main

if __name__ == "__main__":
    raise SystemExit(main())
