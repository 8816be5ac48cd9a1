"""Studies of the speed sources (the network's window length, the wheel-rotation line), run by
their launchers in ``tools/``."""
