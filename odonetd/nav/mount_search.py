"""The IMU mounting found while driving, from nothing (no configuration, no saved state).

Once the body attitude ``C_bn`` is known without the mounting (:mod:`odonetd.nav.alignment`,
velocity matching) and GNSS gives the velocity, the vehicle's axes in the body frame follow from
the non-holonomic assumption itself: a car moves along its forward axis (no side slip when driving
straight, no vertical velocity in the vehicle frame), so

    x_v in body = C_bn^T v_n / |v_n|           (straight, faster than ``min_speed_mps``)
    z_v in body = C_bn^T e_down, less its x_v part (the vehicle's roll on the road is zero on average)

averaged over ``min_time_s`` of straight driving, with the forward sense taken as the way the car
drives most (reversing faster than ``min_speed_mps`` is rare). The rotation is then
``C_bv = [x_v; y_v; z_v]`` (rows: the vehicle axes in body coordinates, ``y_v = z_v x x_v``), status
coarse, and the filter's two mounting states refine pitch and heading from then on (u-blox reports
the same stages of its IMU-mount alignment). This is the online counterpart of
:func:`odonetlab.nav.mounting.estimate_mounting`, which needs the whole drive.

The installer's prior, where one is given (``nav.mounting.axes``: "x forward, z up", "x backward,
z down" for a sensor upside down and turned, ...), is turned into ``C_bv`` by :func:`axes_to_dcm`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Array = np.ndarray

_DIRECTIONS = {  # vehicle-frame (forward, right, down) unit vectors
    "forward": (1.0, 0.0, 0.0), "backward": (-1.0, 0.0, 0.0),
    "right": (0.0, 1.0, 0.0), "left": (0.0, -1.0, 0.0),
    "down": (0.0, 0.0, 1.0), "up": (0.0, 0.0, -1.0),
}  # fmt: skip


def axes_to_dcm(text: str, source: str = "nav.mounting.axes") -> Array:
    """``C_bv`` from the directions two IMU axes point in the vehicle, e.g. ``"x forward, z up"``
    (any two of x, y, z; directions forward, backward, left, right, up, down). ValueError naming
    ``source`` and the text when it does not describe a right-handed set of axes."""
    parts = [p.split() for p in text.replace(";", ",").split(",") if p.strip()]
    cols: dict[str, Array] = {}
    for p in parts:
        if len(p) != 2 or p[0].lower() not in ("x", "y", "z") or p[1].lower() not in _DIRECTIONS:
            raise ValueError(f"{source}: {text!r}: each part must be '<x|y|z> <{'|'.join(_DIRECTIONS)}>', got {' '.join(p)!r}")
        cols[p[0].lower()] = np.array(_DIRECTIONS[p[1].lower()])
    if len(cols) != 2 or len(parts) != 2:
        raise ValueError(f"{source}: {text!r}: name exactly two different IMU axes")
    (a, va), (b, vb) = sorted(cols.items())
    if abs(float(va @ vb)) > 0.5:
        raise ValueError(f"{source}: {text!r}: the two axes point along the same line")
    # the third axis completes a right-handed set: x = y cross z, y = z cross x, z = x cross y
    third = ({"x", "y", "z"} - {a, b}).pop()
    nxt = {"x": ("y", "z"), "y": ("z", "x"), "z": ("x", "y")}[third]
    cols[third] = np.cross(cols[nxt[0]], cols[nxt[1]])
    # columns of C_bv are the IMU axes in vehicle coordinates (x_v = C_bv x_b)
    return np.column_stack((cols["x"], cols["y"], cols["z"]))


@dataclass(frozen=True)
class FoundMounting:
    C_bv: Array
    sd_rad: tuple[float, float]  # (pitch, yaw) std of the estimate, without the body attitude's
    samples: int


class ForwardAxisSearch:
    """Accumulates the vehicle's axes in the body frame (module docstring) until they are known."""

    def __init__(self, min_speed_mps: float, max_turn_rad_s: float, min_time_s: float, max_spread_rad: float):
        self.min_speed_mps = min_speed_mps
        self.max_turn_rad_s = max_turn_rad_s
        self.min_time_s = min_time_s
        self.max_spread_rad = max_spread_rad
        self._u: list[Array] = []
        self._d = np.zeros(3)
        self._t: list[float] = []

    def add(self, t_s: float, v_n: Array, C_bn: Array, turn_rate_rad_s: float) -> FoundMounting | None:
        """One epoch of the filter's velocity and attitude; the mounting once found, else None."""
        speed = float(np.linalg.norm(v_n))
        # a non-finite epoch (a diverged filter) would stay in the sums and poison every later one
        if not (math.isfinite(speed) and speed >= self.min_speed_mps and abs(turn_rate_rad_s) <= self.max_turn_rad_s
                and np.all(np.isfinite(C_bn))):  # fmt: skip
            return None
        self._u.append(C_bn.T @ (np.asarray(v_n, dtype=float) / speed))
        self._d += C_bn[2, :]  # C_bn^T e_down
        self._t.append(t_s)
        if self._t[-1] - self._t[0] < self.min_time_s:
            return None
        return self._estimate()

    def conclude(self, min_time_s: float) -> FoundMounting | None:
        """The mounting from the epochs so far, if they span ``min_time_s`` (less than the search's
        own) and pass its checks: for when no more epochs will come for a while (GNSS lost)."""
        if not self._t or self._t[-1] - self._t[0] < min_time_s:
            return None
        return self._estimate()

    def _estimate(self) -> FoundMounting | None:
        """The rotation from the epochs taken, or None (directions too spread: the older half dropped)."""
        U = np.array(self._u)
        m = U.sum(axis=0)
        if np.linalg.norm(m) < 0.5 * len(U):  # forwards and backwards in like measure: keep collecting
            return None
        x_v = m / np.linalg.norm(m)
        ang = np.arccos(np.clip(U @ x_v, -1.0, 1.0))
        fwd = ang < math.pi / 2  # reversing epochs are left out
        spread = float(np.sqrt(np.mean(ang[fwd] ** 2)))
        if spread > self.max_spread_rad:
            self._u, self._t, self._d = self._u[-len(self._u) // 2:], self._t[-len(self._t) // 2:], self._d * 0.5
            return None
        x_v = U[fwd].mean(axis=0)
        x_v /= np.linalg.norm(x_v)
        z_v = self._d - (self._d @ x_v) * x_v
        z_v /= np.linalg.norm(z_v)
        y_v = np.cross(z_v, x_v)
        sd = max(spread / math.sqrt(int(fwd.sum())), 1e-4)
        return FoundMounting(np.vstack((x_v, y_v, z_v)), (sd, sd), int(fwd.sum()))
