#!/usr/bin/env python3
"""Whether a seed ensemble's spread says how wrong the network is on a car it never saw.

The tool lives in :mod:`odonetlab.studies.ensemble_spread` (its documentation and options: ``--help``).
"""

from odonetlab.studies.ensemble_spread import main

if __name__ == "__main__":
    raise SystemExit(main())
