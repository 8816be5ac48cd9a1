#!/usr/bin/env python3
"""Would a longer window help? Leave-one-drive-out OdoNet at other window lengths (a study, not the shipped model).

The tool lives in :mod:`odonetlab.studies.window_study` (its documentation and options: ``--help``).
"""

from odonetlab.studies.window_study import main

if __name__ == "__main__":
    raise SystemExit(main())
