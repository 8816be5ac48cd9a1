"""The last second of compensated samples, ready to hand to the model without copying.

The buffer is twice the window long and every sample is written twice (at ``i`` and
``i + length``), so the most recent ``length`` samples are always one contiguous slice of it.
The views of all ``length`` possible slices are made once at construction: :meth:`RingWindow.push`
writes 2 x 6 floats and :meth:`RingWindow.view` returns a ready-made view, with no allocation per
sample. Layout is time-major ``(1, length, channels)`` float32 (the model's input, "NTC").
"""

from __future__ import annotations

import numpy as np

from odonetd.speed.cleaning import N_CHANNELS


class RingWindow:
    def __init__(self, length: int = 50, channels: int = N_CHANNELS, dtype: type = np.float32) -> None:
        if length < 1 or channels < 1:
            raise ValueError(f"RingWindow: length {length} and channels {channels} must be >= 1")
        self.length = length
        self.channels = channels
        self._buf = np.zeros((2 * length, channels), dtype=dtype)
        # _views[k] is the window whose oldest sample sits at buffer row k
        self._views = [self._buf[k : k + length][None] for k in range(length)]
        self._next = 0  # buffer row the next sample goes to (0 .. length-1)
        self._count = 0

    def push(self, sample: np.ndarray) -> None:
        """Append one sample of ``channels`` values (the oldest falls out once full)."""
        i = self._next
        self._buf[i] = sample
        self._buf[i + self.length] = sample
        self._next = i + 1 if i + 1 < self.length else 0
        if self._count < self.length:
            self._count += 1

    def push_parts(self, omega_v: np.ndarray, f_v: np.ndarray) -> None:
        """Append one sample given as its rate (3,) and specific force (3,) parts."""
        i = self._next
        row, row2 = self._buf[i], self._buf[i + self.length]
        row[:3] = omega_v
        row[3:6] = f_v
        row2[:] = row
        self._next = i + 1 if i + 1 < self.length else 0
        if self._count < self.length:
            self._count += 1

    @property
    def full(self) -> bool:
        return self._count >= self.length

    def __len__(self) -> int:
        return self._count

    def reset(self) -> None:
        """Forget every sample (after a gap or a time jump)."""
        self._count = 0
        self._next = 0

    def view(self) -> np.ndarray:
        """The window, oldest sample first: a C-contiguous ``(1, length, channels)`` view (float32 by default).

        It is a view into the ring: it changes with the next :meth:`push`. Before the window is
        :attr:`full` the rows not yet written hold older data or zeros.
        """
        return self._views[self._next]
