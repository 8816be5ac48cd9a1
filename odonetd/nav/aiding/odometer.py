"""Odometer aiding: the learned pseudo-odometer and a real wheel odometer (or the wheel line).

The pseudo-odometer is ``speed = (1 + s) v + o`` with scale and offset states.
While fixes come in, only s and o are corrected by it (a consider update: GNSS carries the
velocity), and :class:`odonetd.nav.odo_calibration.CalibrationCheck` compares the network with the
GNSS-aided speed. In an outage the speed is used with the network's own error as a first-order
Gauss-Markov state riding in the offset state (:meth:`OdometerAiding._outage_error_update`),
started at zero when the fixes stop, with o (and s, where ``odometer.pseudo_calibration_in_outages``
applies them) kept aside and restored; a network whose mean error before the outage exceeds
``odometer.outage_refuse_above_mps`` is not used in it, nor one whose error has not been measured
for ``odometer.calibration_check_min_s`` (``odometer.outage_refuse_unverified``). A wheel odometer
(and the wheel line) is a plain forward-speed update of the wheel point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odonetd.nav import ekf, updates
from odonetd.nav.config import NavConfig
from odonetd.nav.odo_calibration import CalibrationCheck
from odonetd.nav.persisted import PersistedNavState

Array = np.ndarray


@dataclass
class _OutageError:
    """The network's error in a GNSS outage (:meth:`Navigator._outage_error_update`): where it stands
    and what the offset state held when the fixes stopped."""

    t_s: float  # time of its last Gauss-Markov step
    calib_offset_mps: float  # the learned offset and its variance, restored when fixes return
    calib_var: float
    applied: bool  # the learned scale/offset are applied in this outage (then e decays to that offset)
    sd_mps: float  # steady-state std of e in this outage
    refused: bool = False  # the network is not used in this outage (odometer.outage_refuse_above_mps, _unverified)

    @property
    def mean_mps(self) -> float:
        return self.calib_offset_mps if self.applied else 0.0


class OdometerAiding:
    """The speed updates of :class:`odonetd.nav.navigator.Navigator` and the odometer calibration
    (a mixin: it works on the navigator's filter and its gated ``_update``)."""

    def _init_odometer(self, cfg: NavConfig, initial: PersistedNavState | None) -> None:
        oc = cfg.odometer
        self._lever_wheel = np.array(cfg.lever_arms.wheel_point_v_m, dtype=float)
        self._odo_scale = 0.0
        self._odo_offset = 0.0
        self._odo_sd0 = (oc.scale_init_sd, oc.offset_init_sd_mps)
        if initial is not None:
            self._odo_scale = initial.odo_scale
            self._odo_offset = initial.odo_offset_mps
            self._odo_sd0 = (max(initial.odo_scale_sd, 1e-4), max(initial.odo_offset_sd_mps, 1e-3))
        self._outage_err: _OutageError | None = None  # the network's error in an outage (odometer.outage_error_*)
        self._calib_only = np.ones(ekf.N, dtype=bool)  # held mask of the consider update: all but s, o
        self._calib_only[ekf.ODO] = False
        self._calib_check = CalibrationCheck(oc.calibration_check_lag_s, oc.calibration_check_window_s,
                                             oc.calibration_check_min_s, oc.calibration_check_ratio)  # fmt: skip

    def _speed(self, speed: float, sigma: float, source: str, samples: int = 1) -> None:
        """A forward speed of the wheel point (:meth:`Navigator.add_speed`); ``samples``: the IMU
        samples it stands for."""
        if self._search is not None:  # the speed is along an axis not known yet
            self._health.count("speed_mounting_unknown")
            return
        st = self._state
        # a speed measures the forward row of the wheel point's velocity only
        v_fwd, h_fwd = updates.wheel_forward_speed(st.v_n, self._C_bn, self._C_bv, self._omega_corr, self._lever_wheel)
        v_v, Hv = (v_fwd,), h_fwd[None, :]
        if source == "pseudo":
            oc = self.cfg.odometer
            gnss = self._gnss_arriving()
            if not gnss and oc.outage_error_tau_s > 0.0:
                self._outage_error_update(v_v, Hv, speed, sigma, samples)
                return
            if gnss:
                self._end_outage_error()
                self._calib_check.add(st.t_s, speed, float(v_v[0]), self._odo_scale, self._odo_offset)
            elif not self._calibration_applied():
                # without fixes the network speed is used as it is: the scale/offset fitted to the last
                # minute(s) are then its segment-long errors, not a calibration (odo_calibration.py)
                y, H, r = updates.wheel_odometer(v_v, Hv, speed, sigma)
                self._speed_update("pseudo_odo", y, H, r, samples)
                return
            y, H, r = updates.pseudo_odometer(v_v, Hv, self._odo_scale, self._odo_offset, speed, sigma)
            held = None
            if oc.pseudo_calibrate_only_with_gnss and gnss:
                # GNSS carries the velocity: calibrate scale/offset only. They are calibrated also
                # while the gate refuses the fixes for a while (docs/studies/parameter-studies.md)
                held = self._calib_only
            self._speed_update("pseudo_odo", y, H, r, samples, held)
        else:
            y, H, r = updates.wheel_odometer(v_v, Hv, speed, sigma)
            self._speed_update("wheel_odo" if source == "wheel" else "wheel_line", y, H, r, samples)

    def _speed_update(self, kind: str, y: Array, H: Array, r: Array, samples: int, held: Array | None = None) -> None:
        """A speed that stands for ``samples`` IMU samples: applied as that many measurements of the
        same value (variance ``r / samples``), gated as one (``r``: one speed's own error)."""
        if samples == 1:
            self._update(kind, y, H, r, held=held)
        else:
            self._update(kind, y, H, r / samples, held=held, r_gate=r)

    def _calibration_applied(self) -> bool:
        """Whether the scale/offset learned with GNSS are applied to the network speed in an outage."""
        mode = self.cfg.odometer.pseudo_calibration_in_outages
        return mode == "always" or (mode == "auto" and self._calib_check.use_calibration())

    def _outage_error_update(self, v_v: Array, Hv: Array, speed: float, sigma: float, samples: int) -> None:
        """Pseudo-odometer update without GNSS, the network's own error ``e`` a first-order Gauss-Markov
        process (``odometer.outage_error_tau_s`` / ``_sd_mps``) estimated with the navigation states.

        ``e`` rides in the offset state on top of the calibration in use: ``speed = (1 + s) v + o + e``
        with ``s``, ``o`` the learned scale/offset (held) where they are applied, else ``speed = v + e``.
        It starts at zero when the fixes stop (no correlation with what GNSS left: the offset fitted
        before is the last stretch's error, odo_calibration.py) and decays back to zero with tau; the
        learned offset is put back by :meth:`_end_outage_error`.
        """
        oc = self.cfg.odometer
        i = ekf.ODO_OFFSET
        t = self._state.t_s
        oe = self._outage_err
        if oe is None:
            applied = self._calibration_applied()
            sd = oc.outage_error_sd_mps
            recent = self._calib_check.rms_error_mps(applied)
            bias = None if applied else self._calib_check.mean_error_mps()  # applied: the calibration removes it
            refused = oc.outage_refuse_above_mps > 0.0 and bias is not None and abs(bias) > oc.outage_refuse_above_mps
            unverified = oc.outage_refuse_unverified and not applied and bias is None
            if oc.outage_error_from_recent and recent is not None and recent > sd:
                sd = recent
                self._health.count("pseudo_odo_outage_sd_raised")
            oe = self._outage_err = _OutageError(t, self._odo_offset, float(self._ekf.P[i, i]), applied, sd,
                                                 refused or unverified)  # fmt: skip
            if refused:
                self._health.count("pseudo_odo_refused_in_outage")
            elif unverified:
                self._health.count("pseudo_odo_unverified_in_outage")
            P = self._ekf.P
            P[i, :] = 0.0
            P[:, i] = 0.0
            P[i, i] = sd**2
            self._odo_offset = oe.mean_mps
        elif t > oe.t_s:
            phi = math.exp(-(t - oe.t_s) / oc.outage_error_tau_s)
            self._odo_offset = oe.mean_mps + phi * (self._odo_offset - oe.mean_mps)
            self._ekf.markov_step(i, phi, oe.sd_mps)
            oe.t_s = t
        if oe.refused:
            return
        y, H, r = updates.pseudo_odometer(v_v, Hv, self._odo_scale if oe.applied else 0.0, self._odo_offset, speed, sigma)
        if not oe.applied:
            H[0, ekf.ODO_SCALE] = 0.0  # the scale is not part of this measurement
        self._speed_update("pseudo_odo", y, H, r, samples)

    def _end_outage_error(self) -> None:
        """Fixes are back: the offset state is the learned offset again, as it was when they stopped."""
        oe = self._outage_err
        if oe is None:
            return
        self._outage_err = None
        i = ekf.ODO_OFFSET
        P = self._ekf.P
        P[i, :] = 0.0
        P[:, i] = 0.0
        P[i, i] = oe.calib_var
        self._odo_offset = oe.calib_offset_mps

    def _learned_offset(self, sd: Array) -> tuple[float, float]:
        """(learned offset, the network's outage error); in an outage the offset state holds the
        error on top of the learned offset, whose std is then put into ``sd`` (modified in place)."""
        oe = self._outage_err
        if oe is None:
            return self._odo_offset, 0.0
        sd[ekf.ODO_OFFSET] = math.sqrt(max(oe.calib_var, 0.0))
        return oe.calib_offset_mps, self._odo_offset - oe.mean_mps
