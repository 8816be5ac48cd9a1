"""The learned pseudo-odometer: compensated sample -> window -> network -> speed filter -> standstill flag.

The daemon calls :meth:`PseudoOdometer.push` once per compensated 50 Hz sample (from
:func:`odonetd.speed.cleaning.compensate` with the filter's current biases and mounting). Once
the window is full (``ModelConfig.window`` samples, 1 s) it returns a :class:`PseudoOdoOutput` for the window's end time.
A gap in the sample times longer than ``SpeedConfig.max_gap_s`` (or a time going backwards)
restarts the window and the filter; a non-finite sample is counted and skipped, and it also
restarts the window (the next window would otherwise hold a hole).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from odonetd.speed.config import SpeedConfig
from odonetd.speed.postfilter import make_postfilter, zero_velocity_flag
from odonetd.speed.window import RingWindow


class SpeedPredictor(Protocol):
    def predict(self, window: np.ndarray) -> float: ...


@dataclass(frozen=True)
class PseudoOdoOutput:
    t_s: float  # time of the window's last sample: the instant the speeds refer to
    speed_raw_mps: float  # network output
    speed_filtered_mps: float  # after the post-filter (refers to t_s - filter_delay_s)
    zero_velocity: bool  # standstill flag: the filtered speed below SpeedConfig.zero_velocity_mps
    sigma_mps: float  # 1-sigma of the pseudo-odometer measurement (filtered speed)
    filter_delay_s: float  # group delay of the post-filter (0 for the shipped kalman_imu)
    # the navigator's pseudo-odometer measurement: the filtered speed at the instant it refers to
    measurement_t_s: float = math.nan
    measurement_mps: float = math.nan


@dataclass
class PseudoOdoCounters:
    samples: int = 0
    outputs: int = 0
    gaps: int = 0  # restarts after a gap or a backwards time
    bad_samples: int = 0  # non-finite samples skipped


class PseudoOdometer:
    def __init__(self, model: SpeedPredictor, cfg: SpeedConfig, postfilter=None) -> None:
        """``postfilter``: a filter object in place of the one ``cfg.postfilter`` names (studies
        compare other filters through this same class, odonetlab/training/postfilters.py)."""
        self.model = model
        self.cfg = cfg
        self.window = RingWindow(cfg.model.window, len(cfg.model.channels))
        self.filter = postfilter if postfilter is not None else make_postfilter(cfg)
        self.counters = PseudoOdoCounters()
        self._last_t = -math.inf
        self._max_gap = max(cfg.max_gap_s, 1.5 / cfg.model.sample_rate_hz)

    def reset(self) -> None:
        self.window.reset()
        self.filter.reset()
        self._last_t = -math.inf

    def push(self, t_s: float, omega_v: np.ndarray, f_v: np.ndarray) -> PseudoOdoOutput | None:
        """Add one compensated sample (rad/s, m/s^2, vehicle FRD); the output once the window is full."""
        c = self.counters
        c.samples += 1
        if not (math.isfinite(t_s) and all(map(math.isfinite, (*omega_v, *f_v)))):
            c.bad_samples += 1
            self.window.reset()
            return None
        dt = t_s - self._last_t
        if self._last_t != -math.inf and (dt <= 0.0 or dt > self._max_gap):
            c.gaps += 1
            self.reset()
        self._last_t = t_s
        self.window.push_parts(omega_v, f_v)
        if not self.window.full:
            return None
        raw = self.model.predict(self.window.view())
        filtered = self.filter.step(raw, float(f_v[0]))
        zv = bool(zero_velocity_flag(filtered, self.cfg.zero_velocity_mps))
        c.outputs += 1
        return PseudoOdoOutput(
            t_s=float(t_s),
            speed_raw_mps=raw,
            speed_filtered_mps=filtered,
            zero_velocity=zv,
            sigma_mps=self.cfg.pseudo_odo_sd_mps,
            filter_delay_s=self.filter.delay_s,
            measurement_t_s=float(t_s) - self.filter.delay_s,
            measurement_mps=filtered,
        )
