"""The learned pseudo-odometer: compensated sample -> window -> network -> speed filter -> standstill flag.

The daemon calls :meth:`PseudoOdometer.push` once per compensated 50 Hz sample (from
:func:`odonetd.speed.cleaning.compensate` with the filter's current biases and mounting). Once
the window is full (``ModelConfig.window`` samples, 1 s) the network runs on every
``SpeedConfig.network_stride``-th sample and each run returns a :class:`PseudoOdoOutput` for the
window's end time; the post-filter steps on every sample (its forward specific force).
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
        compare other filters through this same class, odonetlab/training/postfilters.py); such a
        filter takes a network speed on every sample (``cfg.network_stride`` 1)."""
        if postfilter is not None and cfg.network_stride != 1:
            raise ValueError(f"PseudoOdometer: a post-filter given needs speed.network_stride 1, not {cfg.network_stride}")
        self.model = model
        self.cfg = cfg
        self.window = RingWindow(cfg.model.window, len(cfg.model.channels))
        self.stride = cfg.network_stride
        self.filter = postfilter if postfilter is not None else make_postfilter(cfg, stride=self.stride)
        self.counters = PseudoOdoCounters()
        self._last_t = -math.inf
        self._max_gap = max(cfg.max_gap_s, 1.5 / cfg.model.sample_rate_hz)
        self._skipped = self.stride - 1  # samples the network skipped since it last ran (the first full window runs it)

    def reset(self) -> None:
        self.window.reset()
        self.filter.reset()
        self._last_t = -math.inf
        self._skipped = self.stride - 1

    def push(self, t_s: float, omega_v, f_v) -> PseudoOdoOutput | None:
        """Add one compensated sample (rad/s, m/s^2, vehicle FRD; three values each); an output where
        the network ran on it (every ``network_stride``-th sample once the window is full), else None."""
        c = self.counters
        c.samples += 1
        w0, w1, w2 = omega_v
        f0, f1, f2 = f_v
        if not (math.isfinite(t_s) and math.isfinite(w0 + w1 + w2 + f0 + f1 + f2)):  # a nan or an inf in the sum
            c.bad_samples += 1
            self.window.reset()
            self._skipped = self.stride - 1
            return None
        dt = t_s - self._last_t
        if self._last_t != -math.inf and (dt <= 0.0 or dt > self._max_gap):
            c.gaps += 1
            self.reset()
        self._last_t = t_s
        self.window.push_parts(omega_v, f_v)
        if not self.window.full:
            return None
        if self._skipped < self.stride - 1:
            self._skipped += 1
            self.filter.step(None, f0)
            return None
        self._skipped = 0
        raw = self.model.predict(self.window.view())
        filtered = self.filter.step(raw, f0)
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
