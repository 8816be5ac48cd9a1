"""odonetd: learned pseudo-odometer + INS/GNSS EKF, virtual wheel speed on CAN."""

import os as _os

# onnxruntime (>= 1.2x) writes a telemetry database under $HOME/.cache at import unless this is
# set; the daemon writes only under its state and log directories (least privilege).
_os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")

__version__ = "0.1.0"
