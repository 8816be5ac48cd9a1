#!/usr/bin/env python3
"""Whether a sigma law of the network's own speed, fitted on the validation drives, covers its error on the test drives.

The tool lives in :mod:`odonetlab.studies.uncertainty` (its documentation and options: ``--help``).
"""

from odonetlab.studies.uncertainty import main

if __name__ == "__main__":
    raise SystemExit(main())
