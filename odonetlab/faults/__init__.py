"""Fault-injection harnesses: what the reliability tests, ``tools/soak.py`` and
``tools/reliability_report.py`` drive the daemon with (docs/reliability.md reads their results).

- :mod:`odonetlab.faults.model`: a small stand-in ONNX model (the real loader checks it like OdoNet) for
  when the trained model is not in the checkout;
- :mod:`odonetlab.faults.inputs`: input bytes from the simulator (IMU frames in the firmware protocol at
  50 Hz, UBX NAV-PVT + NAV-HPPOSLLH) and wire-level sensor faults (stuck or saturated axis, gyro
  bias step, a 50 m GNSS jump, RTK fixed -> float -> single, fixes with a wrong time);
- :mod:`odonetlab.faults.serial_proxy`: a byte-level fault proxy between two pty pairs (drop, duplicate,
  bit-flip, delay, close and reopen the port, flood at 10x);
- :mod:`odonetlab.faults.can_env`: a CAN environment for the daemon's output code (a python-can bus that
  refuses frames with ENOBUFS, goes down, goes away and comes back, sends error frames);
- :mod:`odonetlab.faults.daemon_proc`: running ``odonetd run`` as a subprocess on ptys with a NOTIFY_SOCKET
  listener, a fork server for fast power-cut cycles, and process inspection (/proc).
- :mod:`odonetlab.faults.vcan_guest`: a QEMU guest with a real SocketCAN vcan0 for a host whose
  kernel has no CAN (``tools/vcan_guest.py`` runs it); :mod:`odonetlab.faults.vm_power_cut` and
  :mod:`odonetlab.faults.vm_sandbox` boot it to cut the power of a whole machine and to check
  the systemd unit's sandbox under systemd as PID 1.
"""
