"""The wheel-rotation line: the vehicle's speed from the vibration its turning wheels put into the IMU.

A wheel of rolling radius ``r`` turns at ``f = v / (2 pi r)``; tyre non-uniformity and imbalance
shake the body at that frequency and its harmonics, so the IMU's spectrum carries a line at
``f = k v`` (and ``2 k v``) with ``k = 1 / (2 pi r)`` Hz per m/s, a constant of the car (its tyres).
On this repository's drives the line is there on every axis: k = 0.55 Hz per m/s on the WID car
(r = 0.29 m) and 0.53 on the gnssimu car (``python tools/wheel_line_report.py``).

How it is used (all of it on 50 Hz IMU samples, no model):

1. Every ``hop_samples`` a spectrogram column: the power spectrum of the last ``window_samples``
   of each of the six channels (Hann window, mean removed), as log power minus its running median
   over ``whiten_bins`` neighbouring bins (a line stands out of its neighbourhood; the broad
   spectrum of the driving itself does not).
2. While the filter is GNSS-aided, ``k`` is learned from the filter's speed: the score of each
   candidate k is the whitened log power at ``h k v`` summed over the columns, the channels and
   the harmonics ``h``; k is the best candidate once ``k_learn_s`` of moving columns are in.
   The same evidence, kept per channel, says how strongly each channel carries the line (its score
   at k above its median over the k candidates): once k is known the channels are combined with
   weights in proportion to that, a matched filter's weighting (``channel_weights``; on the gnssimu
   car the line is strong on gx, gz and ay and weak on az).
   Until then, and with ``weight_channels`` off, the channels are averaged. k and the weights are
   saved in the box's state (:class:`odonetd.nav.navigator.PersistedNavState`) and a start takes
   them from there until its own evidence replaces them (a box that starts in a garage has both:
   with k alone, a line carried by few axes is buried by the others, as on the gnssimu car).
3. Without GNSS, the line measures the speed *along the filter's own speed track*: the track is the
   navigator's forward speed with its filter corrections taken out
   (:meth:`odonetd.nav.navigator.Navigator.speed_track`), so over ``segment_s`` it follows the true
   speed's shape up to what the mechanisation has drifted, ``track(t) - v(t) = d + r (t - t_now)``.
   The candidates (d, r) are searched within ``offset_range_mps`` of the filter's own belief
   (``track_now - fused_now``) and ``drift_range_mps2``; the best is the one whose frequencies
   ``h k (track - d - r (t - t_now))`` collect the most line power over the segment (a matched
   filter along the track: tens of columns and six channels, where one column alone is ambiguous),
   and the measured speed is ``track_now - d``, given to the navigator as a wheel-speed measurement
   (the core then leaves the network's speed out: ``supersedes_network_s``).

A measurement is made only when the line stands out: the mean whitened log power at the best
candidate must exceed the median over the candidates by ``min_contrast`` and every candidate that
puts the speed now more than ``ambiguity_mps`` away by ``min_margin`` (another speed-proportional
line, an engine order in a gear, looks like an offset while the speed is steady; a drift of the
track that the segment does not resolve moves the speed now), and the best offset must not sit at
the edge of the search range; below ``min_speed_mps`` the line is too low to resolve. And it must be
confirmed: the segment before (``update_every_s`` earlier) passed these tests too and put the track's
offset within ``confirm_mps`` of this one.

The work of a column is spread over the samples that follow it, so that no one sample carries it
all: the spectrum on the column's own sample, the k evidence on the next, then the segment's search
in blocks of at most ``SEARCH_BLOCK`` candidates, one block per sample (all of it done before the
next column); a sample that already carries a GNSS update does no step (``push``'s ``busy``). The
values are those of doing it at once; a measurement comes out on the sample that ends the search,
carried to that sample along the track with the drift found (``track(t) - v(t) = d + r (t - t_column)``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import numpy.fft  # noqa: F401  numpy loads these on first use: here at start-up, not on the sample of
import numpy.ma  # noqa: F401  the drive that first needs them (the first spectrum; np.median's NaN check)

from odonetd.nav.navigator import SpeedTrack
from odonetd.speed.cleaning import N_CHANNELS
from odonetd.speed.config import WheelLineConfig
from odonetd.speed.window import RingWindow

Array = np.ndarray

# offset/drift candidates scored per sample at most when a segment is searched: the search is spread
# evenly over ceil(candidates / SEARCH_BLOCK) samples (11 with the default grids, 0.22 s), a block
# sized so that a sample carrying one costs no more than one carrying a GNSS update
# (docs/performance.md). Fewer, larger blocks deliver the measurement sooner (its delay feeds back
# into the next segments through the filter's speed) but make the slowest samples of an outage.
SEARCH_BLOCK = 256


@dataclass(frozen=True)
class WheelLineSpeed:
    t_s: float
    speed_mps: float  # forward speed measured by the line
    sigma_mps: float
    offset_mps: float  # track - speed, now
    contrast: float  # mean whitened log power at the best offset above the candidates' median
    k_hz_per_mps: float


@dataclass
class WheelLineCounters:
    columns: int = 0  # spectrogram columns computed
    k_columns: int = 0  # of them used to learn k and the channel weights (GNSS-aided, moving)
    measurements: int = 0
    refused_contrast: int = 0  # segments where the line did not stand out
    refused_edge: int = 0  # best offset at the edge of the search range
    refused_ambiguous: int = 0  # a second peak almost as strong at another offset
    refused_unconfirmed: int = 0  # the segment before did not pass, or put the track's offset elsewhere
    restarts: int = 0  # sample gaps or navigator resets

    @property
    def refused(self) -> int:
        """Segments measured but not given to the navigator, for any of the reasons above."""
        return self.refused_contrast + self.refused_edge + self.refused_ambiguous + self.refused_unconfirmed


def whitened_log_power(x: Array, whiten_bins: int) -> Array:
    """(bins, channels) log power of ``x`` (samples, channels) minus its running median over frequency."""
    n = x.shape[0]
    hann = _HANN.get(n)
    if hann is None:
        hann = _HANN[n] = np.hanning(n)[:, None]
    seg = (x - x.mean(axis=0)) * hann
    p = np.abs(np.fft.rfft(seg, axis=0)) ** 2
    logp = np.log(p + 1e-30)
    half = whiten_bins // 2
    padded = np.concatenate((np.repeat(logp[:1], half, axis=0), logp, np.repeat(logp[-1:], half, axis=0)))  # edge values
    b, c = padded.strides
    windows = np.lib.stride_tricks.as_strided(padded, (logp.shape[0], logp.shape[1], whiten_bins), (b, c, b),
                                              writeable=False)  # (bins, ch, w): whiten_bins bins from each
    # the median of the (odd) whiten_bins values: the middle one
    return logp - np.partition(windows, half, axis=2)[..., half]


_HANN: dict[int, Array] = {}  # Hann windows by length


def line_score(
    L: Array, f1_hz: Array, harmonics: tuple[int, ...], bin_hz: float, f_lo: float, f_hi: float, per_row: bool = False
) -> Array:
    """Mean whitened log power at the harmonics of a fundamental, per candidate.

    ``L`` (columns, bins): each column's whitened log power (the channels weighted: they are scored
    at the same frequencies, so their combination is looked up once); ``f1_hz`` (columns,
    candidates): the fundamental each candidate puts at each column. Terms outside [f_lo, f_hi] are
    left out; a candidate without any is -inf. Linear interpolation between bins. ``per_row``: a
    score per row of ``L`` (rows, candidates) instead of over all of them (candidates,), with
    ``f1_hz`` (candidates,) the same for every row: the rows are then channels of one column (the k
    evidence per channel), and the bins and weights are worked out once for all of them.
    """
    n_bins = L.shape[1]
    if per_row:
        L_rows = np.ascontiguousarray(L)
        score = np.zeros((L.shape[0], f1_hz.shape[0]))
        terms = np.zeros(f1_hz.shape[0])
    else:
        L_flat = np.ascontiguousarray(L).ravel()
        row0 = (np.arange(L.shape[0]) * n_bins)[:, None]  # flat index of each row's bin 0
        score = np.zeros(f1_hz.shape[1:])
        terms = np.zeros(f1_hz.shape[1:])
    for h in harmonics:
        f = f1_hz if h == 1 else h * f1_hz
        off = (f < f_lo) | (f > f_hi)
        x = f / bin_hz
        np.clip(x, 0.0, n_bins - 1.001, out=x)
        i0 = x.astype(np.intp)
        w = x - i0
        # (1 - w) L[i0] + w L[i0 + 1], in place (the terms outside [f_lo, f_hi] zero)
        if per_row:
            val = np.take(L_rows, i0, axis=1)
            val *= 1.0 - w
            upper = np.take(L_rows, i0 + 1, axis=1)
            upper *= w
            val += upper
            val[:, off] = 0.0
            score += val
        else:
            i0 += row0
            val = np.take(L_flat, i0)
            val *= 1.0 - w
            i0 += 1
            upper = np.take(L_flat, i0)
            upper *= w
            val += upper
            val[off] = 0.0
            score += val.sum(axis=0)
        ok = ~off
        terms += ok if per_row else ok.sum(axis=0)
    return np.where(terms > 0, score / np.maximum(terms, 1.0), -np.inf)


def channel_weights(k_score_ch: Array, j: int) -> Array:
    """Weights (sum 1) of the channels from their k evidence ``k_score_ch`` (channels, candidates)
    at the chosen candidate ``j``: each channel's score there above its own median (zero where not
    above), the matched filter's weight of a channel whose noise is that of the others (whitened);
    equal weights where no channel shows the line."""
    c = np.maximum(k_score_ch[:, j] - np.median(k_score_ch, axis=1), 0.0)
    total = float(c.sum())
    return c / total if total > 0.0 else np.full(k_score_ch.shape[0], 1.0 / k_score_ch.shape[0])


def contrast(mean: Array) -> tuple[int, float]:
    """(index of the best candidate, its score above the median of the scored candidates)."""
    j = int(np.argmax(mean))
    finite = mean[np.isfinite(mean)]
    return j, float(mean[j] - np.median(finite)) if finite.size else 0.0


class WheelLine:
    """Spectrogram of the IMU, k learned with GNSS, speed measurements without (module docstring)."""

    def __init__(
        self, cfg: WheelLineConfig, sample_rate_hz: float, k_hz_per_mps: float = 0.0, channel_weights: Sequence[float] = ()
    ) -> None:
        """``k_hz_per_mps`` and ``channel_weights``: k and the weights of gx gy gz ax ay az learned
        before (the persisted state); 0 and () if none."""
        self.cfg = cfg
        self.rate_hz = float(sample_rate_hz)
        n = cfg.window_samples
        self._bin_hz = self.rate_hz / n
        self._f_lo = cfg.min_freq_hz
        self._f_hi = min(cfg.max_freq_hz, 0.5 * self.rate_hz - 2.0 * self._bin_hz)
        self._seg_cols = max(2, int(round(cfg.segment_s * self.rate_hz / cfg.hop_samples)))
        self._every_cols = max(1, int(round(cfg.update_every_s * self.rate_hz / cfg.hop_samples)))
        self._k_grid = np.arange(cfg.k_min_hz_per_mps, cfg.k_max_hz_per_mps + 1e-9, cfg.k_step_hz_per_mps)
        d = np.arange(-cfg.offset_range_mps, cfg.offset_range_mps + 1e-9, cfg.offset_step_mps)
        r = np.arange(-cfg.drift_range_mps2, cfg.drift_range_mps2 + 1e-9, cfg.drift_step_mps2) if cfg.drift_range_mps2 > 0 else np.zeros(1)
        # candidates (offset now, drift rate): track(t) - v(t) = d + r (t - t_now)
        self._d_grid, self._r_grid = (g.ravel() for g in np.meshgrid(d, r))
        self._d_edge = (np.abs(self._d_grid) >= cfg.offset_range_mps - 1e-9)
        self._k_score = np.zeros((N_CHANNELS, self._k_grid.size))  # per channel, summed over the columns
        self._k_cols = 0
        self._w = np.full(N_CHANNELS, 1.0 / N_CHANNELS)  # channel weights (channel_weights)
        self._w_learned = False  # the weights come from evidence (this drive's or a saved one), not the default
        w0 = np.asarray(channel_weights, dtype=float).ravel()
        if w0.size:
            if w0.size != N_CHANNELS or not np.all(np.isfinite(w0)) or np.any(w0 < 0.0) or w0.sum() <= 0.0:
                raise ValueError(f"WheelLine: channel_weights {w0.tolist()} are not {N_CHANNELS} non-negative numbers with a positive sum")
            if cfg.weight_channels:
                self._w, self._w_learned = w0 / w0.sum(), True
        # configured: fixed; else the one learned on earlier drives (persisted) until this drive's own evidence is in
        self._k_fixed = cfg.k_hz_per_mps > 0.0
        self.k_hz_per_mps = float(cfg.k_hz_per_mps) if self._k_fixed else float(k_hz_per_mps)
        self.counters = WheelLineCounters()
        self._imu = RingWindow(n, N_CHANNELS, dtype=np.float64)  # the samples of the spectrum
        self._nav = RingWindow(n, 3, dtype=np.float64)  # per sample: track speed, filter speed, GNSS-aided (1/0)
        self._nav_row = np.zeros(3)
        self.restart()

    def restart(self) -> None:
        """Forget the samples and the segment (a gap, a navigator reset); k is kept."""
        self._imu.reset()
        self._nav.reset()
        self._since_hop = 0
        # (whitened log power per channel (bins, channels), and at the column's centre: time, track speed, the
        # filter's speed)
        self._cols: deque[tuple[Array, float, float, float]] = deque(maxlen=self._seg_cols)
        self._since_update = 0
        self._last_t = -math.inf
        self._epoch: int | None = None
        self._candidate: tuple[float, float] | None = None  # (time, offset) of the last segment that passed
        self._job = None  # the work of the last column still to do (a generator, one step per sample)

    @property
    def k_known(self) -> bool:
        return self.k_hz_per_mps > 0.0

    @property
    def channel_weights(self) -> Array:
        """The weights of gx gy gz ax ay az in the measurements (equal until learned)."""
        return self._w.copy()

    @property
    def weights_learned(self) -> bool:
        """The weights come from the line's evidence (this drive's, or restored), not the equal default."""
        return self._w_learned

    def push(
        self, t_s: float, omega_b: Array, f_b: Array, track: SpeedTrack, busy: bool = False
    ) -> WheelLineSpeed | None:
        """One IMU sample (any fixed axes) and the navigator's speed track; a measurement when one is due.

        ``busy``: this sample already carries heavy work (a GNSS update): the pending column's step
        waits for the next sample, so that the two do not add up on one (a column's steps take a
        few of its ``hop_samples``; one still pending at the next column is finished then)."""
        cfg = self.cfg
        dt = t_s - self._last_t
        if track.epoch != self._epoch or dt <= 0.0 or dt > 1.5 / self.rate_hz:
            if self._epoch is not None:
                self.counters.restarts += 1
            self.restart()
            self._epoch = track.epoch
        self._last_t = t_s
        self._imu.push_parts(omega_b, f_b)
        row = self._nav_row
        row[0], row[1], row[2] = track.track_mps, track.fused_mps, float(track.gnss_aided)
        self._nav.push(row)
        self._since_hop += 1
        if self._imu.full and self._since_hop >= cfg.hop_samples:
            self._since_hop = 0
            if self._job is not None:  # not finished in time (a hop shorter than the search): finish it now
                while self._job is not None:
                    self._step_job(t_s, track)
            self._job = self._column(t_s, self._imu.view()[0].copy(), self._nav.view()[0].copy(), track)
        return self._step_job(t_s, track) if self._job is not None and not busy else None

    def _step_job(self, t_s: float, track: SpeedTrack) -> WheelLineSpeed | None:
        """One step of the pending column's work; its measurement, carried to ``t_s``, when it ends with one."""
        try:
            next(self._job)
            return None
        except StopIteration as done:
            self._job = None
            m = done.value
        if m is None:
            return None
        t_col, d, r, contrast_, k = m
        d_now = d + r * (t_s - t_col)  # the track's offset, carried from the column to now
        return WheelLineSpeed(t_s, track.track_mps - d_now, self.cfg.sigma_mps, d_now, contrast_, k)

    def _column(self, t_s: float, imu: Array, nav: Array, track: SpeedTrack):
        """The work of one spectrogram column, a generator yielding between the steps (module
        docstring); returns (column time, offset, drift, contrast, k) of a measurement, or None."""
        cfg = self.cfg
        n = cfg.window_samples
        W = whitened_log_power(imu, cfg.whiten_bins)  # (bins, channels)
        track_c, fused_c, aided_c = nav[n // 2]  # at the spectrum's centre (nav oldest first)
        self.counters.columns += 1
        self._cols.append((W, t_s - (n - 1 - n // 2) / self.rate_hz, float(track_c), float(fused_c)))
        if aided_c and nav[-1, 2] and fused_c >= cfg.min_speed_mps:
            yield
            self._learn_k(W, float(fused_c))
        self._since_update += 1
        if track.gnss_aided and not cfg.use_with_gnss:
            return None
        if not self.k_known or self._since_update < self._every_cols or len(self._cols) < self._seg_cols:
            return None
        if track.fused_mps < cfg.min_speed_mps:
            return None
        self._since_update = 0
        yield
        return (yield from self._measure(t_s, track))

    def _learn_k(self, W: Array, speed_mps: float) -> None:
        """Add one column's evidence for each candidate k and channel (the filter's speed taken as true);
        k (unless configured) and the channel weights once ``k_learn_s`` of it are in."""
        cfg = self.cfg
        f1 = self._k_grid * speed_mps  # the same frequencies on every channel
        score = line_score(W.T, f1, cfg.harmonics, self._bin_hz, self._f_lo, self._f_hi, per_row=True)  # (channels, k)
        self._k_score += np.where(np.isfinite(score), score, 0.0)
        self._k_cols += 1
        self.counters.k_columns += 1
        if self._k_cols * cfg.hop_samples / self.rate_hz < cfg.k_learn_s:
            return
        if not self._k_fixed:
            j, c = contrast(self._k_score.mean(axis=0) / self._k_cols)
            if c >= cfg.min_contrast and 0 < j < self._k_grid.size - 1:
                self.k_hz_per_mps = float(self._k_grid[j])
        if cfg.weight_channels and self.k_known:
            j = int(np.argmin(np.abs(self._k_grid - self.k_hz_per_mps)))
            self._w, self._w_learned = channel_weights(self._k_score, j), True

    def _measure(self, t_s: float, track: SpeedTrack):
        """The segment's search (a generator: one block of candidates per step); returns
        (t_s, offset, drift, contrast, k) of a measurement, or None."""
        cfg = self.cfg
        L = np.stack([c[0] for c in self._cols]) @ self._w  # (columns, bins): the channels weighted
        tc = np.array([c[1] for c in self._cols]) - t_s
        tr = np.array([c[2] for c in self._cols])
        moving = np.array([c[3] for c in self._cols]) >= cfg.min_speed_mps
        if moving.sum() < cfg.min_moving_fraction * len(tr):
            return None
        d_prior = track.track_mps - track.fused_mps  # the filter's own belief, the centre of the search
        L_m, tr_m, tc_m = L[moving], tr[moving, None] - d_prior, tc[moving, None]
        k = self.k_hz_per_mps
        n_cand = self._d_grid.size
        size = math.ceil(n_cand / math.ceil(n_cand / SEARCH_BLOCK))  # blocks of (nearly) equal size
        score = np.empty(n_cand)
        for lo in range(0, n_cand, size):
            if lo:
                yield
            b = slice(lo, lo + size)
            v = tr_m - self._d_grid[None, b] - self._r_grid[None, b] * tc_m
            score[b] = line_score(L_m, k * v, cfg.harmonics, self._bin_hz, self._f_lo, self._f_hi)
        j, c = contrast(score)
        if c < cfg.min_contrast:
            self.counters.refused_contrast += 1
            return None
        # another line (an engine order, the other axle), or a drift of the track that is not resolved, puts
        # the speed now elsewhere almost as well: ambiguous
        others = np.abs(self._d_grid - self._d_grid[j]) > cfg.ambiguity_mps
        if others.any() and score[j] - float(score[others].max()) < cfg.min_margin:
            self.counters.refused_ambiguous += 1
            return None
        if self._d_edge[j]:
            self.counters.refused_edge += 1
            return None
        d = d_prior + float(self._d_grid[j])
        # confirmed by the segment before: the offset of a drifting track moves little in update_every_s, a
        # line mistaken for another (or a drift not resolved) moves it more
        prev, self._candidate = self._candidate, (t_s, d)
        if cfg.confirm_mps > 0.0 and (
            prev is None or t_s - prev[0] > 1.5 * cfg.update_every_s or abs(d - prev[1]) > cfg.confirm_mps
        ):
            self.counters.refused_unconfirmed += 1
            return None
        self.counters.measurements += 1
        return t_s, d, float(self._r_grid[j]), c, k
