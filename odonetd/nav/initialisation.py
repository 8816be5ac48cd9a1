"""Initialisation and alignment (Groves 2013, 5.6): from the first samples to a heading.

"aligning" = levelled, heading unknown.

- stationary (the detector's flag, or GNSS speed below ``init.static_speed_mps``, and a quiet IMU):
  roll and pitch from the mean specific force, the gyro bias from the mean rate; the INS then runs
  with ZUPT/ZARU/NHC and GNSS positions while the heading is held; once GNSS shows a consistent
  course above ``init.course_speed_mps``, the heading is set so that the vehicle's forward axis
  (through C_bv) points along it, and the velocity is set from GNSS;
- already moving: TRIAD alignment from the mean specific force against the GNSS acceleration minus
  gravity, and the vehicle's forward axis against the GNSS velocity direction;
- mounting unknown: the course says nothing of the body's heading; the heading is the rotation
  that takes the coasting INS's velocity onto the GNSS one, or (already moving, or after a long slow
  start) the in-motion alignment of :class:`odonetd.nav.alignment.InMotionAligner`.
Where the fixes carry no velocity it is derived from positions ``init.course_baseline_s`` apart
(:meth:`odonetd.nav.aiding.gnss.GnssAiding._velocity_from_gnss`).
"""

from __future__ import annotations

import heapq
import math
from collections import deque

import numpy as np

from odonetd.gnss.fix import GnssFix
from odonetd.nav import alignment, ekf
from odonetd.nav.earth import ned_to_dllh, normal_gravity, omega_ie_n
from odonetd.nav.config import NavConfig
from odonetd.nav.ekf import Ekf
from odonetd.nav.ins import ImuSample, Increment, NavState
from odonetd.nav.persisted import PersistedNavState
from odonetd.nav.rotation import dcm_to_quat, euler_to_dcm, quat_to_dcm
from odonetd.nav.solution import FusionMode

Array = np.ndarray
DEG = math.pi / 180.0


