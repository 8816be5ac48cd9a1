#!/usr/bin/env python3
"""Fine-tune the shipped OdoNet on a box's own label store (no reference odometer needed).

The tool lives in :mod:`odonetlab.training.finetune` (its documentation and options: ``--help``).
"""

from odonetlab.training.finetune import main

if __name__ == "__main__":
    raise SystemExit(main())
