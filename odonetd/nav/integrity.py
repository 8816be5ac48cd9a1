"""Filter consistency (integrity) monitor: is the covariance still covering the real error?

Innovation-based, as Groves 2013 (17.3.1, 17.4) describes it: for a consistent filter the
normalised innovation squared ``NIS = y^2 / S`` (S = H P H^T + R, before the update) of each
measurement component is chi-square distributed with 1 degree of freedom, mean 1. An IMU fault
the gating only partly sees (a stuck axis, a gyro bias step) leaves the filter overconfident:
its speed std stays at a few cm/s while the real error grows to metres per second. Its NHC
innovations then stay far outside their covariance, update after update: their mean over a
sliding window rises far above any chi-square bound.

    mon = IntegrityMonitor(cfg.integrity)
    mon.add_nhc(t_s, nis)                  # each NHC update's per-component NIS (lateral, vertical)
    mon.add_gnss(t_s, used_whole)          # each usable fix: taken whole in the horizontal or not
    ev = mon.evaluate(t_s)                 # after either: "ok" / "inconsistent" / "failed", inflate?

Rule (every NHC update):

- alarm when the window mean NIS (``window_s``, at least ``min_samples`` updates) of a component
  exceeds its bound ``nhc_nis_max``; "failed" (grossly inconsistent) above ``gross_factor`` times it;
- the alarm is latched ("failed" while a gross mean was seen within ``clear_s``): it clears once
  every window mean has stayed within its bound for ``clear_s`` and at least ``clear_fixes`` GNSS
  fixes were taken whole (horizontal, through the gate) in that time, i.e. GNSS confirms the
  filter again;
- ``inflate`` is True at the alarm's onset and every ``recover_every_s`` while the condition
  persists: the navigator then grows the velocity, attitude and gyro bias variances (the states an
  IMU fault corrupts) so that the filter can take GNSS and NHC again (a fault-recovery step);
  while the alarm stands the navigator also resets position and velocity to GNSS after
  ``integrity.reset_after_s`` of rejected fixes instead of ``gating.gnss_reset_after_s``.

Pure and synchronous; the navigator owns one and counts its episodes in health.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

from odonetd.nav.config import IntegrityConfig

IntegrityLevel = Literal["ok", "inconsistent", "failed"]


@dataclass(frozen=True)
class IntegrityEvent:
    level: IntegrityLevel
    onset: bool  # the alarm started with this evaluation
    inflate: bool  # the navigator should inflate its covariance now
    ratio: float  # largest window mean NIS / its bound (nan while a window is too short)


class WindowMean:
    """Mean of values over a sliding time window (running sums, O(1) per sample)."""

    def __init__(self, window_s: float, n: int):
        self.window_s = window_s
        self._buf: deque[tuple[float, tuple[float, ...]]] = deque()
        self._sum = [0.0] * n

    def add(self, t_s: float, values) -> None:
        v = tuple(float(x) for x in values)
        self._buf.append((t_s, v))
        s = self._sum
        for i, x in enumerate(v):
            s[i] += x
        self.trim(t_s)

    def trim(self, t_s: float) -> None:
        buf, s = self._buf, self._sum
        while buf and buf[0][0] <= t_s - self.window_s:
            _, v = buf.popleft()
            for i, x in enumerate(v):
                s[i] -= x
        if not buf:
            for i in range(len(s)):
                s[i] = 0.0  # no drift of the running sums

    def __len__(self) -> int:
        return len(self._buf)

    def means(self) -> list[float]:
        n = len(self._buf)
        return [x / n for x in self._sum] if n else [math.nan] * len(self._sum)

    def clear(self) -> None:
        self._buf.clear()
        self._sum = [0.0] * len(self._sum)


class IntegrityMonitor:
    """Windowed NHC NIS against its bounds, latched until GNSS confirms the filter (module docstring)."""

    def __init__(self, cfg: IntegrityConfig | None = None):
        self.cfg = cfg = cfg or IntegrityConfig()
        self._nhc = WindowMean(cfg.window_s, 2)
        self._bounds = tuple(float(b) for b in cfg.nhc_nis_max)
        self._alarm = False
        self._failed = False
        self._t_inflate = -math.inf
        self._t_bad = -math.inf  # last time a window mean was over its bound
        self._t_gross = -math.inf  # last time one was over gross_factor times it
        self._whole: deque[float] = deque()  # times of fixes taken whole since the last bad window
        self._ratio = math.nan

    @property
    def level(self) -> IntegrityLevel:
        if not self._alarm:
            return "ok"
        return "failed" if self._failed else "inconsistent"

    @property
    def ratio(self) -> float:
        return self._ratio

    def add_nhc(self, t_s: float, nis) -> None:
        """One NHC update's NIS per component (lateral, vertical), before the update."""
        # an infinite NIS (S = 0) would poison the running sums; a huge one says the same
        self._nhc.add(t_s, (min(float(x), 1e12) if math.isfinite(x) else 1e12 for x in nis))

    def add_gnss(self, t_s: float, used_whole: bool) -> None:
        """A usable fix (type, std and latency accepted): ``used_whole`` when the gate took its
        horizontal components (GNSS agrees with the filter)."""
        if used_whole:
            self._whole.append(t_s)
            while self._whole and self._whole[0] < t_s - self.cfg.clear_s:
                self._whole.popleft()

    def flag(self, t_s: float) -> bool:
        """An inconsistency the navigator saw itself (fixes stepping away along one line, its velocity
        off; a fix taken only through the lock-out escape): latched as a window over its bound is,
        until GNSS confirms the filter. True at onset."""
        onset = not self._alarm
        self._t_bad = t_s
        self._whole.clear()
        self._alarm = True
        return onset

    def reset(self) -> None:
        """The filter was re-initialised (from GNSS): the window is of the old solution."""
        self._nhc.clear()

    def evaluate(self, t_s: float) -> IntegrityEvent:
        """Judge the windows at ``t_s`` (after an NHC update or a fix); see the module docstring."""
        cfg = self.cfg
        bad = gross = False
        ratio = math.nan
        self._nhc.trim(t_s)
        if len(self._nhc) >= cfg.min_samples:
            ratio = 0.0
            for m, b in zip(self._nhc.means(), self._bounds):
                r = m / b
                ratio = max(ratio, r)
                bad |= r > 1.0
                gross |= r > cfg.gross_factor
        self._ratio = ratio
        onset = inflate = False
        if bad:
            self._t_bad = t_s
            self._whole.clear()
            if not self._alarm:
                self._alarm = onset = True
            if gross:
                self._t_gross = t_s
            self._failed = t_s - self._t_gross < cfg.clear_s
            if cfg.recover and t_s - self._t_inflate >= cfg.recover_every_s:
                self._t_inflate = t_s
                inflate = True
        elif self._alarm:
            self._failed = t_s - self._t_gross < cfg.clear_s
            while self._whole and self._whole[0] < t_s - cfg.clear_s:
                self._whole.popleft()
            if t_s - self._t_bad >= cfg.clear_s and len(self._whole) >= cfg.clear_fixes:
                self._alarm = self._failed = False
                self._t_inflate = -math.inf
        return IntegrityEvent(self.level, onset, inflate, ratio)


__all__ = ["IntegrityEvent", "IntegrityLevel", "IntegrityMonitor", "WindowMean"]
