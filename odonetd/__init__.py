"""odonetd: learned pseudo-odometer + INS/GNSS EKF, virtual wheel speed on CAN."""
__version__ = "0.1.0"
