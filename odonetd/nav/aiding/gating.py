"""Gating: which components of a measurement the filter takes, and how it gets out of a lock-out.

Every update goes through :meth:`Gating._update`: a component whose normalised innovation squared
is above the gate (``gating.nis_threshold``; ``gating.gnss_nis_threshold`` for GNSS, 5 sigma as
PX4 EKF2's GPS gate) is refused. A run of ``gating.soft_after`` rejections of one component says
the filter, not the sensor, is off: the component is then soft-used, or (``gating.inflate_kinds``)
the variance of what it measures is grown until it fits the gate: the velocity for a speed, the
position axis for a GNSS fix (consistent fixes the position has left; a fix further off than
``gating.gnss_escape_max_m`` is a receiver that jumped, left to the reset of
:mod:`odonetd.nav.aiding.gnss`). The consistency monitor
(:mod:`odonetd.nav.integrity`) watches the NIS of GNSS and NHC; an alarm inflates the velocity,
attitude and gyro bias variances (Groves 2013, 17.3.3).
"""

from __future__ import annotations

import math

import numpy as np

from odonetd.nav import ekf
from odonetd.nav.config import NavConfig
from odonetd.nav.integrity import IntegrityMonitor

Array = np.ndarray
DEG = math.pi / 180.0


class Gating:
    """The gated update of :class:`odonetd.nav.navigator.Navigator`, its rejection streaks and the
    integrity recovery (a mixin)."""

    def _init_gating(self, cfg: NavConfig) -> None:
        g = cfg.gating
        self._gate = g.nis_threshold
        self._gate_gnss = g.gnss_nis_threshold
        self._soft_after = g.soft_after
        self._inflate_kinds = frozenset(g.inflate_kinds)
        self._inflate_at_once = frozenset(g.inflate_at_once_kinds)
        self._streaks: dict[str, Array] = {}  # consecutive rejections per update kind and component
        self._gnss_escape_max = g.gnss_escape_max_m
        self._last_dx: Array | None = None
        self._last_nis: Array | None = None
        self._last_inflated: Array | None = None  # components the last update took only after growing P
        self._integrity = IntegrityMonitor(cfg.integrity) if cfg.integrity.enabled else None
        self._integrity_failed = False

    def _update(
        self,
        kind: str,
        y: Array,
        H: Array,
        r: Array,
        no_soft: Array | None = None,
        held: Array | None = None,
        r_gate: Array | None = None,
    ) -> Array:
        """Gated update and feedback; returns the accepted-component mask (soft-used ones False).

        ``no_soft`` marks components that must not be soft-used even after a run of rejections;
        ``held`` replaces the situation's held-state mask (:meth:`_held`) for this update;
        ``r_gate`` the variances the gate judges the innovation with, where they differ from the
        update's ``r`` (a measurement that stands for several, :meth:`Navigator.add_speed`).
        """
        if held is None:
            held, _ = self._held()
        streak = self._streaks.get(kind)
        if streak is None or len(streak) != len(y):
            streak = self._streaks[kind] = np.zeros(len(y), dtype=int)
        # components rejected soft_after times in a row may be soft-used (None: none of them)
        soft = streak >= self._soft_after if self._soft_after > 0 and max(streak.tolist()) >= self._soft_after else None
        inflate = kind in self._inflate_kinds
        if kind in self._inflate_at_once:  # validated before it came: a rejection says the filter is off
            soft, inflate = np.ones(len(y), dtype=bool), True
        if soft is not None and no_soft is not None:
            soft = soft & ~no_soft
        gate = self._gate_gnss if kind in ("gnss", "gnss_velocity") else self._gate
        self._last_inflated = None
        if soft is not None and soft.any() and inflate:
            # a fix further off than a drifting filter gets in the reset time is a receiver that
            # jumped: soft use only, and the reset to GNSS decides (gnss.py)
            rows = soft if kind != "gnss" else soft & (np.abs(y) <= self._gnss_escape_max)
            if rows.any():
                self._last_inflated = self._inflate_for(kind, y, H, r if r_gate is None else r_gate, rows, gate)
                soft = soft & ~rows  # the inflated components now fit the gate with their own variance
                soft = soft if soft.any() else None
        dx, nis, acc = self._ekf.update(y, H, r, gate, held, soft, r_gate)
        n_acc = int(np.count_nonzero(acc))
        self._last_dx = dx
        self._last_nis = nis
        if soft is not None:
            inflated = soft & ~acc
            streak[acc | inflated] = 0
            streak[~acc & ~inflated] += 1
            n_soft = int(inflated.sum())
        else:
            streak += 1
            streak[acc] = 0
            n_soft = 0
        self._health.record(kind, self._state.t_s, float(nis.max()), gate, len(y), n_acc, n_soft)
        if dx is not None:
            self._feedback(dx)
        return acc

    def _raise_integrity_alarm(self, t: float) -> None:
        """Flag the consistency alarm from outside the monitor's own test (a reset to GNSS, a fix
        taken only through the lock-out escape): the frames are degraded until fixes pass the gate
        by themselves; an alarm that was not standing counts as a new episode."""
        if self._integrity is not None and self._integrity.flag(t):
            self._health.count("integrity_alarms")

    def _integrity_check(self, t: float) -> None:
        """Evaluate the consistency monitor; count its episodes and apply its recovery step."""
        ev = self._integrity.evaluate(t)
        if ev.onset:
            self._health.count("integrity_alarms")
        failed = ev.level == "failed"
        if failed and not self._integrity_failed:
            self._health.count("integrity_failures")
        self._integrity_failed = failed
        if ev.inflate:
            self._integrity_inflate()

    def _integrity_inflate(self) -> None:
        """Recovery of an inconsistent filter (Groves 2013, 17.3.3: covariance reset): raise the
        velocity, attitude and gyro bias stds to at least ``integrity.inflate_*`` (correlations
        kept), so that GNSS and NHC pass the gate again and re-estimate them."""
        c = self.cfg.integrity
        target = np.zeros(ekf.N)
        target[ekf.VEL] = c.inflate_velocity_sd_mps**2
        target[ekf.LEVEL] = (c.inflate_level_sd_deg * DEG) ** 2
        target[ekf.HEADING] = (c.inflate_heading_sd_deg * DEG) ** 2
        target[ekf.BG] = (c.inflate_gyro_bias_sd_deg_per_s * DEG) ** 2
        self._ekf.add_noise(np.maximum(target - np.diag(self._ekf.P), 0.0))
        self._health.count("integrity_inflations")

    def _inflate_for(self, kind: str, y: Array, H: Array, r: Array, rows: Array, gate: float) -> Array:
        """Lock-out escape: for each of ``rows`` over the gate, grow the variances of the states the
        row measures directly until its NIS is just below the gate: the velocity for a speed, the
        fix's own position axis for a GNSS fix (the other states keep theirs). Returns the rows grown."""
        P = self._ekf.P
        grown = np.zeros(len(y), dtype=bool)
        for i in np.flatnonzero(rows):
            need = y[i] * y[i] / (0.99 * gate) - float(H[i] @ P @ H[i]) - r[i]
            var = np.zeros(ekf.N)
            if kind == "gnss":
                hp = H[i, ekf.POS]
                var[ekf.POS] = need * hp * hp / max(float(hp @ hp), 1e-12) ** 2
            else:
                hv = H[i, ekf.VEL]
                w = float(hv @ hv)
                var[ekf.VEL] = need / w if w > 0.0 else 0.0
            if need > 0.0 and var.any():
                self._ekf.add_noise(var)
                self._health.count("gate_inflations")
                grown[i] = True
        return grown
