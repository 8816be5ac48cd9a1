"""GNSS aiding: which fixes are used, with what std, and what happens when they are refused.

- selection: fix type and reported std (``gnss.fix_types``, ``gnss.max_sd_m``; a fallback std where
  the receiver gives none);
- the position update at the fix's time of validity, late fixes included: the position it is
  compared with is the current estimate less the mechanisation's displacement since the fix time
  (the displacement history kept here), and its Jacobian maps the velocity error over that interval;
- the velocity update after it (``gnss.velocity``, off by default): the receiver's velocity against
  the current velocity less the mechanisation's change since the fix time (the same history);
- glitches: a step of the innovation between consecutive fixes larger than the INS can drift in
  that time leaves the fixes out until one is back in the gate;
- resets: a component refused for ``gating.gnss_reset_after_s`` says the filter, not the receiver,
  is off: position, velocity (and heading from the course) are taken from GNSS;
- the GNSS velocity (measured, or from positions ``init.course_baseline_s`` apart) and speed that
  alignment, standstill detection and the odometer's hold use.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from odonetd.gnss.fix import FixType, GnssFix
from odonetd.nav import alignment, ekf, updates
from odonetd.nav.config import NavConfig
from odonetd.nav.earth import ned_to_dllh, radii
from odonetd.nav.ins import NavState
from odonetd.nav.rotation import dcm_to_quat, euler_to_dcm
from odonetd.nav.solution import FusionMode

Array = np.ndarray
DEG = math.pi / 180.0

_FIX_NAMES = {
    "none": FixType.NONE,
    "dead_reckoning": FixType.DEAD_RECKONING,
    "single": FixType.SINGLE,
    "dgnss": FixType.DGNSS,
    "rtk_float": FixType.RTK_FLOAT,
    "rtk_fixed": FixType.RTK_FIXED,
}


class GnssAiding:
    """The GNSS position update of :class:`odonetd.nav.navigator.Navigator` and the state it keeps
    (a mixin: it works on the navigator's filter, ``self._ekf`` and ``self._state``)."""

    def _init_gnss(self, cfg: NavConfig) -> None:
        self._allowed_fix = set()
        for name in cfg.gnss.fix_types:
            if name not in _FIX_NAMES:
                raise ValueError(f"NavConfig gnss.fix_types: {name!r} is not one of {', '.join(_FIX_NAMES)}")
            self._allowed_fix.add(_FIX_NAMES[name])
        self._lever_gnss = np.array(cfg.lever_arms.gnss_antenna_v_m, dtype=float)
        self._gnss_prev: tuple[float, Array] | None = None  # (t, a-posteriori innovation) of the last fix
        self._gnss_glitch = False  # fixes are left out until the innovation is back in the gate
        self._gnss_glitch_t = -math.inf
        self._gnss_step_rate: Array | None = None  # innovation step / interval at the last fix, when it stepped
        self._gnss_drift_run = 0  # consecutive steps along one straight line (the filter's velocity off)
        self._t_last_gnss = -math.inf  # last fix used
        self._t_last_fix_ok = -math.inf  # last fix that could be used (see _gnss_arriving)
        self._gnss_reject_since: float | None = None
        self._fixes: deque[GnssFix] = deque(maxlen=64)
        self._vel_hist: deque[tuple[float, Array]] = deque(maxlen=16)  # (t, GNSS velocity estimate)
        self._gnss_speed: tuple[float, float] | None = None  # (t, speed) of the latest GNSS velocity
        # mechanisation history for late fixes: (t, cumulative NED displacement, with the NED
        # velocity appended where the velocity update needs it: _history_entry)
        self._disp = np.zeros(3)
        self._disp_hist: deque[tuple[float, Array]] = deque()

    def _record_displacement(self, old: NavState, new: NavState) -> None:
        """The mechanisation's NED displacement of one step into the history late fixes are compared through."""
        lat0, lon0, h0 = old.llh.tolist()
        lat1, lon1, h1 = new.llh.tolist()
        rm, rn = radii(lat0)
        e0, e1, e2 = self._disp.tolist()
        self._disp = np.array((e0 + (lat1 - lat0) * (rm + h0), e1 + (lon1 - lon0) * (rn + h0) * math.cos(lat0), e2 - (h1 - h0)))
        hist = self._disp_hist
        hist.append((new.t_s, self._history_entry(new.v_n)))
        t_keep = new.t_s - self.cfg.gnss.max_latency_s - 0.1
        while hist[0][0] < t_keep:
            hist.popleft()

    def _gnss_sd(self, fix: GnssFix) -> Array | None:
        g = self.cfg.gnss
        if fix.fix_type not in self._allowed_fix:
            self._health.count("gnss_fix_type_refused")
            return None
        if fix.has_sd:
            sd = np.array(fix.sd_ned_m, dtype=float)
        else:
            self._health.count("gnss_sd_fallback")
            s = {FixType.RTK_FIXED: g.fallback_sd_rtk_fixed_m, FixType.RTK_FLOAT: g.fallback_sd_rtk_float_m}.get(
                fix.fix_type, g.fallback_sd_other_m
            )
            sd = np.array((s, s, 2.0 * s))
        if max(sd[0], sd[1]) > g.max_sd_m:
            self._health.count("gnss_sd_too_large")
            return None
        return np.maximum(sd, g.min_sd_m)

    def _gnss(self, fix: GnssFix) -> None:
        if not self.cfg.gnss.enabled:
            return
        sd = self._gnss_sd(fix)
        if sd is None:
            return
        self._fixes.append(fix)
        v_est = self._velocity_from_gnss(fix)
        if v_est is not None:
            self._gnss_speed = (fix.t_s, float(np.linalg.norm(v_est)))
        st = self._state
        age = st.t_s - fix.t_s
        if age > self.cfg.gnss.max_latency_s + 1e-6:
            self._health.count("gnss_too_late")
            return
        self._t_last_fix_ok = st.t_s
        if self._mode is FusionMode.ALIGNING and v_est is not None:
            if self._search is not None:  # the course says nothing of the body's heading: match velocities
                dpsi = self._heading_by_velocity(v_est)
                if dpsi is None:  # the coasting INS drifted (a long slow start): the in-motion alignment
                    dpsi = self._heading_in_motion(fix, v_est)
                if dpsi is not None:
                    self._set_heading(fix, sd, v_est, dpsi)
                    return
            elif self._course_ok(fix.t_s, v_est):
                self._set_heading(fix, sd, v_est)
                return
        if self._mode is FusionMode.ALIGNING and not self._aligning_static():
            # heading unknown and moving: an update would turn the heading error into tilt and
            # bias errors; coast until the course gives the heading (velocity is reset then)
            return
        llh_hat = st.llh
        late = age > 1e-6
        if late:
            # position at the fix time: current estimate less the mechanisation's displacement since then
            d = self._disp - self._history_at(fix.t_s)[:3]
            llh_hat = st.llh - ned_to_dllh(st.llh, d)
        y, H, r = updates.gnss_position(llh_hat, self._C_bn, self._C_bv, self._lever_gnss, fix.llh, sd)
        if late:
            np.fill_diagonal(H[:, ekf.VEL], -age)
        if self._mode is FusionMode.ALIGNING:
            # heading unknown: the horizontal part of the lever arm is unknown too; leave it out
            # and count it as measurement noise
            l_n = self._C_bn @ (self._C_bv.T @ self._lever_gnss)
            y[0:2] -= l_n[0:2]
            H[0:2, ekf.ATT] = 0.0
            H[0:2, ekf.MOUNT] = 0.0
            r[0:2] += l_n[0] ** 2 + l_n[1] ** 2
        elif self._search is not None:
            # mounting unknown: so is the lever arm in the navigation frame; the same, in all three axes
            l_n = self._C_bn @ (self._C_bv.T @ self._lever_gnss)
            y -= l_n
            H[:, ekf.ATT] = 0.0
            H[:, ekf.MOUNT] = 0.0
            r += float(l_n @ l_n)
        # A step of the innovation between consecutive fixes larger than the INS can drift in that
        # time is a GNSS glitch (an RTK solution can jump by about a metre in north and down together
        # for seconds):
        # from then on the fixes are left out whole until one passes the gate in every component
        # again (or the reset below takes the new level after gating.gnss_reset_after_s).
        # The INS's drift over the interval includes its velocity uncertainty (large after a
        # bridged IMU gap, where the position alone then re-learns the velocity).
        # A receiver that jumped steps once; a filter whose velocity is off steps at every fix by the
        # same velocity times the interval. gating.gnss_drift_steps such steps in a row, each within
        # gating.gnss_step_m of the one before, say the filter is off: reset to GNSS at once.
        prev = self._gnss_prev
        stepped = False
        rate = None
        if prev is not None and fix.t_s - prev[0] < 1.5:
            dt_prev = fix.t_s - prev[0]
            drift_var = np.diagonal(self._ekf.P)[ekf.VEL] * dt_prev * dt_prev
            step_thr = np.maximum(self.cfg.gating.gnss_step_m, 5.0 * np.sqrt(2.0 * r + drift_var))
            step = y - prev[1]
            stepped = bool(np.any(np.abs(step) > step_thr))
            rate = step / dt_prev
        if stepped and self._gnss_step_rate is not None and np.all(
                np.abs(rate - self._gnss_step_rate) * dt_prev <= self.cfg.gating.gnss_step_m):
            self._gnss_drift_run += 1
        else:
            self._gnss_drift_run = 1 if stepped else 0
        self._gnss_step_rate = rate if stepped else None
        if self._gnss_drift_run >= self.cfg.gating.gnss_drift_steps > 0 and v_est is not None:
            # what drove the velocity off (an IMU fault, a gap) may have corrupted the attitude and
            # biases too: the consistency alarm stands (frames degraded) until GNSS confirms the
            # filter, and the reset inflates those states (integrity.recover)
            self._health.count("gnss_drift_resets")
            self._raise_integrity_alarm(st.t_s)
            self._reset_to_gnss(fix, sd, v_est)
            return
        if stepped:
            if not self._gnss_glitch:
                self._health.count("gnss_steps")
                self._gnss_glitch_t = fix.t_s
            self._gnss_glitch = True
        if self._gnss_glitch:
            S = (H @ self._ekf.P * H).sum(axis=1) + r
            nis = y * y / S
            if np.all(nis <= self._gate_gnss) or fix.t_s - self._gnss_glitch_t > self.cfg.gating.gnss_glitch_s:
                self._gnss_glitch = False
        if self._gnss_glitch:
            accepted = np.zeros(3, dtype=bool)
            self._health.record("gnss", st.t_s, float(nis.max()), self._gate_gnss, 3, 0)
            self._gnss_prev = (fix.t_s, y)
        else:
            accepted = self._update("gnss", y, H, r)
            dx = self._last_dx
            self._gnss_prev = (fix.t_s, y - (H @ dx if dx is not None else 0.0))
            self._gnss_velocity(fix, age)
        if self._integrity is not None:
            # a fix taken only after the lock-out escape grew the position's variance says the filter
            # was off: the consistency alarm stands (frames degraded) until fixes pass the gate again
            inflated = self._last_inflated is not None and bool(self._last_inflated[:2].any())
            if inflated:
                self._raise_integrity_alarm(st.t_s)
            self._integrity.add_gnss(st.t_s, bool(accepted[:2].all()) and not inflated)
            self._integrity_check(st.t_s)
        if accepted[:2].all():  # GNSS-aided only when the fix was taken whole in the horizontal
            self._t_last_gnss = st.t_s
            if self._mode is FusionMode.DEAD_RECKONING:
                self._mode = FusionMode.GNSS_AIDED
            if self._search is not None and self._mode is FusionMode.GNSS_AIDED:
                self._search_step()
        if accepted.all():
            self._gnss_reject_since = None
        elif self._gnss_reject_since is None:
            self._gnss_reject_since = fix.t_s
        elif fix.t_s - self._gnss_reject_since >= self._gnss_reset_after():
            # a component refused for this long: the filter, not the receiver, is off
            self._reset_to_gnss(fix, sd, v_est)

    def _gnss_velocity(self, fix: GnssFix, age: float) -> None:
        """The receiver's velocity as a measurement (``gnss.velocity``), at the fix's time: the
        current velocity less the mechanisation's change since then. Not while aligning (the
        heading is then set from it); while the mounting is searched the lever arm's velocity is
        left out and counted as noise, as for the position."""
        g = self.cfg.gnss
        if not g.velocity or not fix.has_velocity or self._mode is FusionMode.ALIGNING:
            return
        sd = fix.sd_v_mps if math.isfinite(fix.sd_v_mps) and fix.sd_v_mps > 0 else g.velocity_fallback_sd_mps
        if sd > g.velocity_max_sd_mps:
            self._health.count("gnss_velocity_sd_too_large")
            return
        sd = max(sd, g.velocity_min_sd_mps)
        v_hat = self._state.v_n
        if age > 1e-6:  # less the mechanisation's change of velocity since the fix
            v_hat = v_hat - (self._disp_hist[-1][1][3:] - self._history_at(fix.t_s)[3:])
        y, H, r = updates.gnss_velocity(v_hat, self._C_bn, self._C_bv, self._omega_corr, self._lever_gnss,
                                        fix.v_n, np.full(3, sd))  # fmt: skip
        if self._search is not None:
            v_lever = y - (v_hat - np.asarray(fix.v_n, dtype=float))
            y -= v_lever
            H[:, ekf.ATT] = 0.0
            H[:, ekf.BG] = 0.0
            H[:, ekf.MOUNT] = 0.0
            r += float(v_lever @ v_lever)
        self._update("gnss_velocity", y, H, r)

    def _gnss_reset_after(self) -> float:
        """Rejection time before the reset to GNSS: ``gating.gnss_reset_after_s``, shorter
        (``integrity.reset_after_s``) while the consistency monitor says the filter is off."""
        after = self.cfg.gating.gnss_reset_after_s
        mon = self._integrity
        if mon is not None and mon.level != "ok":
            after = min(after, self.cfg.integrity.reset_after_s)
        return after

    def _recent_gnss_speed(self) -> float | None:
        """The GNSS speed of a fix within the last second (None: none that recent)."""
        gs = self._gnss_speed
        return gs[1] if gs is not None and self._state.t_s - gs[0] < 1.0 else None

    def _static_by_gnss(self) -> bool:
        """GNSS speed, within the last second, below ``init.static_speed_mps``."""
        v = self._recent_gnss_speed()
        return v is not None and v < self.cfg.init.static_speed_mps

    def _moving_by_gnss(self) -> bool:
        """GNSS speed, within the last second, above ``zupt.gnss_moving_speed_mps``."""
        v = self._recent_gnss_speed()
        return v is not None and v > self.cfg.zupt.gnss_moving_speed_mps

    def _gnss_recent(self) -> bool:
        """A GNSS fix used within ``odometer.hold_after_gnss_s``: the odometer calibration is estimated."""
        return self._state.t_s - self._t_last_gnss <= self.cfg.odometer.hold_after_gnss_s

    def _gnss_arriving(self) -> bool:
        """A usable fix (type and std accepted, in time) within ``odometer.hold_after_gnss_s``,
        whether or not the gate let it in: GNSS, not the pseudo-odometer, is to correct the velocity."""
        return self._state.t_s - self._t_last_fix_ok <= self.cfg.odometer.hold_after_gnss_s

    def _history_entry(self, v_n: Array) -> Array:
        """What the history keeps of one step: the displacement, and the velocity when ``gnss.velocity``."""
        return np.concatenate((self._disp, v_n)) if self.cfg.gnss.velocity else self._disp

    def _history_at(self, t_s: float) -> Array:
        """The history's entry (:meth:`_history_entry`) at ``t_s``, interpolated."""
        hist = self._disp_hist
        prev_t, prev_d = hist[0]
        if t_s <= prev_t:
            return prev_d
        for t, d in reversed(hist):
            if t <= t_s:
                prev_t, prev_d = t, d
                break
        # interpolate to the following entry
        for t, d in hist:
            if t > t_s:
                a = (t_s - prev_t) / (t - prev_t)
                return prev_d + a * (d - prev_d)
        return hist[-1][1]

    def _velocity_from_gnss(self, fix: GnssFix) -> Array | None:
        """NED velocity at ``fix``: measured, or from the position ``course_baseline_s`` earlier."""
        if fix.has_velocity:
            v = np.array(fix.v_n, dtype=float)
        else:
            base = self.cfg.init.course_baseline_s
            old = None
            for f in reversed(self._fixes):
                if fix.t_s - f.t_s >= base:
                    old = f
                    break
            if old is None or fix.t_s - old.t_s > 3.0 * base:
                return None
            dt = fix.t_s - old.t_s
            rm, rn = radii(fix.lat_rad)
            v = np.array(
                (
                    (fix.lat_rad - old.lat_rad) * (rm + fix.h_m) / dt,
                    (fix.lon_rad - old.lon_rad) * (rn + fix.h_m) * math.cos(fix.lat_rad) / dt,
                    -(fix.h_m - old.h_m) / dt,
                )
            )
            # this is the velocity half a baseline ago: extrapolate with the previous estimate
            if self._vel_hist:
                t_p, v_p = self._vel_hist[-1]
                t_mid = fix.t_s - 0.5 * dt
                if 0.0 < t_mid - t_p < 2.0 * base:
                    a_n = (v - v_p) / (t_mid - t_p)
                    self._vel_hist.append((t_mid, v))
                    return v + a_n * (0.5 * dt)
            self._vel_hist.append((fix.t_s - 0.5 * dt, v))
            return v
        self._vel_hist.append((fix.t_s, v))
        return v

    def _reset_from_fix(self, fix: GnssFix, sd: Array, v_n: Array | None, heading: bool, dpsi: float | None = None) -> None:
        st = self._state
        c = self.cfg.init
        e = self._ekf
        C_bn = self._C_bn
        if heading:
            if dpsi is None:
                dpsi = alignment.course(v_n) - alignment.vehicle_heading(self._C_bn, self._C_bv)
            R = euler_to_dcm(np.array((0.0, 0.0, dpsi)))
            C_bn = R @ self._C_bn
            # the n-frame attitude error (and with it its correlation with the body-frame biases,
            # built up while levelling) turns with the attitude: phi_new = R phi_old
            T = np.eye(ekf.N)
            T[ekf.ATT, ekf.ATT] = R
            T[ekf.VEL, ekf.VEL] = R
            e.P = T @ e.P @ T.T
        l_n = C_bn @ (self._C_bv.T @ self._lever_gnss)
        llh = fix.llh - ned_to_dllh(fix.llh, l_n)
        dt = st.t_s - fix.t_s  # fix at the state time normally; a late one is carried forward
        measured = fix.has_velocity
        if v_n is None:
            v_new = st.v_n
        elif measured:
            v_new = np.array(v_n, dtype=float)
        else:
            # velocity from position differences: a height jump of the fixes would make the vertical
            # part meters per second wrong; keep the INS's (ZUPT-held, accelerometer-integrated) one
            v_new = np.array((v_n[0], v_n[1], st.v_n[2]), dtype=float)
        llh = llh + ned_to_dllh(llh, v_new * dt)
        self._state = st.replace(llh=llh, v_n=v_new, q_bn=dcm_to_quat(C_bn))
        self._C_bn = C_bn
        e.reset_block(ekf.POS, sd**2)
        if v_n is not None:
            if measured:
                e.reset_block(ekf.VEL, np.full(3, c.velocity_sd_mps**2))
            else:
                e.reset_block(ekf.VEL_H, np.full(2, c.velocity_sd_mps**2))
        if heading:
            e.reset_block([ekf.HEADING], np.array([(c.heading_sd_deg * DEG) ** 2]))
        self._t_last_gnss = st.t_s
        self._gnss_reject_since = None
        self._streaks.pop("gnss", None)
        self._gnss_prev = None
        self._gnss_glitch = False
        self._gnss_step_rate = None
        self._gnss_drift_run = 0

    def _reset_to_gnss(self, fix: GnssFix, sd: Array, v_est: Array | None) -> None:
        """Long rejection streak: the filter, not the receiver, is off. Position and velocity from
        GNSS, and the heading from the course when fast enough (a heading error is what usually
        keeps the innovations out of the gate; not while the mounting is searched: the course then
        says nothing of the body's heading)."""
        self._health.count("gnss_resets")
        heading = (v_est is not None and self._search is None
                   and math.hypot(v_est[0], v_est[1]) >= self.cfg.init.course_speed_mps)  # fmt: skip
        self._reset_from_fix(fix, sd, v_est, heading)
        mon = self._integrity
        if mon is not None:
            # the NHC window is of the solution before the reset; an alarm still standing says an IMU
            # fault corrupted what the reset does not touch (level, gyro bias): inflate those too
            mon.reset()
            if mon.level != "ok" and self.cfg.integrity.recover:
                self._integrity_inflate()
