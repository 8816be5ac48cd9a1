#!/usr/bin/env python3
"""Leave-one-vehicle-out OdoNet adapted on the left-out car's first 1, 2, 5, 10 minutes of its own driving.

The tool lives in :mod:`odonetlab.studies.adaptation` (its documentation and options: ``--help``).
"""

from odonetlab.studies.adaptation import main

if __name__ == "__main__":
    raise SystemExit(main())
