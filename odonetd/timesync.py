"""Firmware clock -> GPS time, from the PPS edges latched by the IMU board and the receiver's time.

Inputs:

- every IMU sample: its firmware time ``t_fw_us`` and its receive time ``t_rx`` (host
  CLOCK_MONOTONIC);
- ``PPS_SYNC``: the firmware time at which the receiver's PPS edge was latched, and its receive
  time;
- the receiver's time: for each NAV-PVT, GPS seconds ``week * 604800 + iTOW / 1000`` of the epoch
  and its receive time (only when the receiver flags the time valid and fully resolved).

Which GPS second a PPS edge marks: the edge is on a whole GPS second S. A NAV-PVT of epoch E
received at ``t_rx_pvt`` gives the GPS time of the PPS's arrival ``t_rx_pps`` as
``E + (t_rx_pps - t_rx_pvt)``, late by (PVT latency - PPS message latency); rounding it to the
nearest second gives S as long as that difference stays under 0.5 s (u-blox NAV-PVT latency is
tens of ms). Each PPS is paired with the NAV-PVT nearest in receive time (within
``max_pair_gap_s``).

Mapping (state ``synced``): a least-squares line ``gps = g0 + (1 + drift) * (fw - fw0)`` over
the last ``fit_window`` (fw, S) pairs (Groves 2013, 9.2.4: clock offset and drift). A pair
further than ``max_residual_us`` from the line is an outlier; ``jump_confirm`` consecutive
outliers that agree with each other are a clock jump (a firmware reset, a GNSS time jump): the
fit restarts from them, ``epoch`` increments and the jump is counted. When PPS stops the last
line is kept (``holdover``) for ``holdover_s``, then the mapping degrades.

Fallback before sync (documented, flagged degraded): ``coarse`` maps firmware time to GPS
through the receive clock: ``t_fw + min(t_rx - t_fw)`` (the lower envelope of the serial latency
over the last samples) ``+ max(E - t_rx_pvt)`` over recent NAV-PVT (the smallest PVT latency
seen), so accurate to the NAV-PVT latency (tens of ms). Before any receiver time, ``unsynced``
maps to the receive clock itself (seconds of CLOCK_MONOTONIC, not GPS time).

The receiver's time label is judged against the PPS-disciplined firmware clock (states
``synced`` and ``holdover``): the firmware time of a NAV-PVT's arrival is ``t_rx - min(t_rx -
t_fw)`` (the latency envelope above), the fit maps it to GPS time ``G``, and the epoch ``E`` the
receiver claims must be ``G`` less the PVT latency, so within ``LABEL_TOL_S`` (the same 0.5 s the
pairing of a PPS with its second relies on). A label further off (a receiver stamping its epochs
whole seconds wrong while its PPS edges and the firmware clock stay where they were) is refused
and counted (``gnss_label_rejected``): it pairs with no PPS and :meth:`TimeSync.on_gnss_time`
returns False, so the fix carrying it is not used either. Only labels that stay at one new offset
(agreeing with each other within ``LABEL_TOL_S``, no consistent label between them) for
``label_confirm_s`` make the mapping follow the receiver: the fit moves by that offset rounded to
whole seconds (PPS edges are whole seconds), ``gnss_label_jumps`` is counted and a ``gnss_jump``
event starts a new epoch. A firmware clock that jumps is not judged here: it is a reset (below) or
a PPS jump (above), as before.

Any re-basing of the mapping by more than ``max_step_s`` (entering a state, a jump) increments
``epoch``: the processing core then restarts the time-dependent parts (the navigation filter)
from their persisted state.

Firmware reset or host stall: the firmware's own frame sequence number and timestamps decide,
the receive clock only where they cannot:

- a host stall (the daemon not scheduled, a blocked loop, SIGSTOP) delivers the frames queued in
  the serial driver in a burst: the receive clock jumps, the firmware time and the sequence
  continue where they were (the firmware time advances less than the receive time). That is not
  a reset: counted (``host_stalls``), the mapping and the filter go on. While a PPS_SYNC arrives
  more than ``late_rx_s`` after its firmware time implies (a stall's burst), its receive time says
  nothing about which GPS second it marks: it is paired through the fit (synced, holdover) or
  dropped (``pps_late``); a NAV-PVT received late relative to the previous one is counted
  (``pvt_late``), not taken for a receiver time jump;
- a firmware reset restarts both: a timestamp that goes backwards with a sequence number that
  went back as well (``(seq - last) mod 2^32 >= 2^31``) is one at once;
- any other discontinuity (a timestamp backwards while the sequence continues, a timestamp ahead
  of the receive clock by more than ``fw_jump_s``) is one wrong sample until ``reset_confirm``
  consecutive samples agree with each other on the new timeline: until then each is skipped
  (:meth:`TimeSync.on_imu` returns no time) and counted (``fw_time_backwards``,
  ``fw_time_leaps``); confirmed, it is a reset (``fw_resets``) from that timeline.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from odonetd.params import param

SYNCED = "synced"
HOLDOVER = "holdover"
COARSE = "coarse"
UNSYNCED = "unsynced"
GOOD_STATES = (SYNCED, HOLDOVER)
LABEL_TOL_S = 0.5  # a receiver time label further than this from the firmware clock's GPS time is wrong


@dataclass(frozen=True)
class TimeSyncConfig:
    fit_window: int = param(16, lo=2, hi=600, unit="PPS", doc="PPS pairs in the offset+drift fit")
    max_residual_us: float = param(
        1000.0, lo=1.0, hi=1e6, unit="us", doc="a PPS pair further than this from the fit is an outlier"
    )
    jump_confirm: int = param(3, lo=1, hi=60, doc="consecutive agreeing outlier PPS pairs that make a clock jump")
    max_drift_ppm: float = param(1000.0, lo=1.0, hi=1e5, unit="ppm", doc="a fit with more drift than this is refused")
    holdover_s: float = param(30.0, lo=0.0, hi=3600.0, unit="s", doc="keep the last fit this long after PPS stops")
    pps_timeout_s: float = param(2.5, lo=1.1, hi=60.0, unit="s", doc="no PPS for this long: holdover")
    max_pair_gap_s: float = param(
        1.5, lo=0.1, hi=10.0, unit="s", doc="pair a PPS with a NAV-PVT received at most this far from it"
    )
    max_step_s: float = param(
        0.002, lo=1e-6, hi=1.0, unit="s", doc="a re-basing of the mapping larger than this starts a new epoch"
    )
    fw_jump_s: float = param(
        0.5, lo=0.01, hi=60.0, unit="s", doc="firmware time disagreeing with the receive clock by this much is a reset"
    )
    latency_window: int = param(250, lo=1, hi=100000, doc="samples in the receive-latency lower envelope (coarse)")
    label_confirm_s: float = param(
        10.0, lo=0.0, hi=3600.0, unit="s",
        doc="receiver time labels disagreeing with the PPS-disciplined firmware clock are refused (with their "
        "fixes) until they keep one offset this long; then the mapping follows them",
    )
    fw_wrap_bits: int = param(64, lo=16, hi=64, doc="width of the firmware microsecond counter (wraps at 2^bits; the v1 link carries u64)")
    reset_confirm: int = param(
        3, lo=1, hi=500,
        doc="consecutive IMU samples agreeing on a new firmware timeline (backwards, or ahead of the receive "
        "clock) that make a firmware reset; fewer are skipped as wrong timestamps",
    )
    late_rx_s: float = param(
        0.2, lo=0.01, hi=10.0, unit="s",
        doc="a PPS_SYNC received this much later than its firmware time implies (a host stall's burst) is "
        "paired through the fit, not by receive time",
    )


@dataclass(frozen=True)
class TimeEvent:
    kind: str  # "state" | "fw_reset" | "gnss_jump" | "pps_jump"
    detail: str
    epoch: int


class TimeSync:
    def __init__(self, cfg: TimeSyncConfig | None = None) -> None:
        self.cfg = cfg or TimeSyncConfig()
        self._wrap = 1 << self.cfg.fw_wrap_bits
        self.reset()

    def reset(self) -> None:
        self.state = UNSYNCED
        self.epoch = 0
        self.events: list[TimeEvent] = []
        self.counters: dict[str, int] = {
            "pps": 0, "pps_paired": 0, "pps_unpaired": 0, "pps_outliers": 0, "pps_jumps": 0,
            "fw_resets": 0, "fw_wraps": 0, "gnss_time_jumps": 0, "fits_refused": 0,
            "gnss_label_rejected": 0, "gnss_label_jumps": 0,
            "host_stalls": 0, "fw_time_backwards": 0, "fw_time_leaps": 0, "pps_late": 0, "pps_paired_by_fit": 0,
            "pvt_late": 0,
        }
        self._last_seq: int | None = None  # sequence number of the last accepted IMU sample
        # a firmware timeline that disagrees with the accepted one: (fw_s, t_rx, samples agreeing)
        self._cand: tuple[float, float, int] | None = None
        self.max_stall_s = 0.0  # the longest host stall seen (receive time minus firmware time)
        self._label_jump: tuple[float, float] | None = None  # (offset s, t_rx of its first label)
        self._fw_last_raw: int | None = None
        self._fw_wraps = 0
        self._lat = deque(maxlen=self.cfg.latency_window)  # t_rx - t_fw_s per IMU sample
        self._lat_min = math.inf  # the minimum of _lat (its lower envelope)
        # (sample number, latency) of the samples that can still be the window's minimum, the latencies
        # increasing: a sliding-window minimum in constant time per sample
        self._lat_candidates: deque[tuple[int, float]] = deque()
        self._lat_n = 0
        self._last_fw_s = -math.inf
        self._last_rx = -math.inf
        self._pvt: deque[tuple[float, float]] = deque(maxlen=8)  # (gps_s, t_rx)
        self._pending_pps: deque[tuple[float, float]] = deque(maxlen=4)  # (fw_s, t_rx)
        self._pairs: deque[tuple[float, float]] = deque(maxlen=self.cfg.fit_window)  # (fw_s, gps_s)
        self._outliers: list[tuple[float, float]] = []
        self._fit: tuple[float, float, float] | None = None  # (fw0, g0, slope)
        self._last_pps_rx = -math.inf
        self._mapping_fn = None
        self._offset_unsynced: float | None = None

    # -- firmware time -----------------------------------------------------------------------
    def _unwrap(self, t_fw_us: int) -> float:
        raw = int(t_fw_us) % self._wrap
        if self._fw_last_raw is not None and raw < self._fw_last_raw and self._fw_last_raw - raw > self._wrap // 2:
            self._fw_wraps += 1
            self.counters["fw_wraps"] += 1
        self._fw_last_raw = raw
        return (raw + self._fw_wraps * self._wrap) * 1e-6

    def _event(self, kind: str, detail: str, new_epoch: bool = True) -> None:
        if new_epoch:
            self.epoch += 1
        self.events.append(TimeEvent(kind, detail, self.epoch))

    def pop_events(self) -> list[TimeEvent]:
        out, self.events = self.events, []
        return out

    def _check_fw(self, fw_s: float, t_rx: float, seq: int | None) -> float | None:
        """Judge one IMU sample's firmware time against the last accepted one (module docstring:
        host stall, reset, wrong sample). Returns fw_s when the sample is to be used, None when it
        is skipped."""
        if self._last_fw_s == -math.inf:
            return self._accept_fw(fw_s, t_rx, seq)
        cfg = self.cfg
        d_fw = fw_s - self._last_fw_s
        d_rx = t_rx - self._last_rx
        tol = cfg.fw_jump_s + max(0.0, d_rx) * 0.01
        seq_back = seq is not None and self._last_seq is not None and ((seq - self._last_seq) & 0xFFFFFFFF) >= 1 << 31
        if d_fw > 0.0 and d_fw - d_rx <= tol:
            # on the accepted timeline: in step with the receive clock, or behind it (delivered late)
            self._cand = None
            if d_rx - d_fw > tol:
                self.counters["host_stalls"] += 1
                self.max_stall_s = max(self.max_stall_s, d_rx - d_fw)
            return self._accept_fw(fw_s, t_rx, seq)
        if d_fw <= 0.0 and seq_back:
            # the sequence restarted with the clock: the board rebooted
            self._firmware_reset(fw_s, d_rx, "firmware clock and frame sequence restarted")
            return self._accept_fw(fw_s, t_rx, seq)
        cand = self._cand
        if cand is not None and 0.0 < fw_s - cand[0] <= max(0.0, t_rx - cand[1]) + tol:
            cand = (fw_s, t_rx, cand[2] + 1)
        else:
            cand = (fw_s, t_rx, 1)
        self._cand = cand
        if cand[2] >= cfg.reset_confirm:
            self._cand = None
            self._firmware_reset(fw_s, d_rx, f"a new firmware timeline confirmed by {cand[2]} samples")
            return self._accept_fw(fw_s, t_rx, seq)
        self.counters["fw_time_backwards" if d_fw <= 0.0 else "fw_time_leaps"] += 1
        return None

    def _accept_fw(self, fw_s: float, t_rx: float, seq: int | None) -> float:
        self._last_fw_s = fw_s
        self._last_rx = t_rx
        if seq is not None:
            self._last_seq = int(seq) & 0xFFFFFFFF
        return fw_s

    def _firmware_reset(self, fw_s: float, d_rx: float, why: str) -> None:
        self.counters["fw_resets"] += 1
        self._lat.clear()
        self._lat_candidates.clear()
        self._lat_min = math.inf
        self._pairs.clear()
        self._outliers.clear()
        self._fit = None
        self._pending_pps.clear()
        self._offset_unsynced = None
        old = self.state
        self.state = COARSE if self._pvt else UNSYNCED
        self._event("fw_reset", f"firmware clock {self._last_fw_s:.6f} s -> {fw_s:.6f} s "
                    f"in {d_rx:.3f} s of receive time: {why} ({old} -> {self.state})")

    def _note_latency(self, fw_s: float, t_rx: float) -> None:
        """Add a sample's receive latency; ``_lat_min`` is the minimum over the last ``latency_window``."""
        lat = t_rx - fw_s
        self._lat.append(lat)
        self._lat_n += 1
        cand = self._lat_candidates
        while cand and cand[-1][1] >= lat:  # never the minimum again while this one is in the window
            cand.pop()
        cand.append((self._lat_n, lat))
        if cand[0][0] <= self._lat_n - self._lat.maxlen:  # left the window
            cand.popleft()
        self._lat_min = cand[0][1]

    # -- the receiver ---------------------------------------------------------------------------
    def on_gnss_time(self, gps_s: float, t_rx: float) -> bool:
        """A NAV-PVT epoch with valid, fully resolved time. False when its label is refused
        (inconsistent with the PPS-disciplined firmware clock): the fix carrying it is not to be used."""
        if not self._label_ok(gps_s, t_rx):
            return False
        if self._pvt:
            g_last, rx_last = self._pvt[-1]
            d_g, d_rx = gps_s - g_last, t_rx - rx_last
            tol = 0.5 + 0.01 * abs(d_rx)
            if 0.0 < d_g < d_rx - tol:
                # the receiver's time went on, the host received it late (a stall): not a jump;
                # the coarse mapping takes the earliest-received epochs (max of gps - rx) anyway
                self.counters["pvt_late"] += 1
            elif abs(d_g - d_rx) > tol:
                self.counters["gnss_time_jumps"] += 1
                self._pvt.clear()
                if self.state == COARSE:
                    self._event("gnss_jump", f"receiver time {g_last:.3f} -> {gps_s:.3f} in {t_rx - rx_last:.3f} s")
        self._pvt.append((gps_s, t_rx))
        while self._pending_pps:
            fw_s, rx = self._pending_pps.popleft()
            self._pair(fw_s, rx)
        if self.state == UNSYNCED and self._lat:
            self.state = COARSE
            self._event("state", "coarse: receiver time through the receive clock (degraded)")
        return True

    def _label_ok(self, gps_s: float, t_rx: float) -> bool:
        """Judge a receiver time label against the firmware clock's mapping (module docstring);
        follow a new offset once it has persisted for ``label_confirm_s``."""
        if self.state not in GOOD_STATES or self._fit is None or not self._lat:
            self._label_jump = None
            return True
        off = gps_s - self._eval_fit(t_rx - self._lat_min)  # minus the PVT latency when right
        if abs(off) <= LABEL_TOL_S:
            self._label_jump = None
            return True
        cand = self._label_jump
        if cand is None or abs(off - cand[0]) > LABEL_TOL_S:
            self._label_jump = cand = (off, t_rx)
        if t_rx - cand[1] < self.cfg.label_confirm_s:
            self.counters["gnss_label_rejected"] += 1
            return False
        # the new offset persisted: the receiver's time, not a glitch; the mapping follows it
        step = float(round(off))
        self._label_jump = None
        self.counters["gnss_label_jumps"] += 1
        shifted = [(f, g + step) for f, g in self._pairs]
        self._pairs.clear()
        self._pairs.extend(shifted)
        self._outliers = []
        fw0, g0, slope = self._fit
        self._fit = (fw0, g0 + step, slope)
        self._pending_pps.clear()
        self._event("gnss_jump", f"receiver time {step:+.0f} s off the firmware clock for "
                    f"{t_rx - cand[1]:.1f} s: the mapping follows it")
        return True

    def _rx_to_gps(self) -> float:
        return max(g - rx for g, rx in self._pvt)

    def on_pps(self, t_fw_us: int, t_rx: float) -> None:
        """A PPS_SYNC message: the firmware time of the PPS edge."""
        self.counters["pps"] += 1
        fw_s = self._unwrap_peek(t_fw_us)
        self._last_pps_rx = t_rx
        if self._lat and t_rx - fw_s - self._lat_min > self.cfg.late_rx_s:
            # delivered late (a host stall's burst): its receive time does not tell its second
            if self.state in GOOD_STATES and self._fit is not None:
                est = self._eval_fit(fw_s)
                second = float(round(est))
                if abs(est - second) <= 0.45:
                    self.counters["pps_paired"] += 1
                    self.counters["pps_paired_by_fit"] += 1
                    self._add_pair(fw_s, second)
                    return
            self.counters["pps_late"] += 1
            return
        if self._pvt and abs(self._pvt[-1][1] - t_rx) <= self.cfg.max_pair_gap_s:
            self._pair(fw_s, t_rx)
        else:
            self._pending_pps.append((fw_s, t_rx))

    def _unwrap_peek(self, t_fw_us: int) -> float:
        # PPS times share the IMU counter; unwrap against the last IMU sample without moving it.
        raw = int(t_fw_us) % self._wrap
        base = self._fw_wraps
        if self._fw_last_raw is not None:
            if raw < self._fw_last_raw and self._fw_last_raw - raw > self._wrap // 2:
                base += 1
            elif raw > self._fw_last_raw and raw - self._fw_last_raw > self._wrap // 2:
                base -= 1
        return (raw + base * self._wrap) * 1e-6

    def _pair(self, fw_s: float, t_rx: float) -> None:
        # The PVT nearest in receive time.
        g, rx = min(self._pvt, key=lambda p: abs(p[1] - t_rx))
        if abs(rx - t_rx) > self.cfg.max_pair_gap_s:
            self.counters["pps_unpaired"] += 1
            return
        est = g + (t_rx - rx)
        second = float(round(est))
        if abs(est - second) > 0.45:
            self.counters["pps_unpaired"] += 1
            return
        self.counters["pps_paired"] += 1
        self._add_pair(fw_s, second)

    def _add_pair(self, fw_s: float, gps_s: float) -> None:
        cfg = self.cfg
        if self._fit is not None and len(self._pairs) >= 2:
            resid = gps_s - self._eval_fit(fw_s)
            if abs(resid) * 1e6 > cfg.max_residual_us:
                self.counters["pps_outliers"] += 1
                agree = not self._outliers or abs(self._outlier_resid(fw_s, gps_s)) * 1e6 <= cfg.max_residual_us
                self._outliers = (self._outliers if agree else []) + [(fw_s, gps_s)]
                if len(self._outliers) >= cfg.jump_confirm:
                    self.counters["pps_jumps"] += 1
                    self._pairs.clear()
                    self._pairs.extend(self._outliers)
                    self._outliers = []
                    self._refit()
                    self.state = SYNCED
                    self._event("pps_jump", f"clock jump of {resid:+.6f} s confirmed by {cfg.jump_confirm} PPS")
                return
        self._outliers = []
        self._pairs.append((fw_s, gps_s))
        self._refit()

    def _outlier_resid(self, fw_s: float, gps_s: float) -> float:
        f0, g0 = self._outliers[-1]
        return (gps_s - g0) - (fw_s - f0)

    def _refit(self) -> None:
        pairs = np.array(self._pairs)
        fw0 = pairs[-1, 0]
        x = pairs[:, 0] - fw0
        y = pairs[:, 1] - pairs[-1, 1]
        if len(pairs) >= 2 and np.ptp(x) > 0.5:
            xm, ym = x.mean(), y.mean()
            slope = float(np.sum((x - xm) * (y - ym)) / np.sum((x - xm) ** 2))
            g0 = float(ym - slope * xm) + pairs[-1, 1]
        else:
            slope, g0 = 1.0, float(pairs[-1, 1])
        if abs(slope - 1.0) > self.cfg.max_drift_ppm * 1e-6:
            self.counters["fits_refused"] += 1
            self._pairs.clear()
            self._pairs.append((pairs[-1, 0], pairs[-1, 1]))
            slope, g0 = 1.0, float(pairs[-1, 1])
        old = self._fit
        self._fit = (float(fw0), g0, slope)
        if self.state not in GOOD_STATES:
            prev = self.state
            step = self._step_from(prev, float(fw0))
            self.state = SYNCED
            self._event("state", f"synced to PPS ({prev} -> synced, mapping moved {step:+.4f} s)",
                        new_epoch=not (math.isfinite(step) and abs(step) <= self.cfg.max_step_s))
        elif self.state == HOLDOVER:
            self.state = SYNCED
            self._event("state", "PPS back: holdover -> synced", new_epoch=False)
        del old

    def _step_from(self, prev: str, fw_s: float) -> float:
        if prev == COARSE and self._lat and self._pvt:
            return self._eval_fit(fw_s) - (fw_s + self._lat_min + self._rx_to_gps())
        return math.inf

    def _eval_fit(self, fw_s: float) -> float:
        fw0, g0, slope = self._fit  # type: ignore[misc]
        return g0 + slope * (fw_s - fw0)

    # -- mapping ---------------------------------------------------------------------------
    def on_imu(self, t_fw_us: int, t_rx: float, seq: int | None = None) -> tuple[float | None, str]:
        """Map one IMU sample's firmware time; returns (navigation time s, time state). The time is
        None for a sample whose firmware time is skipped as wrong (module docstring); ``seq`` is
        the frame's sequence number (None: judged by its timestamps alone)."""
        wrap_state = (self._fw_last_raw, self._fw_wraps, self.counters["fw_wraps"])
        fw_s = self._check_fw(self._unwrap(t_fw_us), t_rx, seq)
        if fw_s is None:  # a skipped sample must not move the wrap count either
            self._fw_last_raw, self._fw_wraps, self.counters["fw_wraps"] = wrap_state
            return None, self.state
        self._note_latency(fw_s, t_rx)
        if self.state in GOOD_STATES:
            silent = t_rx - self._last_pps_rx
            if self.state == SYNCED and silent > self.cfg.pps_timeout_s:
                self.state = HOLDOVER
                self._event("state", f"no PPS for {silent:.1f} s: holdover on the last fit", new_epoch=False)
            if self.state == HOLDOVER and silent > self.cfg.pps_timeout_s + self.cfg.holdover_s:
                self.state = COARSE
                self._fit = None
                self._pairs.clear()
                self._event("state", "holdover expired: coarse (degraded)",
                            new_epoch=True)
        if self.state in GOOD_STATES:
            return self._eval_fit(fw_s), self.state
        if self.state == COARSE and self._pvt:
            return fw_s + self._lat_min + self._rx_to_gps(), self.state
        if self.state == COARSE:  # lost the receiver's time after a jump
            self.state = UNSYNCED
            self._event("state", "receiver time lost: unsynced")
        if self._offset_unsynced is None:
            self._offset_unsynced = self._lat_min
        return fw_s + self._offset_unsynced, UNSYNCED

    def rx_latency_s(self, t_rx: float) -> float | None:
        """Receive latency of the last IMU sample above the lower envelope of all recent ones
        (the part of the serial path's latency that varies; the fixed part is not observable)."""
        if not self._lat:
            return None
        return self._lat[-1] - self._lat_min

    def gps_now(self, t_rx: float) -> float | None:
        """Best GPS time for a receive-clock instant (for frames stamped without firmware time)."""
        if self._pvt:
            return t_rx + self._rx_to_gps()
        return None

    @property
    def drift_ppm(self) -> float:
        return (self._fit[2] - 1.0) * 1e6 if self._fit else float("nan")
