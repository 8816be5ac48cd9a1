#!/usr/bin/env python3
"""Train OdoNet on the recorded drives and write models/odonet.onnx, odonet.pt, odonet.json, odonet_loss.png.

The tool lives in :mod:`odonetlab.training.train_cli` (its documentation and options: ``--help``).
"""

from odonetlab.training.train_cli import main

if __name__ == "__main__":
    raise SystemExit(main())
