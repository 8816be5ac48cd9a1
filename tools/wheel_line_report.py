#!/usr/bin/env python3
"""The wheel-rotation line on real drives: its k, and how well it measures the speed along a track.

The tool lives in :mod:`odonetlab.studies.wheel_line_report` (its documentation and options: ``--help``).
"""

from odonetlab.studies.wheel_line_report import main

if __name__ == "__main__":
    raise SystemExit(main())
