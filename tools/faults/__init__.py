"""Fault-injection harnesses of the reliability issue (issue 8).

Importable with ``tools/`` on ``sys.path`` (``import faults``), as the tests in
``tests/reliability/`` and ``tools/soak.py`` / ``tools/reliability_report.py`` do:

- :mod:`faults.model`: a small stand-in ONNX model (the real loader checks it like OdoNet) for
  when the trained model is not in the checkout;
- :mod:`faults.inputs`: input bytes from the simulator (IMU frames in the firmware protocol at
  50 Hz, UBX NAV-PVT + NAV-HPPOSLLH) and wire-level sensor faults (stuck or saturated axis, gyro
  bias step, a 50 m GNSS jump, RTK fixed -> float -> single, fixes with a wrong time);
- :mod:`faults.serial_proxy`: a byte-level fault proxy between two pty pairs (drop, duplicate,
  bit-flip, delay, close and reopen the port, flood at 10x);
- :mod:`faults.can_env`: a CAN environment for the daemon's output code (a python-can bus that
  refuses frames with ENOBUFS, goes down, goes away and comes back, sends error frames);
- :mod:`faults.daemon_proc`: running ``odonetd run`` as a subprocess on ptys with a NOTIFY_SOCKET
  listener, a fork server for fast power-cut cycles, and process inspection (/proc).
"""
