"""The edges of the daemon: serial ports, the CAN output, systemd notify, journal priorities, metrics, the replay of a recording and its track export, the demo drive."""