class Initialisation:
    """INITIALISING and ALIGNING of :class:`odonetd.nav.navigator.Navigator` (a mixin)."""

    def _init_alignment(self, cfg: NavConfig, initial: PersistedNavState | None) -> None:
        # the IMU biases the filter starts from: configured (a bias nobody measured) or restored
        imu = cfg.imu
        self._b_g0 = np.radians(np.array(cfg.init.gyro_bias_deg_per_s, dtype=float))
        self._b_a0 = np.array(cfg.init.accel_bias_mps2, dtype=float)
        self._sd_bg_prior = imu.gyro_bias_init_sd_deg_per_s * DEG
        self._sd_bg0 = self._sd_bg_prior
        self._sd_ba0 = imu.accel_bias_init_sd_mps2
        self._bias_restored = False
        if initial is not None:
            self._b_g0 = np.array(initial.gyro_bias_rad_s)
            self._b_a0 = np.array(initial.accel_bias_mps2)
            gm_g = imu.gyro_bias_sd_deg_per_h * DEG / 3600.0
            gm_a = imu.accel_bias_sd_mg * 9.80665e-3
            self._sd_bg0 = min(self._sd_bg0, max(2.0 * initial.gyro_bias_sd_rad_s, gm_g, 1e-5))
            self._sd_ba0 = min(self._sd_ba0, max(2.0 * initial.accel_bias_sd_mps2, gm_a, 1e-4))
            self._bias_restored = True
        self._align_imu: deque[ImuSample] = deque()  # the last init.level_window_s of samples
        self._last_course: tuple[float, float] | None = None  # (t, course) of the previous GNSS velocity

    def _initialise(self, sample: ImuSample) -> None:
        """INITIALISING: collect samples and fixes until the IMU can be levelled or aligned in motion."""
        c = self.cfg.init
        buf = self._align_imu
        buf.append(sample)
        while buf and buf[0].t_s < sample.t_s - c.level_window_s:
            buf.popleft()
        moving_v = None
        aligner = self._in_motion
        if aligner is not None:
            w = sample.omega_ib_b
            aligner.add_imu(sample.t_s, np.array(w) - self._b_g0, np.array(sample.f_ib_b) - self._b_a0)
        while self._events and self._events[0][0] <= sample.t_s:
            t_e, _, kind, payload = heapq.heappop(self._events)
            if kind == "stationary":
                self._stationary, self._stationary_source = payload
            elif kind == "speed":
                self._health.count("speed_before_init")
            elif kind == "gnss" and self.cfg.gnss.enabled:
                sd = self._gnss_sd(payload)
                if sd is None:
                    continue
                self._fixes.append(payload)
                v = self._velocity_from_gnss(payload)
                if v is not None:
                    if self._course_ok(payload.t_s, v):
                        moving_v = v
                    self._gnss_speed = (payload.t_s, float(np.linalg.norm(v)))
                    if aligner is not None:
                        aligner.add_velocity(payload.t_s, v, normal_gravity(payload.lat_rad, payload.h_m))
        span = buf[-1].t_s - buf[0].t_s if buf else 0.0
        if span < 0.9 * c.level_window_s or len(buf) < 5:
            return
        W = np.array([s.omega_ib_b for s in buf])
        A = np.array([s.f_ib_b for s in buf])
        f_mean = A.mean(axis=0)
        if moving_v is not None and aligner is not None:
            self._align_in_motion_unmounted(sample, moving_v)
            return
        if moving_v is not None:
            self._align_in_motion(sample, f_mean, moving_v)
            return
        gnss_speed = self._gnss_speed
        gnss_static = None
        if gnss_speed is not None and sample.t_s - gnss_speed[0] < 1.0:
            gnss_static = gnss_speed[1] < c.static_speed_mps
        if gnss_static is False or self._stationary is False:
            return
        quiet = (
            float(np.linalg.norm(A.std(axis=0))) < c.static_accel_sd_max_mps2
            and float(np.linalg.norm(W.mean(axis=0))) < c.static_gyro_max_deg_per_s * DEG
        )
        if not quiet:
            return
        llh = self._initial_position()
        if llh is None:
            return
        roll, pitch = alignment.level(f_mean - self._b_a0)
        C_bn = euler_to_dcm(np.array((roll, pitch, 0.0)))
        b_g = self._b_g0.copy()
        sd_bg = self._sd_bg0
        if c.estimate_gyro_bias and (c.measure_over_restored or not self._bias_restored):
            b_g = W.mean(axis=0) - C_bn.T @ omega_ie_n(float(llh[0]))
            n = len(buf)
            arw = self.cfg.imu.arw_deg_per_sqrt_h * DEG / 60.0
            sd_bg = max(arw / math.sqrt(span), float(np.linalg.norm(W.std(axis=0))) / math.sqrt(n), 1e-5) * 3.0
            # the measurement's own std, bounded by the prior of a bias nobody measured, not by a restored
            # estimate's: the measurement replaces that estimate, and with it its confidence
            sd_bg = min(sd_bg, self._sd_bg_prior)
        pos_sd = self._fix_sd_or_default()
        # antenna to IMU: the vertical part of the lever arm is known from the tilt alone
        l_n = C_bn @ (self._C_bv.T @ self._lever_gnss)
        llh = llh - ned_to_dllh(llh, np.array((0.0, 0.0, l_n[2])))
        pos_sd = np.sqrt(pos_sd**2 + np.array((1.0, 1.0, 0.0)) * (l_n[0] ** 2 + l_n[1] ** 2))
        self._start(sample, llh, np.zeros(3), C_bn, b_g, self._b_a0.copy(), pos_sd, c.velocity_sd_mps,
                    (c.level_sd_deg * DEG, c.level_sd_deg * DEG, 5.0 * DEG), sd_bg, FusionMode.ALIGNING)  # fmt: skip
        self._milestone("level")

    def _initial_position(self) -> Array | None:
        if self._fixes:
            return self._fixes[-1].llh
        return None

    def _fix_sd_or_default(self) -> Array:
        if self.cfg.init.position_sd_m > 0:
            return np.full(3, self.cfg.init.position_sd_m)
        if self._fixes:
            sd = self._gnss_sd(self._fixes[-1])
            if sd is not None:
                return sd
        return np.full(3, 10.0)

    def _align_in_motion(self, sample: ImuSample, f_mean: Array, v_n: Array) -> None:
        """TRIAD: mean specific force vs GNSS acceleration minus gravity; forward axis vs velocity."""
        fix = self._fixes[-1]
        g_n = np.array((0.0, 0.0, normal_gravity(fix.lat_rad, fix.h_m)))
        a_n = np.zeros(3)
        hist = [h for h in self._vel_hist if h[0] >= fix.t_s - self.cfg.init.level_window_s - 0.5]
        if len(hist) >= 2 and hist[-1][0] - hist[0][0] > 0.3:
            a_n = (hist[-1][1] - hist[0][1]) / (hist[-1][0] - hist[0][0])
        f_n = a_n - g_n
        u_b = self._C_bv[0, :]
        C_bn = alignment.triad(f_mean - self._b_a0, f_n, u_b, v_n)
        l_n = C_bn @ (self._C_bv.T @ self._lever_gnss)
        dt = sample.t_s - fix.t_s
        llh = fix.llh - ned_to_dllh(fix.llh, l_n - v_n * dt)
        c = self.cfg.init
        lvl = 2.0 * c.level_sd_deg * DEG
        self._start(sample, llh, v_n.copy(), C_bn, self._b_g0.copy(), self._b_a0.copy(), self._fix_sd_or_default(),
                    c.velocity_sd_mps, (lvl, lvl, c.heading_sd_deg * DEG), self._sd_bg0, FusionMode.GNSS_AIDED)  # fmt: skip
        self._t_last_gnss = sample.t_s

    def _align_in_motion_unmounted(self, sample: ImuSample, v_n: Array) -> None:
        """Moving, mounting unknown: the body attitude from :class:`odonetd.nav.alignment.InMotionAligner`
        once it is observable (the vehicle has turned or changed speed); GNSS-aided from there, the
        mounting searched (:meth:`_search_step`)."""
        res = self._in_motion.solve()
        if res is None:
            return
        C_bn, _ = res
        fix = self._fixes[-1]
        dt = sample.t_s - fix.t_s
        llh = fix.llh + ned_to_dllh(fix.llh, v_n * dt)  # the lever arm is not known in the n frame yet
        c = self.cfg.init
        lvl = 2.0 * c.level_sd_deg * DEG
        pos_sd = np.sqrt(self._fix_sd_or_default() ** 2 + float(self._lever_gnss @ self._lever_gnss))
        self._start(sample, llh, v_n.copy(), C_bn, self._b_g0.copy(), self._b_a0.copy(), pos_sd, c.velocity_sd_mps,
                    (lvl, lvl, c.heading_sd_deg * DEG), self._sd_bg0, FusionMode.GNSS_AIDED)  # fmt: skip
        self._t_last_gnss = sample.t_s
        self._milestone("level")
        self._milestone("heading")

    def _start(self, sample, llh, v_n, C_bn, b_g, b_a, pos_sd, vel_sd, att_sd, sd_bg, mode) -> None:
        if self._outage_err is not None:  # a restart in an outage: the learned offset, not the outage error
            self._odo_offset = self._outage_err.calib_offset_mps
            self._outage_err = None
        self._state = NavState(sample.t_s, np.array(llh, dtype=float), np.array(v_n, dtype=float), dcm_to_quat(C_bn),
                               np.array(b_g, dtype=float), np.array(b_a, dtype=float))  # fmt: skip
        self._C_bn = quat_to_dcm(self._state.q_bn)
        self._track_epoch += 1
        self._track_mps = self._forward_speed(self._state.v_n, self._C_bn)
        P0 = np.zeros(ekf.N)
        P0[ekf.POS] = np.asarray(pos_sd) ** 2
        P0[ekf.VEL] = vel_sd**2
        P0[ekf.ATT] = np.asarray(att_sd) ** 2
        P0[ekf.BG] = sd_bg**2
        P0[ekf.BA] = self._sd_ba0**2
        P0[ekf.ODO_SCALE] = self._odo_sd0[0] ** 2
        P0[ekf.ODO_OFFSET] = self._odo_sd0[1] ** 2
        P0[ekf.MOUNT] = np.asarray(self._mount_init_sd()) ** 2
        imu = self.cfg.imu
        cov = self.cfg.covariance
        self._ekf = Ekf(np.diag(P0), self._q, imu.gyro_bias_tau_s, imu.accel_bias_tau_s, cov.min_variance,
                        cov.propagate_interval_s, cov.pd_check_every)  # fmt: skip
        self._mode = mode
        self._imu_prev = sample
        self._inc_prev = Increment.zero()
        self._omega_corr = np.array(sample.omega_ib_b) - self._state.b_g
        self._disp_hist.clear()
        self._disp_hist.append((sample.t_s, self._history_entry(self._state.v_n)))
        self._align_imu.clear()

    def _course_ok(self, t_s: float, v_n: Array) -> bool:
        """True when the course is usable: fast enough and consistent with the previous estimate."""
        c = self.cfg.init
        speed = math.hypot(v_n[0], v_n[1])
        if speed < c.course_speed_mps:
            self._last_course = None
            return False
        crs = math.atan2(v_n[1], v_n[0])
        last = self._last_course
        self._last_course = (t_s, crs)
        if last is None or t_s - last[0] > 2.0:
            return False
        return abs((crs - last[1] + math.pi) % (2 * math.pi) - math.pi) < c.course_consistency_deg * DEG

    def _set_heading(self, fix: GnssFix, sd: Array, v_n: Array, dpsi: float | None = None) -> None:
        """ALIGNING -> GNSS_AIDED: turn the attitude about the vertical so the vehicle's forward
        axis points along the GNSS course (or by ``dpsi``, the velocity-matching correction, where the
        mounting is unknown); position and velocity from the fix."""
        self._reset_from_fix(fix, sd, v_n, heading=True, dpsi=dpsi)
        self._mode = FusionMode.GNSS_AIDED
        self._milestone("heading")

    def _heading_by_velocity(self, v_gnss: Array) -> float | None:
        """ALIGNING, mounting unknown: the heading correction that turns the coasting INS's velocity
        onto the GNSS one (:func:`odonetd.nav.alignment.heading_offset`), once fast enough and consistent."""
        c = self.cfg.init
        speed = math.hypot(v_gnss[0], v_gnss[1])
        if speed < c.static_speed_mps:
            self._vm_pairs.clear()
            self._vm_last = None
            return None
        self._vm_pairs.append((self._state.v_n[0:2].copy(), np.array(v_gnss[0:2], dtype=float)))
        if speed < c.course_speed_mps or len(self._vm_pairs) < 3:
            return None
        x, y = zip(*self._vm_pairs[-10:])
        dpsi, rms = alignment.heading_offset(np.array(x), np.array(y))
        last, self._vm_last = self._vm_last, dpsi
        if last is None or rms > 0.2 * speed:
            return None
        if abs((dpsi - last + math.pi) % (2 * math.pi) - math.pi) > c.course_consistency_deg * DEG:
            return None
        return dpsi

    def _heading_in_motion(self, fix: GnssFix, v_gnss: Array) -> float | None:
        """ALIGNING, mounting unknown: the heading correction from the in-motion alignment running
        beside the coasting INS (:class:`odonetd.nav.alignment.InMotionAligner`, fed since levelling),
        once it is observable; the INS keeps its own (ZUPT-levelled) tilt."""
        aligner = self._in_motion
        if aligner is None:
            return None
        aligner.add_velocity(fix.t_s, v_gnss, normal_gravity(fix.lat_rad, fix.h_m))
        res = aligner.solve()
        if res is None:
            return None
        R = res[0] @ self._C_bn.T
        return math.atan2(float(R[1, 0]), float(R[0, 0]))
