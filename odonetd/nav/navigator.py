"""The fixed-rate navigation driver that the daemon, the replay and the evaluation all call.

    nav = Navigator(NavConfig(), initial=None)
    nav.add_gnss(fix)                      # queued, applied at its time of validity
    nav.add_speed(t_s, speed_mps, None, "pseudo")
    nav.set_stationary(t_s, True)
    nav.add_imu(t_s, omega_ib_b, f_ib_b)   # propagates one sample and applies what is due
    sol = nav.solution

Measurements are applied at their own time: one that falls between two IMU samples splits the
interval (the IMU sample is interpolated at the measurement time, as KF-GINS does). This module
holds the event queue, the propagation (strapdown :mod:`odonetd.nav.ins`, covariance
:mod:`odonetd.nav.ekf`), the dispatch of each measurement to its aiding source, the closed-loop
feedback, the solution and the state to persist. Each source is a mixin in its own module, as
PX4 EKF2 keeps one file per aid source:

- :mod:`odonetd.nav.initialisation`: levelling, alignment, heading from GNSS (INITIALISING, ALIGNING);
- :mod:`odonetd.nav.aiding.gnss`: fix selection and std, late fixes, glitches, resets to GNSS;
- :mod:`odonetd.nav.aiding.odometer`: the pseudo-odometer (calibration, outage error), a wheel odometer;
- :mod:`odonetd.nav.aiding.standstill`: ZUPT and ZARU, the IMU noise measured at standstills;
- :mod:`odonetd.nav.aiding.nhc`: the non-holonomic constraint;
- :mod:`odonetd.nav.aiding.mounting`: the mounting given, restored, searched from nothing, its status;
- :mod:`odonetd.nav.aiding.gating`: the innovation gate, rejection streaks, soft use, inflation, integrity.

The mixins share the navigator's state (``_state``, ``_ekf``, ``_C_bn``, ``_C_bv``, ``_health``,
``_mode``); each initialises the attributes it owns in its ``_init_*`` method.
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np

from odonetd.gnss.fix import GnssFix
from odonetd.nav import ekf, updates
from odonetd.nav.aiding.gating import Gating
from odonetd.nav.aiding.gnss import GnssAiding
from odonetd.nav.aiding.mounting import MountingEstimation
from odonetd.nav.aiding.nhc import NhcAiding
from odonetd.nav.aiding.odometer import OdometerAiding
from odonetd.nav.aiding.standstill import StandstillAiding
from odonetd.nav.config import NavConfig
from odonetd.nav.earth import ned_to_dllh
from odonetd.nav.ekf import Ekf
from odonetd.nav.health import HealthCounters, NavHealth
from odonetd.nav.initialisation import Initialisation
from odonetd.nav.ins import ImuSample, Increment, NavState, increment, mechanise
from odonetd.nav.persisted import PersistedNavState
from odonetd.nav.rotation import dcm_to_euler, quat_to_dcm_floats, rotvec_to_quat_floats
from odonetd.nav.solution import (FusionMode, MountingStatus, NavSolution, SpeedSolution, SpeedSource, SpeedTrack,
                                  StandstillSource)  # fmt: skip

__all__ = ["FusionMode", "MountingStatus", "NavSolution", "Navigator", "PersistedNavState", "SpeedSolution",
           "SpeedSource", "SpeedTrack", "StandstillSource"]  # fmt: skip

Array = np.ndarray
DEG = math.pi / 180.0


def process_noise(cfg: NavConfig) -> Array:
    """Continuous process noise densities (variance per second) of each error state: white noise
    on velocity and attitude (VRW, ARW), first-order Gauss-Markov biases (``2 sigma^2 / tau``),
    random walks of the odometer scale/offset and of the mounting."""
    imu, m = cfg.imu, cfg.mounting
    q = np.zeros(ekf.N)
    q[ekf.VEL] = (imu.vrw_mps_per_sqrt_h / 60.0) ** 2
    q[ekf.ATT] = (imu.arw_deg_per_sqrt_h * DEG / 60.0) ** 2
    sg = imu.gyro_bias_sd_deg_per_h * DEG / 3600.0
    sa = imu.accel_bias_sd_mg * 9.80665e-3
    q[ekf.BG] = 2.0 * sg * sg / imu.gyro_bias_tau_s
    q[ekf.BA] = 2.0 * sa * sa / imu.accel_bias_tau_s
    q[ekf.ODO_SCALE] = cfg.odometer.scale_rw_per_sqrt_s**2
    q[ekf.ODO_OFFSET] = cfg.odometer.offset_rw_mps_per_sqrt_s**2
    q[ekf.MOUNT] = (m.rw_deg_per_sqrt_h * DEG / 60.0) ** 2
    return q


class Navigator(Initialisation, MountingEstimation, GnssAiding, OdometerAiding, StandstillAiding, NhcAiding, Gating):
    """INS/GNSS/NHC/odometer navigation at the IMU rate (see module docstring)."""

    def __init__(
        self,
        cfg: NavConfig | None = None,
        initial: PersistedNavState | None = None,
        C_bv: Array | None = None,
        mounting_status: MountingStatus | None = None,
    ):
        self.cfg = cfg = cfg or NavConfig()
        self._health = HealthCounters()
        self._average = cfg.imu.sample_convention == "average"
        self._init_gnss(cfg)
        self._init_gating(cfg)
        self._init_alignment(cfg, initial)
        self._init_mounting(cfg, initial)
        self._init_odometer(cfg, initial)
        self._init_standstill(cfg)
        self._init_nhc()
        self._q = process_noise(cfg)
        self._held_cache: dict[tuple[bool, bool, bool, bool], tuple[Array, Array]] = {}

        self._mode = FusionMode.INITIALISING
        self._state: NavState | None = None
        self._ekf: Ekf | None = None
        self._milestones: dict[str, float] = {}  # first time levelled, heading, mounting coarse and fine
        self._imu_prev: ImuSample | None = None
        self._inc_prev = Increment.zero()
        self._C_bn = np.eye(3)
        self._omega_corr = np.zeros(3)  # the bias-compensated gyro rate of the latest sample
        self._events: list[tuple[float, int, str, Any]] = []  # (t, seq, kind, payload), a heap
        self._seq = 0
        self._steps = 0
        self.fixes_applied = 0  # GNSS fixes the IMU has reached (applied or refused): the core's sign of a heavy sample
        self._track_mps = 0.0  # see speed_track
        self._track_epoch = 0
        if C_bv is not None:  # a mounting given (an estimator's) replaces the config's and the restored one
            self.set_mounting(C_bv, mounting_status or "coarse")
        elif cfg.mounting.search and self._mount_src_status == "none":
            self._start_search()

    def add_imu(self, t_s: float, omega_ib_b, f_ib_b) -> None:
        """One IMU sample (rad/s, m/s^2, body axes). Propagates and applies the measurements due."""
        t_s = float(t_s)
        w = (float(omega_ib_b[0]), float(omega_ib_b[1]), float(omega_ib_b[2]))
        f = (float(f_ib_b[0]), float(f_ib_b[1]), float(f_ib_b[2]))
        if not (math.isfinite(t_s) and math.isfinite(w[0] + w[1] + w[2] + f[0] + f[1] + f[2])):  # a nan or an inf in the sum
            self._health.count("imu_bad")
            return
        prev = self._imu_prev
        if prev is not None and t_s <= prev.t_s:
            self._health.count("imu_out_of_order")
            return
        sample = ImuSample(t_s, w, f)
        if self._state is None:
            self._imu_prev = sample
            self._initialise(sample)
            return
        if t_s - prev.t_s > self.cfg.imu.max_gap_s:
            self._health.count("imu_gaps")
            self._bridge_gap(sample)
        else:
            self._advance(sample)
        if self._mode is FusionMode.ALIGNING and self._in_motion is not None:
            st = self._state
            w, f = sample.omega_ib_b, sample.f_ib_b
            self._in_motion.add_imu(sample.t_s, np.array((w[0] - st.b_g[0], w[1] - st.b_g[1], w[2] - st.b_g[2])),
                                    np.array((f[0] - st.b_a[0], f[1] - st.b_a[1], f[2] - st.b_a[2])))  # fmt: skip
        self._sample_updates(sample)

    def add_gnss(self, fix: GnssFix) -> None:
        """A GNSS fix at its time of validity (queued; applied when the IMU reaches that time)."""
        if not (math.isfinite(fix.t_s) and math.isfinite(fix.lat_rad) and math.isfinite(fix.lon_rad) and math.isfinite(fix.h_m)):
            self._health.count("gnss_bad")
            return
        self._push(fix.t_s, "gnss", fix)

    def add_speed(self, t_s: float, speed_mps: float, sigma_mps: float | None, source: SpeedSource,
                  samples: int = 1) -> None:  # fmt: skip
        """A forward speed of the wheel point: the learned ``"pseudo"`` odometer, a real ``"wheel"`` one,
        or the ``"wheel_line"`` (:mod:`odonetd.speed.wheel_line`; applied as a wheel odometer).

        ``sigma_mps`` None takes the configured default for the source (required for wheel_line).
        ``samples``: the IMU samples the speed stands for (the network's ``speed.network_stride``):
        it is applied as that many measurements of the same value, each with ``sigma_mps``
        (variance ``sigma^2 / samples``), and gated as one.
        """
        if source not in ("pseudo", "wheel", "wheel_line"):
            raise ValueError(f"add_speed: source {source!r} is not 'pseudo', 'wheel' or 'wheel_line'")
        if sigma_mps is None:
            if source == "wheel_line":
                raise ValueError("add_speed: a wheel_line speed needs its sigma_mps")
            sigma_mps = self.cfg.odometer.pseudo_sigma_mps if source == "pseudo" else self.cfg.odometer.wheel_sigma_mps
        if not (math.isfinite(t_s) and math.isfinite(speed_mps) and math.isfinite(sigma_mps) and sigma_mps > 0):
            self._health.count("speed_bad")
            return
        if not (isinstance(samples, int) and samples >= 1):
            raise ValueError(f"add_speed: samples {samples!r} is not an integer >= 1")
        self._push(float(t_s), "speed", (float(speed_mps), float(sigma_mps), source, samples))

    def set_stationary(self, t_s: float, stationary: bool, source: StandstillSource = "detector") -> None:
        """From a zero-velocity detector: ZUPT and ZARU are applied while stationary. ``source``
        ``"pseudo"`` says the flag is the network's own (its zero-velocity output): it is then not
        used while GNSS measures the car moving, nor where the network is refused in an outage
        (:meth:`_standstill_in_use`); ``"imu"`` the box's IMU-only detector
        (:mod:`odonetd.nav.standstill_detector`), not used while GNSS measures the car moving."""
        if source not in ("detector", "pseudo", "imu"):
            raise ValueError(f"set_stationary: source {source!r} is not 'detector', 'pseudo' or 'imu'")
        self._push(float(t_s), "stationary", (bool(stationary), source))

    def set_mounting(self, C_bv: Array, status: MountingStatus, sd_rad: tuple[float, float] | None = None) -> None:
        """Replace the mounting estimate (e.g. from :mod:`odonetlab.nav.mounting`) and its status."""
        C_bv = np.asarray(C_bv, dtype=float)
        if C_bv.shape != (3, 3) or not np.allclose(C_bv @ C_bv.T, np.eye(3), atol=1e-6) or np.linalg.det(C_bv) < 0:
            raise ValueError(f"set_mounting: C_bv is not a rotation matrix: {C_bv.tolist()}")
        if status not in ("none", "coarse", "fine"):
            raise ValueError(f"set_mounting: status {status!r} is not none/coarse/fine")
        self._C_bv = C_bv.copy()
        self._mount_src_status = status
        self._mount_sd0 = sd_rad
        if status != "none":
            self._search = self._in_motion = None
        if self._ekf is not None:
            sd = self._mount_init_sd()
            self._ekf.reset_block(ekf.MOUNT, np.array(sd) ** 2)

    # ---------------------------------------------------------------------------------- outputs

    @property
    def mode(self) -> FusionMode:
        return self._mode

    @property
    def forward_axis_known(self) -> bool:
        """The vehicle's forward axis in the body frame is known (configured, restored or found by
        the search of :mod:`odonetd.nav.mount_search`): the network's input is in vehicle axes."""
        return self._search is None

    @property
    def network_refused(self) -> bool:
        """The network (speed and standstill flag) is not used in this outage
        (``odometer.outage_refuse_above_mps``, ``odometer.outage_refuse_unverified``): the standstill
        is then the IMU-only detector's, as before the forward axis is known."""
        oe = self._outage_err
        return oe is not None and oe.refused

    @property
    def C_bv(self) -> Array:
        return self._C_bv.copy()

    @property
    def C_bv_rows(self) -> list[list[float]]:
        """:attr:`C_bv` as nested Python lists (the per-sample paths work on floats)."""
        return self._C_bv.tolist()

    @property
    def health(self) -> NavHealth:
        if self._ekf is not None:
            self._health.counters["covariance_repairs"] = self._ekf.repairs
        return self._health.snapshot()

    @property
    def milestones(self) -> dict[str, float]:
        """Times (s, the IMU's time base) the box first got there from nothing: ``level``, ``heading``,
        ``mounting_coarse`` (the rotation found or given), ``mounting_fine``."""
        return dict(self._milestones)

    @property
    def covariance(self) -> Array | None:
        return None if self._ekf is None else self._ekf.P_lagged.copy()

    @property
    def state(self) -> NavState | None:
        return self._state

    @property
    def solution(self) -> NavSolution | None:
        """The current solution (None while initialising)."""
        st = self._state
        if st is None:
            return None
        P = self._ekf.P_lagged
        C_bn = self._C_bn
        sd = np.sqrt(np.maximum(P.diagonal(), 0.0))
        offset, outage_err = self._learned_offset(sd)
        speed, speed_sd = self._speed_and_sd()
        c_bn = C_bn.tolist()
        c_bv = self._C_bv.tolist()
        # C_bn C_bv^T: the vehicle frame's attitude
        c_vn = [[a[0] * b[0] + a[1] * b[1] + a[2] * b[2] for b in c_bv] for a in c_bn]
        return NavSolution(
            t_s=st.t_s,
            mode=self._mode,
            initialised=self._mode in (FusionMode.GNSS_AIDED, FusionMode.DEAD_RECKONING),
            llh=st.llh.copy(),
            v_n=st.v_n.copy(),
            C_bn=C_bn.copy(),
            euler_rad=_euler(c_bn),
            vehicle_euler_rad=_euler(c_vn),
            position_sd_m=sd[ekf.POS],
            velocity_sd_mps=sd[ekf.VEL],
            attitude_sd_rad=sd[ekf.ATT],
            gyro_bias_rad_s=st.b_g.copy(),
            accel_bias_mps2=st.b_a.copy(),
            speed_mps=speed,
            speed_sd_mps=speed_sd,
            mounting_euler_rad=_euler(c_bv),
            mounting_sd_rad=sd[ekf.MOUNT].copy(),
            mounting_status=self._mounting_status(sd),
            odo_scale=self._odo_scale,
            odo_scale_sd=float(sd[ekf.ODO_SCALE]),
            odo_offset_mps=offset,
            odo_offset_sd_mps=float(sd[ekf.ODO_OFFSET]),
            time_since_gnss_s=st.t_s - self._t_last_gnss,
            stationary=self._standstill_in_use(),  # the switch in use
            integrity=self._integrity.level if self._integrity is not None else "ok",
            outage_speed_error_mps=outage_err,
        )

    @property
    def speed_solution(self) -> SpeedSolution | None:
        """The speed, its std and the flags of :attr:`solution`, without the rest of it (None while
        initialising)."""
        st = self._state
        if st is None:
            return None
        speed, speed_sd = self._speed_and_sd()
        return SpeedSolution(
            st.t_s,
            self._mode in (FusionMode.GNSS_AIDED, FusionMode.DEAD_RECKONING),
            speed,
            speed_sd,
            st.t_s - self._t_last_gnss,
            self._standstill_in_use(),
            self._integrity.level if self._integrity is not None else "ok",
        )

    def _speed_and_sd(self) -> tuple[float, float]:
        """The forward speed of the wheel point and its std (the ground speed while the forward axis
        is searched)."""
        st = self._state
        P = self._ekf.P_lagged
        if self._search is not None:  # forward axis not known yet: the ground speed, taken as forward
            return float(np.linalg.norm(st.v_n)), float(np.sqrt(max(np.trace(P[ekf.VEL, ekf.VEL]), 0.0)))
        speed, h0 = updates.wheel_forward_speed(st.v_n, self._C_bn, self._C_bv, self._omega_corr, self._lever_wheel)
        return speed, float(math.sqrt(max(h0 @ P @ h0, 0.0)))

    def speed_track(self) -> SpeedTrack | None:
        """The filter's forward speed and its track (None until aligned).

        The track starts at the forward speed when the filter starts and changes only by what each
        mechanisation step does to the forward speed; the updates' feedback and the resets are left
        out, so over tens of seconds it follows the true speed's shape up to a slowly drifting offset.
        (IMU point, no lever-arm term: the wheel line measures the body's forward speed.)
        """
        if self._mode not in (FusionMode.GNSS_AIDED, FusionMode.DEAD_RECKONING):
            return None
        fused = self._forward_speed(self._state.v_n, self._C_bn)
        return SpeedTrack(self._track_epoch, self._track_mps, fused, self._gnss_recent())

    @property
    def imu_noise(self) -> tuple[float, float]:
        """(ARW deg/sqrt(h), VRW m/s/sqrt(h)) in use: the configured ones or the larger measured in the car."""
        return self._arw_vrw

    def persisted(self) -> PersistedNavState:
        """Biases, mounting and pseudo-odometer calibration to restore at the next start."""
        if self._state is None:
            sd_m = self._mount_init_sd()
            return PersistedNavState(
                tuple(self._b_g0.tolist()), tuple(self._b_a0.tolist()), self._sd_bg0, self._sd_ba0,
                tuple(dcm_to_euler(self._C_bv).tolist()), self._mount_src_status, tuple(sd_m),
                self._odo_scale, self._odo_sd0[0], self._odo_offset, self._odo_sd0[1],
            )  # fmt: skip
        sd = np.sqrt(np.maximum(np.diag(self._ekf.P_lagged), 0.0))
        offset, _ = self._learned_offset(sd)
        return PersistedNavState(
            gyro_bias_rad_s=tuple(self._state.b_g.tolist()),
            accel_bias_mps2=tuple(self._state.b_a.tolist()),
            gyro_bias_sd_rad_s=float(sd[ekf.BG].max()),
            accel_bias_sd_mps2=float(sd[ekf.BA].max()),
            mounting_euler_rad=tuple(dcm_to_euler(self._C_bv).tolist()),
            mounting_status=self._mounting_status(sd),
            mounting_sd_rad=(float(sd[ekf.MOUNT_PITCH]), float(sd[ekf.MOUNT_YAW])),
            odo_scale=self._odo_scale,
            odo_scale_sd=float(sd[ekf.ODO_SCALE]),
            odo_offset_mps=offset,
            odo_offset_sd_mps=float(sd[ekf.ODO_OFFSET]),
        )

    # ------------------------------------------------------------------------------- internals

    def _forward_speed(self, v_n: Array, C_bn: Array) -> float:
        """v_n along the vehicle's forward axis (C_bn C_bv^T e_x)."""
        return _along_axis(v_n.tolist(), C_bn.tolist(), self._C_bv[0].tolist())

    def _push(self, t_s: float, kind: str, payload: Any) -> None:
        self._seq += 1
        heapq.heappush(self._events, (t_s, self._seq, kind, payload))

    def _milestone(self, name: str) -> None:
        if name not in self._milestones and self._state is not None:
            self._milestones[name] = self._state.t_s

    def _held(self) -> tuple[Array, Array]:
        """(held mask, process-noise densities) for the current situation (cached)."""
        gnss_recent = self._gnss_recent()
        aligning = self._mode is FusionMode.ALIGNING
        key = (gnss_recent, aligning, self.cfg.mounting.online, self._outage_err is not None)
        hit = self._held_cache.get(key)
        if hit is None:
            held = np.zeros(ekf.N, dtype=bool)
            if not gnss_recent:
                held[ekf.CALIB] = True
                if self._outage_err is not None:
                    held[ekf.ODO_OFFSET] = False  # the outage error (its dynamics in _outage_error_update)
            if not self.cfg.mounting.online:
                held[ekf.MOUNT] = True
            if aligning:
                held[ekf.HEADING] = True
            q = self._q.copy()
            q[ekf.CALIB][held[ekf.CALIB]] = 0.0
            hit = (held if held.any() else None, q)
            self._held_cache[key] = hit
        return hit

    # --- propagation

    def _advance(self, sample: ImuSample) -> None:
        """Propagate to ``sample``, applying every queued measurement due on the way."""
        ev = self._events
        tol = 1e-6
        while ev and ev[0][0] <= sample.t_s + tol:
            t_e, _, kind, payload = heapq.heappop(ev)
            if t_e > self._imu_prev.t_s + tol and t_e < sample.t_s - tol:
                if self._average:  # the interval's mean holds over both parts
                    self._step(ImuSample(t_e, sample.omega_ib_b, sample.f_ib_b))
                else:
                    self._step(self._imu_prev.interpolate(sample, t_e))
            elif t_e >= sample.t_s - tol and self._imu_prev.t_s < sample.t_s:
                self._step(sample)
            self._apply_event(kind, t_e, payload)
        if self._imu_prev.t_s < sample.t_s:
            self._step(sample)

    def _step(self, to: ImuSample) -> None:
        st = self._state
        prev = self._imu_prev
        inc = increment(prev, to, st.b_g, st.b_a, self._average)
        dt = inc.dt_s
        f_b = (inc.dvel[0] / dt, inc.dvel[1] / dt, inc.dvel[2] / dt)
        _, q = self._held()
        self._ekf.predict(float(st.llh[0]), float(st.llh[2]), st.v_n, self._C_bn, f_b, dt, q)
        new = mechanise(st, self._inc_prev, inc, to.t_s)
        self._record_displacement(st, new)
        C_bn_new = quat_to_dcm_floats(new.q_bn.tolist())
        fwd = self._C_bv[0].tolist()  # the vehicle's forward axis in the body frame
        self._track_mps += _along_axis(new.v_n.tolist(), C_bn_new, fwd) - _along_axis(st.v_n.tolist(), self._C_bn.tolist(), fwd)
        C_bn_new = np.array(C_bn_new)
        self._state = new
        self._inc_prev = inc
        self._imu_prev = to
        self._C_bn = C_bn_new
        self._steps += 1

    def _bridge_gap(self, sample: ImuSample) -> None:
        """A gap too long to integrate: hold the solution, grow the covariance by what the vehicle may
        have done meanwhile (moved, sped up, turned), restart increments."""
        dt = sample.t_s - self._imu_prev.t_s
        while self._events and self._events[0][0] <= sample.t_s:
            t_e, _, kind, payload = heapq.heappop(self._events)
            self._apply_event(kind, t_e, payload)
        _, q = self._held()
        var = q * dt
        var[ekf.POS] = (self._state.v_n ** 2 + 1.0) * dt * dt
        var[ekf.VEL_H] += (self.cfg.imu.gap_accel_mps2 * dt) ** 2  # the car braked or sped up unseen
        rate_level, rate_heading = self.cfg.imu.gap_rate_deg_per_s
        var[ekf.LEVEL] += (rate_level * DEG * dt) ** 2  # ... pitched or rolled
        var[ekf.HEADING] += (rate_heading * DEG * dt) ** 2  # ... and turned
        self._ekf.add_noise(var)
        d_ned = self._state.v_n * dt
        self._state = self._state.replace(t_s=sample.t_s, llh=self._state.llh + ned_to_dllh(self._state.llh, d_ned))
        self._disp = self._disp + d_ned  # late fixes are compared through the displacement history
        self._disp_hist.append((sample.t_s, self._history_entry(self._state.v_n)))
        # the innovation may step across a bridged gap: that is the bridge's prediction, not a GNSS glitch
        self._gnss_prev = None
        self._imu_prev = sample
        self._inc_prev = Increment.zero()

    # --- measurements

    def _apply_event(self, kind: str, t_e: float, payload: Any) -> None:
        if kind == "gnss":
            self.fixes_applied += 1
            self._gnss(payload)
        elif kind == "speed":
            speed, sigma, source, samples = payload
            if self._state.t_s - t_e > self.cfg.odometer.max_age_s:
                self._health.count("speed_too_late")
                return
            self._speed(speed, sigma, source, samples)
        elif kind == "stationary":
            self._set_stationary_flag(*payload)

    def _sample_updates(self, sample: ImuSample) -> None:
        """The updates of every IMU sample: ZUPT/ZARU at a standstill, else NHC when due; the mode
        after the GNSS timeout; the mounting-fine milestone."""
        st = self._state
        w = sample.omega_ib_b
        bg = st.b_g
        self._omega_corr = np.array((w[0] - bg[0], w[1] - bg[1], w[2] - bg[2]))
        t = st.t_s
        cfg = self.cfg
        standstill = self._standstill_in_use()
        self._standstill_edges(standstill)
        if standstill and cfg.zupt.enabled:
            self._standstill_updates(sample)
        elif self._nhc_due(t):
            self._nhc_update(t)
        if self._mode is FusionMode.GNSS_AIDED and t - self._t_last_gnss > cfg.gnss.timeout_s:
            self._mode = FusionMode.DEAD_RECKONING
            if self._search is not None:
                self._search_at_gnss_loss()
        if self._steps % 50 == 0 and "mounting_fine" not in self._milestones and self._search is None:
            if self._mounting_status(np.sqrt(np.maximum(np.diag(self._ekf.P_lagged), 0.0))) == "fine":
                self._milestone("mounting_fine")

    def _feedback(self, dx: Array) -> None:
        self._state = st = ekf.correct(self._state, dx)
        self._C_bn = np.array(quat_to_dcm_floats(st.q_bn.tolist()))
        d_scale, d_offset, d_pitch, d_yaw = dx[ekf.CALIB].tolist()
        self._odo_scale -= d_scale
        self._odo_offset -= d_offset
        if d_pitch != 0.0 or d_yaw != 0.0:  # C_bv_hat = (I - [mu x]) C_bv (ekf docstring)
            self._C_bv = np.array(quat_to_dcm_floats(rotvec_to_quat_floats(0.0, d_pitch, d_yaw))) @ self._C_bv


def _euler(C) -> Array:
    """(roll, pitch, yaw) of a rotation matrix given as nested Python sequences (as
    :func:`odonetd.nav.rotation.dcm_to_euler`, on floats)."""
    return np.array((math.atan2(C[2][1], C[2][2]), math.atan2(-C[2][0], math.hypot(C[2][1], C[2][2])),
                     math.atan2(C[1][0], C[0][0])))


def _along_axis(v_n, C_bn, fwd_b) -> float:
    """``v_n`` along the body axis ``fwd_b`` (``(C_bn fwd_b) . v_n``), on Python sequences."""
    c0, c1, c2 = C_bn
    f0, f1, f2 = fwd_b
    return ((c0[0] * f0 + c0[1] * f1 + c0[2] * f2) * v_n[0] + (c1[0] * f0 + c1[1] * f1 + c1[2] * f2) * v_n[1]
            + (c2[0] * f0 + c2[1] * f1 + c2[2] * f2) * v_n[2])
