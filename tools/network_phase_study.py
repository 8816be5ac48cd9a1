#!/usr/bin/env python3
"""The outage figures with the network run on other samples: how far a figure moves when nothing of the method changes.

The tool lives in :mod:`odonetlab.studies.network_phase` (its documentation and options: ``--help``).
"""

from odonetlab.studies.network_phase import main

if __name__ == "__main__":
    raise SystemExit(main())
