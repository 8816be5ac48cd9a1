"""The fixed-rate navigation driver that the daemon, the replay and the evaluation all call.

    nav = Navigator(NavConfig(), initial=None)
    nav.add_gnss(fix)                      # queued, applied at its time of validity
    nav.add_speed(t_s, speed_mps, None, "pseudo")
    nav.set_stationary(t_s, True)
    nav.add_imu(t_s, omega_ib_b, f_ib_b)   # propagates one sample and applies what is due
    sol = nav.solution

Measurements are applied at their own time: one that falls between two IMU samples splits the
interval (the IMU sample is interpolated at the measurement time, as KF-GINS does). A GNSS fix that
arrives after the IMU has passed its time (receiver latency) is still applied at its time of
validity: the position it is compared with is the current estimate less the mechanisation's
displacement since the fix time, and its Jacobian maps the velocity error over that interval.

Initialisation (Groves 2013, 5.6; "aligning" = levelled, heading unknown):
- stationary (external flag, or GNSS speed below ``init.static_speed_mps``, and a quiet IMU):
  roll and pitch from the mean specific force, the gyro bias from the mean rate; the INS then runs
  with ZUPT/ZARU/NHC and GNSS positions while the heading is held; once GNSS shows a consistent
  course above ``init.course_speed_mps``, the heading is set so that the vehicle's forward axis
  (through C_bv) points along it, and the velocity is set from GNSS;
- already moving: TRIAD alignment from the mean specific force against the GNSS acceleration minus
  gravity, and the vehicle's forward axis against the GNSS velocity direction.
Where the fixes carry no velocity (WID drives) it is derived from positions ``init.course_baseline_s``
apart.

The learned pseudo-odometer (``speed = (1 + s) v + o`` with scale and offset states): while fixes come
in, only s and o are corrected by it (a consider update: GNSS carries the velocity); in an outage
the speed is used with the network's own error as a first-order Gauss-Markov state riding in the
offset state (:meth:`Navigator._outage_error_update`), started at zero when the fixes stop, with
o (and s, where ``odometer.pseudo_calibration_in_outages`` applies them) kept aside and restored.
"""

from __future__ import annotations

import dataclasses
import enum
import heapq
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from odonetd.gnss.fix import FixType, GnssFix
from odonetd.nav import alignment, ekf, updates
from odonetd.nav.imu_noise import StandstillNoise
from odonetd.nav.mount_search import ForwardAxisSearch, axes_to_dcm
from odonetd.nav.config import NavConfig
from odonetd.nav.earth import ned_to_dllh, normal_gravity, omega_ie_n, radii
from odonetd.nav.ekf import Ekf
from odonetd.nav.health import HealthCounters, NavHealth
from odonetd.nav.integrity import IntegrityLevel, IntegrityMonitor
from odonetd.nav.odo_calibration import CalibrationCheck
from odonetd.nav.ins import ImuSample, Increment, NavState, increment, mechanise
from odonetd.nav.rotation import dcm_to_euler, dcm_to_quat, euler_to_dcm, quat_to_dcm, quat_to_dcm_floats, rotvec_to_quat_floats

Array = np.ndarray
DEG = math.pi / 180.0
MountingStatus = Literal["none", "coarse", "fine"]
SpeedSource = Literal["pseudo", "wheel", "wheel_line"]

_FIX_NAMES = {
    "none": FixType.NONE,
    "dead_reckoning": FixType.DEAD_RECKONING,
    "single": FixType.SINGLE,
    "dgnss": FixType.DGNSS,
    "rtk_float": FixType.RTK_FLOAT,
    "rtk_fixed": FixType.RTK_FIXED,
}


class FusionMode(str, enum.Enum):
    INITIALISING = "initialising"  # no attitude yet
    ALIGNING = "aligning"  # levelled, heading not yet known
    GNSS_AIDED = "gnss_aided"  # a GNSS fix used within gnss.timeout_s
    DEAD_RECKONING = "dead_reckoning"  # aligned, no GNSS used for longer


@dataclass(frozen=True)
class NavSolution:
    t_s: float
    mode: FusionMode
    initialised: bool  # attitude including heading known
    llh: Array  # lat rad, lon rad, h m (IMU position)
    v_n: Array  # NED m/s (IMU)
    C_bn: Array
    euler_rad: Array  # body (roll, pitch, yaw)
    vehicle_euler_rad: Array  # vehicle frame (roll, pitch, yaw) = euler of C_bn C_bv^T
    position_sd_m: Array  # NED
    velocity_sd_mps: Array
    attitude_sd_rad: Array
    gyro_bias_rad_s: Array
    accel_bias_mps2: Array
    speed_mps: float  # forward speed of the wheel measurement point
    speed_sd_mps: float
    mounting_euler_rad: Array  # C_bv as (roll, pitch, yaw)
    mounting_sd_rad: Array  # (pitch, yaw) stds of the online estimate
    mounting_status: MountingStatus
    odo_scale: float
    odo_scale_sd: float
    odo_offset_mps: float  # the offset learned with GNSS (held in an outage)
    odo_offset_sd_mps: float
    time_since_gnss_s: float  # since the last fix used (inf if none)
    stationary: bool
    # the network's own error estimated in a GNSS outage (odometer.outage_error_tau_s), 0 otherwise
    outage_speed_error_mps: float = 0.0
    # consistency monitor (odonetd.nav.integrity): "inconsistent" = the covariance does not cover
    # the real error (speed to be flagged degraded), "failed" = grossly so (speed not to be used)
    integrity: IntegrityLevel = "ok"


@dataclass(frozen=True)
class SpeedTrack:
    """The forward speed as the wheel line needs it (:meth:`Navigator.speed_track`)."""

    epoch: int  # changes when the filter restarts (the track then restarts too)
    track_mps: float  # the forward speed changed only by the mechanisation: the filter's corrections left out
    fused_mps: float  # the filter's forward speed
    gnss_aided: bool  # fixes are being used (fused_mps is then good enough to learn from)


@dataclass(frozen=True, slots=True)
class SpeedSolution:
    """The part of :class:`NavSolution` a speed frame needs (:attr:`Navigator.speed_solution`)."""

    t_s: float
    initialised: bool
    speed_mps: float  # forward speed of the wheel measurement point
    speed_sd_mps: float
    time_since_gnss_s: float
    stationary: bool
    integrity: IntegrityLevel = "ok"


@dataclass
class _OutageError:
    """The network's error in a GNSS outage (:meth:`Navigator._outage_error_update`): where it stands
    and what the offset state held when the fixes stopped."""

    t_s: float  # time of its last Gauss-Markov step
    calib_offset_mps: float  # the learned offset and its variance, restored when fixes return
    calib_var: float
    applied: bool  # the learned scale/offset are applied in this outage (then e decays to that offset)
    sd_mps: float  # steady-state std of e in this outage
    refused: bool = False  # the network is not used in this outage (odometer.outage_refuse_above_mps)

    @property
    def mean_mps(self) -> float:
        return self.calib_offset_mps if self.applied else 0.0


@dataclass(frozen=True)
class PersistedNavState:
    """What is worth keeping across restarts: biases, mounting, pseudo-odometer calibration."""

    gyro_bias_rad_s: tuple[float, float, float]
    accel_bias_mps2: tuple[float, float, float]
    gyro_bias_sd_rad_s: float
    accel_bias_sd_mps2: float
    mounting_euler_rad: tuple[float, float, float]
    mounting_status: MountingStatus
    mounting_sd_rad: tuple[float, float]
    odo_scale: float
    odo_scale_sd: float
    odo_offset_mps: float
    odo_offset_sd_mps: float
    # the wheel line's k (odonetd.speed.wheel_line; kept by the core, not used by the navigator); 0 = not learned.
    # Optional in the file: a state saved before it existed loads with 0
    wheel_line_k_hz_per_mps: float = 0.0
    # and its weights of gx gy gz ax ay az (sum 1); () = not learned. Optional in the file too
    wheel_line_channel_weights: tuple[float, ...] = ()

    VERSION = 1

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"version": self.VERSION}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            d[k] = list(v) if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: Any, source: str = "<persisted>") -> "PersistedNavState":
        if not isinstance(d, dict):
            raise ValueError(f"{source}: persisted navigation state is not a mapping")
        if d.get("version") != cls.VERSION:
            raise ValueError(f"{source}: field 'version' is {d.get('version')!r}, expected {cls.VERSION}")
        kw: dict[str, Any] = {}
        for k, f in cls.__dataclass_fields__.items():
            if k not in d:
                if f.default is not dataclasses.MISSING:
                    continue
                raise ValueError(f"{source}: field '{k}' is missing")
            v = d[k]
            if k == "mounting_status":
                if v not in ("none", "coarse", "fine"):
                    raise ValueError(f"{source}: field '{k}' is {v!r}, not none/coarse/fine")
                kw[k] = v
                continue
            n = {"gyro_bias_rad_s": 3, "accel_bias_mps2": 3, "mounting_euler_rad": 3, "mounting_sd_rad": 2,
                 "wheel_line_channel_weights": 6}.get(k)  # fmt: skip
            vals = v if n else [v]
            if k == "wheel_line_channel_weights" and isinstance(v, (list, tuple)) and len(v) == 0:
                kw[k] = ()
                continue
            if not isinstance(vals, (list, tuple)) or len(vals) != (n or 1):
                raise ValueError(f"{source}: field '{k}' is {v!r}, expected {n or 1} number(s)")
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise ValueError(f"{source}: field '{k}' is {v!r}, not finite numbers")
            if k.endswith("_sd") or "_sd_" in k or k.startswith("wheel_line_"):
                if any(x < 0 for x in vals):
                    raise ValueError(f"{source}: field '{k}' is {v!r}, it cannot be negative")
            if k == "wheel_line_channel_weights" and sum(vals) <= 0:
                raise ValueError(f"{source}: field '{k}' is {v!r}, its sum must be positive")
            kw[k] = tuple(float(x) for x in vals) if n else float(v)
        return cls(**kw)


class Navigator:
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
        self._integrity = IntegrityMonitor(cfg.integrity) if cfg.integrity.enabled else None
        self._integrity_failed = False
        self._last_nis: Array | None = None
        self._average = cfg.imu.sample_convention == "average"
        self._gate = cfg.gating.nis_threshold
        self._gate_gnss = cfg.gating.gnss_nis_threshold
        self._allowed_fix = set()
        for name in cfg.gnss.fix_types:
            if name not in _FIX_NAMES:
                raise ValueError(f"NavConfig gnss.fix_types: {name!r} is not one of {', '.join(_FIX_NAMES)}")
            self._allowed_fix.add(_FIX_NAMES[name])
        self._lever_gnss = np.array(cfg.lever_arms.gnss_antenna_v_m, dtype=float)
        self._lever_wheel = np.array(cfg.lever_arms.wheel_point_v_m, dtype=float)

        # estimates kept outside the INS state
        m = cfg.mounting
        self._C_bv = axes_to_dcm(m.axes) if m.axes else euler_to_dcm(np.radians(m.euler_deg))
        self._C_bv_prior = self._C_bv.copy() if m.axes else None  # checked against the rotation found
        self._mount_src_status: MountingStatus = m.status
        self._odo_scale = 0.0
        self._odo_offset = 0.0
        self._outage_err: _OutageError | None = None  # the network's error in an outage (odometer.outage_error_*)
        self._b_g0 = np.radians(np.array(cfg.init.gyro_bias_deg_per_s, dtype=float))
        self._b_a0 = np.array(cfg.init.accel_bias_mps2, dtype=float)
        imu = cfg.imu
        self._sd_bg_prior = imu.gyro_bias_init_sd_deg_per_s * DEG  # a bias nobody measured (config)
        self._sd_bg0 = self._sd_bg_prior
        self._sd_ba0 = imu.accel_bias_init_sd_mps2
        self._bias_restored = False
        self._mount_sd0 = tuple(float(v) * DEG for v in m.sd_deg) if min(m.sd_deg) > 0.0 else None
        self._odo_sd0 = (cfg.odometer.scale_init_sd, cfg.odometer.offset_init_sd_mps)
        if initial is not None:
            self._b_g0 = np.array(initial.gyro_bias_rad_s)
            self._b_a0 = np.array(initial.accel_bias_mps2)
            gm_g = imu.gyro_bias_sd_deg_per_h * DEG / 3600.0
            gm_a = imu.accel_bias_sd_mg * 9.80665e-3
            self._sd_bg0 = min(self._sd_bg0, max(2.0 * initial.gyro_bias_sd_rad_s, gm_g, 1e-5))
            self._sd_ba0 = min(self._sd_ba0, max(2.0 * initial.accel_bias_sd_mps2, gm_a, 1e-4))
            self._bias_restored = True
            self._C_bv = euler_to_dcm(np.array(initial.mounting_euler_rad))
            self._mount_src_status = initial.mounting_status
            self._mount_sd0 = tuple(max(s, 1e-4) for s in initial.mounting_sd_rad)
            self._odo_scale = initial.odo_scale
            self._odo_offset = initial.odo_offset_mps
            self._odo_sd0 = (max(initial.odo_scale_sd, 1e-4), max(initial.odo_offset_sd_mps, 1e-3))

        # continuous process noise densities (var/s) per error state
        q = np.zeros(ekf.N)
        q[3:6] = (imu.vrw_mps_per_sqrt_h / 60.0) ** 2
        q[6:9] = (imu.arw_deg_per_sqrt_h * DEG / 60.0) ** 2
        sg = imu.gyro_bias_sd_deg_per_h * DEG / 3600.0
        sa = imu.accel_bias_sd_mg * 9.80665e-3
        q[9:12] = 2.0 * sg * sg / imu.gyro_bias_tau_s
        q[12:15] = 2.0 * sa * sa / imu.accel_bias_tau_s
        q[15] = cfg.odometer.scale_rw_per_sqrt_s**2
        q[16] = cfg.odometer.offset_rw_mps_per_sqrt_s**2
        q[17:19] = (m.rw_deg_per_sqrt_h * DEG / 60.0) ** 2
        self._q = q
        # the noise measured in the car at standstills raises q's random walks where it is larger (imu_noise.py)
        self._noise = StandstillNoise() if imu.measure_in_vehicle else None
        self._arw_vrw = (imu.arw_deg_per_sqrt_h, imu.vrw_mps_per_sqrt_h)
        self._held_cache: dict[tuple[bool, bool, bool, bool], tuple[Array, Array]] = {}
        self._calib_only = np.ones(ekf.N, dtype=bool)  # held mask of the consider update: all but s, o
        self._calib_only[[ekf.ODO_SCALE, ekf.ODO_OFFSET]] = False
        self._soft_after = cfg.gating.soft_after
        self._inflate_kinds = frozenset(cfg.gating.inflate_kinds)
        self._inflate_at_once = frozenset(cfg.gating.inflate_at_once_kinds)
        self._streaks: dict[str, Array] = {}  # consecutive rejections per update kind and component
        self._last_dx: Array | None = None
        self._gnss_prev: tuple[float, Array] | None = None  # (t, a-posteriori innovation) of the last fix
        self._gnss_glitch = False  # fixes are left out until the innovation is back in the gate
        self._gnss_glitch_t = -math.inf

        self._mode = FusionMode.INITIALISING
        self._state: NavState | None = None
        self._ekf: Ekf | None = None
        # the mounting from nothing (odonetd.nav.mount_search): while it runs, NHC and the odometers wait
        self._search: ForwardAxisSearch | None = None
        self._in_motion: alignment.InMotionAligner | None = None
        self._vm_pairs: list[tuple[Array, Array]] = []  # (INS, GNSS) horizontal velocity while coasting to the heading
        self._vm_last: float | None = None  # the previous velocity-matching heading estimate
        self._mount_found = False
        self._milestones: dict[str, float] = {}  # first time levelled, heading, mounting coarse and fine
        if C_bv is not None:  # a mounting given (an estimator's) replaces the config's and the restored one
            self.set_mounting(C_bv, mounting_status or "coarse")
        elif m.search and self._mount_src_status == "none":
            self._start_search()
        self._imu_prev: ImuSample | None = None
        self._inc_prev = Increment.zero()
        self._C_bn = np.eye(3)
        self._omega_corr = np.zeros(3)
        self._events: list[tuple[float, int, str, Any]] = []
        self._seq = 0
        self._stationary: bool | None = None
        self._t_last_gnss = -math.inf
        self._t_last_fix_ok = -math.inf  # last fix that could be used (see _gnss_arriving)
        self._t_last_nhc = -math.inf
        oc = self.cfg.odometer
        self._calib_check = CalibrationCheck(oc.calibration_check_lag_s, oc.calibration_check_window_s,
                                             oc.calibration_check_min_s, oc.calibration_check_ratio)
        self._t_last_zupt = -math.inf
        self._gyro_acc = [0.0] * 7  # sums of the raw gyro (x, y, z, x^2, y^2, z^2, n) since the last ZARU
        self._gnss_reject_since: float | None = None
        self._steps = 0
        # alignment buffers
        self._align_imu: deque[ImuSample] = deque()
        self._fixes: deque[GnssFix] = deque(maxlen=64)
        self._vel_hist: deque[tuple[float, Array]] = deque(maxlen=16)  # (t, GNSS velocity estimate)
        self._last_course: tuple[float, float] | None = None
        self._gnss_speed: tuple[float, float] | None = None  # (t, speed) of the latest GNSS velocity
        # mechanisation displacement history for late fixes: (t, cumulative NED displacement)
        self._disp = np.zeros(3)
        self._disp_hist: deque[tuple[float, Array]] = deque()
        self._track_mps = 0.0  # see speed_track
        self._track_epoch = 0

    # ----------------------------------------------------------------------------------- inputs

    def add_imu(self, t_s: float, omega_ib_b, f_ib_b) -> None:
        """One IMU sample (rad/s, m/s^2, body axes). Propagates and applies the measurements due."""
        t_s = float(t_s)
        w = (float(omega_ib_b[0]), float(omega_ib_b[1]), float(omega_ib_b[2]))
        f = (float(f_ib_b[0]), float(f_ib_b[1]), float(f_ib_b[2]))
        if not all(math.isfinite(x) for x in (t_s, *w, *f)):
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

    def add_speed(self, t_s: float, speed_mps: float, sigma_mps: float | None, source: SpeedSource) -> None:
        """A forward speed of the wheel point: the learned ``"pseudo"`` odometer, a real ``"wheel"`` one,
        or the ``"wheel_line"`` (:mod:`odonetd.speed.wheel_line`; applied as a wheel odometer).

        ``sigma_mps`` None takes the configured default for the source (required for wheel_line).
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
        self._push(float(t_s), "speed", (float(speed_mps), float(sigma_mps), source))

    def set_stationary(self, t_s: float, stationary: bool) -> None:
        """From a zero-velocity detector: ZUPT and ZARU are applied while stationary."""
        self._push(float(t_s), "stationary", bool(stationary))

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
    def C_bv(self) -> Array:
        return self._C_bv.copy()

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
        return None if self._ekf is None else self._ekf.P.copy()

    @property
    def state(self) -> NavState | None:
        return self._state

    @property
    def solution(self) -> NavSolution | None:
        """The current solution (None while initialising)."""
        st = self._state
        if st is None:
            return None
        P = self._ekf.P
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
            position_sd_m=sd[0:3],
            velocity_sd_mps=sd[3:6],
            attitude_sd_rad=sd[6:9],
            gyro_bias_rad_s=st.b_g.copy(),
            accel_bias_mps2=st.b_a.copy(),
            speed_mps=speed,
            speed_sd_mps=speed_sd,
            mounting_euler_rad=_euler(c_bv),
            mounting_sd_rad=sd[17:19].copy(),
            mounting_status=self._mounting_status(sd),
            odo_scale=self._odo_scale,
            odo_scale_sd=float(sd[15]),
            odo_offset_mps=offset,
            odo_offset_sd_mps=float(sd[16]),
            time_since_gnss_s=st.t_s - self._t_last_gnss,
            stationary=bool(self._stationary),  # the switch in use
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
            bool(self._stationary),
            self._integrity.level if self._integrity is not None else "ok",
        )

    def _speed_and_sd(self) -> tuple[float, float]:
        """The forward speed of the wheel point and its std (the ground speed while the forward axis
        is searched)."""
        st = self._state
        P = self._ekf.P
        if self._search is not None:  # forward axis not known yet: the ground speed, taken as forward
            return float(np.linalg.norm(st.v_n)), float(np.sqrt(max(P[3, 3] + P[4, 4] + P[5, 5], 0.0)))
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

    def persisted(self) -> PersistedNavState:
        """Biases, mounting and pseudo-odometer calibration to restore at the next start."""
        if self._state is None:
            sd_m = self._mount_init_sd()
            return PersistedNavState(
                tuple(self._b_g0.tolist()), tuple(self._b_a0.tolist()), self._sd_bg0, self._sd_ba0,
                tuple(dcm_to_euler(self._C_bv).tolist()), self._mount_src_status, tuple(sd_m),
                self._odo_scale, self._odo_sd0[0], self._odo_offset, self._odo_sd0[1],
            )  # fmt: skip
        sd = np.sqrt(np.maximum(np.diag(self._ekf.P), 0.0))
        offset, _ = self._learned_offset(sd)
        return PersistedNavState(
            gyro_bias_rad_s=tuple(self._state.b_g.tolist()),
            accel_bias_mps2=tuple(self._state.b_a.tolist()),
            gyro_bias_sd_rad_s=float(sd[9:12].max()),
            accel_bias_sd_mps2=float(sd[12:15].max()),
            mounting_euler_rad=tuple(dcm_to_euler(self._C_bv).tolist()),
            mounting_status=self._mounting_status(sd),
            mounting_sd_rad=(float(sd[17]), float(sd[18])),
            odo_scale=self._odo_scale,
            odo_scale_sd=float(sd[15]),
            odo_offset_mps=offset,
            odo_offset_sd_mps=float(sd[16]),
        )

    # ------------------------------------------------------------------------------- internals

    def _learned_offset(self, sd: Array) -> tuple[float, float]:
        """(learned offset, the network's outage error); in an outage the offset state holds the
        error on top of the learned offset, whose std is then put into ``sd`` (modified in place)."""
        oe = self._outage_err
        if oe is None:
            return self._odo_offset, 0.0
        sd[ekf.ODO_OFFSET] = math.sqrt(max(oe.calib_var, 0.0))
        return oe.calib_offset_mps, self._odo_offset - oe.mean_mps

    def _forward_speed(self, v_n: Array, C_bn: Array) -> float:
        """v_n along the vehicle's forward axis (C_bn C_bv^T e_x)."""
        return float((C_bn @ self._C_bv[0]) @ v_n)

    def _push(self, t_s: float, kind: str, payload: Any) -> None:
        self._seq += 1
        heapq.heappush(self._events, (t_s, self._seq, kind, payload))

    def _mount_init_sd(self) -> tuple[float, float]:
        if self._mount_sd0 is not None:
            return self._mount_sd0
        m = self.cfg.mounting
        s = {"none": m.init_sd_none_deg, "coarse": m.init_sd_coarse_deg, "fine": m.init_sd_fine_deg}[self._mount_src_status]
        return (s * DEG, s * DEG)

    def _mounting_status(self, sd: Array) -> MountingStatus:
        m = self.cfg.mounting
        if self._search is not None:
            return "none"
        if not m.online:
            return self._mount_src_status
        worst = max(sd[17], sd[18])
        if worst < m.fine_below_deg * DEG:
            return "fine"
        if worst < m.coarse_below_deg * DEG or self._mount_found:
            return "coarse"
        return "none"

    # --- the mounting from nothing

    def _start_search(self) -> None:
        m, c = self.cfg.mounting, self.cfg.init
        self._search = ForwardAxisSearch(m.search_min_speed_mps, m.search_max_turn_deg_per_s * DEG, m.search_time_s,
                                         m.search_max_spread_deg * DEG)  # fmt: skip
        self._in_motion = alignment.InMotionAligner(c.in_motion_dv_mps, c.in_motion_window_s)
        self._vm_pairs.clear()
        self._vm_last = None

    def _milestone(self, name: str) -> None:
        if name not in self._milestones and self._state is not None:
            self._milestones[name] = self._state.t_s

    def _search_step(self) -> None:
        """GNSS-aided, mounting unknown: one epoch of the forward-axis search (after a fix is used)."""
        st = self._state
        turn = float(self._C_bn[2] @ self._omega_corr)  # rate about the local vertical
        found = self._search.add(st.t_s, st.v_n, self._C_bn, turn)
        if found is None:
            return
        P = self._ekf.P
        # the velocity direction is taken in the body through C_bn: its pitch and heading errors are the mounting's
        sd = (math.hypot(found.sd_rad[0], math.sqrt(max(P[7, 7], 0.0))), math.hypot(found.sd_rad[1], math.sqrt(max(P[8, 8], 0.0))))
        prior = self._C_bv_prior
        if prior is not None:
            ang = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(found.C_bv @ prior.T)) - 1.0) / 2.0))))
            if ang > self.cfg.mounting.prior_tolerance_deg:
                self._health.count("mounting_prior_disagrees")
        self._health.count("mounting_found")
        self.set_mounting(found.C_bv, "coarse", sd)
        self._mount_found = True
        self._milestone("mounting_coarse")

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

    def _gnss_recent(self) -> bool:
        """A GNSS fix used within ``odometer.hold_after_gnss_s``: the odometer calibration is estimated."""
        return self._state.t_s - self._t_last_gnss <= self.cfg.odometer.hold_after_gnss_s

    def _gnss_arriving(self) -> bool:
        """A usable fix (type and std accepted, in time) within ``odometer.hold_after_gnss_s``,
        whether or not the gate let it in: GNSS, not the pseudo-odometer, is to correct the velocity."""
        return self._state.t_s - self._t_last_fix_ok <= self.cfg.odometer.hold_after_gnss_s

    def _held(self) -> tuple[Array, Array]:
        """(held mask, process-noise densities) for the current situation (cached)."""
        gnss_recent = self._gnss_recent()
        aligning = self._mode is FusionMode.ALIGNING
        key = (gnss_recent, aligning, self.cfg.mounting.online, self._outage_err is not None)
        hit = self._held_cache.get(key)
        if hit is None:
            held = np.zeros(ekf.N, dtype=bool)
            if not gnss_recent:
                held[15:19] = True
                if self._outage_err is not None:
                    held[ekf.ODO_OFFSET] = False  # the outage error (its dynamics in _outage_error_update)
            if not self.cfg.mounting.online:
                held[17:19] = True
            if aligning:
                held[8] = True
            q = self._q.copy()
            q[15:19][held[15:19]] = 0.0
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
        lat0, lon0, h0 = st.llh.tolist()
        lat1, lon1, h1 = new.llh.tolist()
        rm, rn = radii(lat0)
        e0, e1, e2 = self._disp.tolist()
        self._disp = np.array((e0 + (lat1 - lat0) * (rm + h0), e1 + (lon1 - lon0) * (rn + h0) * math.cos(lat0), e2 - (h1 - h0)))
        hist = self._disp_hist
        hist.append((to.t_s, self._disp))
        t_keep = to.t_s - self.cfg.gnss.max_latency_s - 0.1
        while hist[0][0] < t_keep:
            hist.popleft()
        C_bn_new = quat_to_dcm_floats(new.q_bn.tolist())
        fwd = self._C_bv[0].tolist()  # the vehicle's forward axis in the body frame
        self._track_mps += _along_axis(new.v_n.tolist(), C_bn_new, fwd) - _along_axis(st.v_n.tolist(), self._C_bn.tolist(), fwd)
        C_bn_new = np.array(C_bn_new)
        self._state = new
        self._inc_prev = inc
        self._imu_prev = to
        self._C_bn = C_bn_new
        self._steps += 1
        self._ekf.condition(self._steps % self.cfg.covariance.pd_check_every == 0)

    def _bridge_gap(self, sample: ImuSample) -> None:
        """A gap too long to integrate: hold the solution, grow the covariance, restart increments."""
        dt = sample.t_s - self._imu_prev.t_s
        while self._events and self._events[0][0] <= sample.t_s:
            t_e, _, kind, payload = heapq.heappop(self._events)
            self._apply_event(kind, t_e, payload)
        _, q = self._held()
        var = q * dt
        var[0:3] = (self._state.v_n ** 2 + 1.0) * dt * dt
        self._ekf.add_noise(var)
        d_ned = self._state.v_n * dt
        self._state = self._state.replace(t_s=sample.t_s, llh=self._state.llh + ned_to_dllh(self._state.llh, d_ned))
        self._disp = self._disp + d_ned  # late fixes are compared through the displacement history
        self._disp_hist.append((sample.t_s, self._disp))
        # the innovation may step across a bridged gap: that is the bridge's prediction, not a GNSS glitch
        self._gnss_prev = None
        self._imu_prev = sample
        self._inc_prev = Increment.zero()

    # --- events

    def _apply_event(self, kind: str, t_e: float, payload: Any) -> None:
        if kind == "gnss":
            self._gnss(payload)
        elif kind == "speed":
            speed, sigma, source = payload
            if self._state.t_s - t_e > self.cfg.odometer.max_age_s:
                self._health.count("speed_too_late")
                return
            self._speed(speed, sigma, source)
        elif kind == "stationary":
            if payload and not self._stationary:
                self._gyro_acc = [0.0] * 7
                self._t_last_zupt = -math.inf
            if not payload and self._noise is not None:
                self._noise.end_standstill()
            self._stationary = payload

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
            d = self._disp - self._disp_at(fix.t_s)
            llh_hat = st.llh - ned_to_dllh(st.llh, d)
        y, H, r = updates.gnss_position(llh_hat, self._C_bn, self._C_bv, self._lever_gnss, fix.llh, sd)
        if late:
            H[0, 3] = H[1, 4] = H[2, 5] = -age
        if self._mode is FusionMode.ALIGNING:
            # heading unknown: the horizontal part of the lever arm is unknown too; leave it out
            # and count it as measurement noise
            l_n = self._C_bn @ (self._C_bv.T @ self._lever_gnss)
            y[0:2] -= l_n[0:2]
            H[0:2, 6:9] = 0.0
            H[0:2, 17:19] = 0.0
            r[0:2] += l_n[0] ** 2 + l_n[1] ** 2
        elif self._search is not None:
            # mounting unknown: so is the lever arm in the navigation frame; the same, in all three axes
            l_n = self._C_bn @ (self._C_bv.T @ self._lever_gnss)
            y -= l_n
            H[:, 6:9] = 0.0
            H[:, 17:19] = 0.0
            r += float(l_n @ l_n)
        # A step of the innovation between consecutive fixes larger than the INS can drift in that
        # time is a GNSS glitch (the WID RTK jumps by ~1 m in north and down together for seconds):
        # from then on the fixes are left out whole until one passes the gate in every component
        # again (or the reset below takes the new level after gating.gnss_reset_after_s).
        prev = self._gnss_prev
        step_thr = np.maximum(self.cfg.gating.gnss_step_m, 5.0 * np.sqrt(2.0 * r))
        stepped = prev is not None and fix.t_s - prev[0] < 1.5 and bool(np.any(np.abs(y - prev[1]) > step_thr))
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
            acc = np.zeros(3, dtype=bool)
            self._health.record("gnss", st.t_s, float(nis.max()), self._gate_gnss, 3, 0)
            self._gnss_prev = (fix.t_s, y)
        else:
            acc = self._update("gnss", y, H, r)
            dx = self._last_dx
            self._gnss_prev = (fix.t_s, y - (H @ dx if dx is not None else 0.0))
        if self._integrity is not None:
            self._integrity.add_gnss(st.t_s, bool(acc[:2].all()))
            self._integrity_check(st.t_s)
        if acc[:2].all():  # GNSS-aided only when the fix was taken whole in the horizontal
            self._t_last_gnss = st.t_s
            if self._mode is FusionMode.DEAD_RECKONING:
                self._mode = FusionMode.GNSS_AIDED
            if self._search is not None and self._mode is FusionMode.GNSS_AIDED:
                self._search_step()
        if acc.all():
            self._gnss_reject_since = None
        elif self._gnss_reject_since is None:
            self._gnss_reject_since = fix.t_s
        elif fix.t_s - self._gnss_reject_since >= self._gnss_reset_after():
            # a component refused for this long: the filter, not the receiver, is off
            self._reset_to_gnss(fix, sd, v_est)

    def _gnss_reset_after(self) -> float:
        """Rejection time before the reset to GNSS: ``gating.gnss_reset_after_s``, shorter
        (``integrity.reset_after_s``) while the consistency monitor says the filter is off."""
        after = self.cfg.gating.gnss_reset_after_s
        mon = self._integrity
        if mon is not None and mon.level != "ok":
            after = min(after, self.cfg.integrity.reset_after_s)
        return after

    def _aligning_static(self) -> bool:
        """Stationary by the detector's flag, or by GNSS where no flag has come."""
        if self._stationary is not None:
            return self._stationary
        return self._static_by_gnss()

    def _static_by_gnss(self) -> bool:
        """GNSS speed, within the last second, below ``init.static_speed_mps``."""
        gs = self._gnss_speed
        return gs is not None and self._state.t_s - gs[0] < 1.0 and gs[1] < self.cfg.init.static_speed_mps

    def _disp_at(self, t_s: float) -> Array:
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
                    acc = (v - v_p) / (t_mid - t_p)
                    self._vel_hist.append((t_mid, v))
                    return v + acc * (0.5 * dt)
            self._vel_hist.append((fix.t_s - 0.5 * dt, v))
            return v
        self._vel_hist.append((fix.t_s, v))
        return v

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
            T[6:9, 6:9] = R
            T[3:6, 3:6] = R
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
                e.reset_block([3, 4], np.full(2, c.velocity_sd_mps**2))
        if heading:
            e.reset_block([8], np.array([(c.heading_sd_deg * DEG) ** 2]))
        self._t_last_gnss = st.t_s
        self._gnss_reject_since = None
        self._streaks.pop("gnss", None)
        self._gnss_prev = None
        self._gnss_glitch = False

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

    def _speed(self, speed: float, sigma: float, source: str) -> None:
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
                self._outage_error_update(v_v, Hv, speed, sigma)
                return
            if gnss:
                self._end_outage_error()
                self._calib_check.add(st.t_s, speed, float(v_v[0]), self._odo_scale, self._odo_offset)
            elif not self._calibration_applied():
                # without fixes the network speed is used as it is: the scale/offset fitted to the last
                # minute(s) are then its segment-long errors, not a calibration (odo_calibration.py)
                y, H, r = updates.wheel_odometer(v_v, Hv, speed, sigma)
                self._update("pseudo_odo", y, H, r)
                return
            y, H, r = updates.pseudo_odometer(v_v, Hv, self._odo_scale, self._odo_offset, speed, sigma)
            held = None
            if oc.pseudo_calibrate_only_with_gnss and gnss:
                # GNSS carries the velocity: calibrate scale/offset only. They are calibrated also
                # while the gate refuses the fixes for a while (holding them then measured worse
                # on wid_trial06: bus speed RMSE 0.65 -> 0.77 m/s)
                held = self._calib_only
            self._update("pseudo_odo", y, H, r, held=held)
        else:
            y, H, r = updates.wheel_odometer(v_v, Hv, speed, sigma)
            self._update("wheel_odo" if source == "wheel" else "wheel_line", y, H, r)

    def _calibration_applied(self) -> bool:
        """Whether the scale/offset learned with GNSS are applied to the network speed in an outage."""
        mode = self.cfg.odometer.pseudo_calibration_in_outages
        return mode == "always" or (mode == "auto" and self._calib_check.use_calibration())

    def _outage_error_update(self, v_v: Array, Hv: Array, speed: float, sigma: float) -> None:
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
            if oc.outage_error_from_recent and recent is not None and recent > sd:
                sd = recent
                self._health.count("pseudo_odo_outage_sd_raised")
            oe = self._outage_err = _OutageError(t, self._odo_offset, float(self._ekf.P[i, i]), applied, sd, refused)
            if refused:
                self._health.count("pseudo_odo_refused_in_outage")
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
        self._update("pseudo_odo", y, H, r)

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

    def _sample_updates(self, sample: ImuSample) -> None:
        st = self._state
        w = sample.omega_ib_b
        bg = st.b_g
        self._omega_corr = np.array((w[0] - bg[0], w[1] - bg[1], w[2] - bg[2]))
        t = st.t_s
        cfg = self.cfg
        if self._stationary and cfg.zupt.enabled:
            if self._noise is not None:
                if self._static_by_gnss():
                    self._measure_noise(t, w, sample.f_ib_b)
                else:  # GNSS does not confirm the standstill: this block is not one to measure on
                    self._noise.end_standstill()
            acc = self._gyro_acc
            acc[0] += w[0]
            acc[1] += w[1]
            acc[2] += w[2]
            acc[3] += w[0] * w[0]
            acc[4] += w[1] * w[1]
            acc[5] += w[2] * w[2]
            acc[6] += 1.0
            if t - self._t_last_zupt >= cfg.zupt.interval_s - 1e-9:
                self._t_last_zupt = t
                y, H, r = updates.zupt(st.v_n, cfg.zupt.zupt_sigma_mps)
                self._update("zupt", y, H, r)
                st = self._state
                # ZARU on the mean rate since the last one; its noise includes the samples'
                # spread (engine vibration at idle is several deg/s per sample on real cars)
                n = acc[6]
                mean = np.array(acc[0:3]) / n
                var = np.maximum(np.array(acc[3:6]) / n - mean * mean, 0.0)
                self._gyro_acc = [0.0] * 7
                w_ie = omega_ie_n(float(st.llh[0]))
                y, H, r = updates.zaru(mean - st.b_g, self._C_bn, w_ie, cfg.zupt.zaru_sigma_deg_per_s * DEG)
                r = r + var / max(n - 1.0, 1.0)
                self._update("zaru", y, H, r)
        elif (
            cfg.nhc.enabled
            and self._mode is not FusionMode.ALIGNING
            and self._search is None
            and t - self._t_last_nhc >= cfg.nhc.interval_s - 1e-9
        ):
            self._t_last_nhc = t
            v_v, Hv = updates.wheel_velocity_v(st.v_n, self._C_bn, self._C_bv, self._omega_corr, self._lever_wheel)
            y, H, r = updates.nhc(v_v, Hv, cfg.nhc.sigma_mps)
            self._update("nhc", y, H, r)
            if self._integrity is not None:
                self._integrity.add_nhc(t, self._last_nis)
                self._integrity_check(t)
        if self._mode is FusionMode.GNSS_AIDED and t - self._t_last_gnss > cfg.gnss.timeout_s:
            self._mode = FusionMode.DEAD_RECKONING
        if self._steps % 50 == 0 and "mounting_fine" not in self._milestones and self._search is None:
            if self._mounting_status(np.sqrt(np.maximum(np.diag(self._ekf.P), 0.0))) == "fine":
                self._milestone("mounting_fine")

    def _measure_noise(self, t: float, omega_ib_b, f_ib_b) -> None:
        """A standstill sample to the in-vehicle noise estimate; a larger ARW or VRW than the one in use
        becomes the process noise (never below the configured one)."""
        got = self._noise.add(t, omega_ib_b, f_ib_b)
        if got is None:
            return
        arw, vrw = max(got[0], self._arw_vrw[0]), max(got[1], self._arw_vrw[1])
        if arw <= self._arw_vrw[0] * 1.05 and vrw <= self._arw_vrw[1] * 1.05:
            return
        self._arw_vrw = (arw, vrw)
        self._q[3:6] = (vrw / 60.0) ** 2
        self._q[6:9] = (arw * DEG / 60.0) ** 2
        self._held_cache.clear()
        self._health.count("imu_noise_raised")

    @property
    def imu_noise(self) -> tuple[float, float]:
        """(ARW deg/sqrt(h), VRW m/s/sqrt(h)) in use: the configured ones or the larger measured in the car."""
        return self._arw_vrw

    def _update(
        self, kind: str, y: Array, H: Array, r: Array, no_soft: Array | None = None, held: Array | None = None
    ) -> Array:
        """Gated update and feedback; returns the accepted-component mask (soft-used ones False).

        ``no_soft`` marks components that must not be soft-used even after a run of rejections;
        ``held`` replaces the situation's held-state mask (:meth:`_held`) for this update.
        """
        if held is None:
            held, _ = self._held()
        streak = self._streaks.get(kind)
        if streak is None or len(streak) != len(y):
            streak = self._streaks[kind] = np.zeros(len(y), dtype=int)
        # components rejected soft_after times in a row may be soft-used (None: none of them)
        soft = streak >= self._soft_after if self._soft_after > 0 and streak.max() >= self._soft_after else None
        inflate = kind in self._inflate_kinds
        if kind in self._inflate_at_once:  # validated before it came: a rejection says the filter is off
            soft, inflate = np.ones(len(y), dtype=bool), True
        if soft is not None and no_soft is not None:
            soft = soft & ~no_soft
        if soft is not None and soft.any() and inflate:
            self._inflate_for(y, H, r, soft, held)
            soft = None  # the components now fit the gate with their own variance
        gate = self._gate_gnss if kind == "gnss" else self._gate
        dx, nis, acc = self._ekf.update(y, H, r, gate, held, soft)
        n_acc = int(acc.sum())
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
        target[3:6] = c.inflate_velocity_sd_mps**2
        target[6:8] = (c.inflate_level_sd_deg * DEG) ** 2
        target[8] = (c.inflate_heading_sd_deg * DEG) ** 2
        target[9:12] = (c.inflate_gyro_bias_sd_deg_per_s * DEG) ** 2
        self._ekf.add_noise(np.maximum(target - np.diag(self._ekf.P), 0.0))
        self._health.count("integrity_inflations")

    def _inflate_for(self, y: Array, H: Array, r: Array, rows: Array, held: Array | None) -> None:
        """Lock-out escape: for each of ``rows`` over the gate, grow the velocity variances (only
        those: attitude, biases and mounting keep theirs) until its NIS is just below the gate."""
        P = self._ekf.P
        for i in np.flatnonzero(rows):
            hv = H[i, 3:6]
            w = float(hv @ hv)
            need = y[i] * y[i] / (0.99 * self._gate) - float(H[i] @ P @ H[i]) - r[i]
            if need > 0.0 and w > 0.0:
                var = np.zeros(ekf.N)
                var[3:6] = need / w
                self._ekf.add_noise(var)
                self._health.count("gate_inflations")

    def _feedback(self, dx: Array) -> None:
        self._state = st = ekf.correct(self._state, dx)
        self._C_bn = np.array(quat_to_dcm_floats(st.q_bn.tolist()))
        d15, d16, d17, d18 = dx[15:19].tolist()
        self._odo_scale -= d15
        self._odo_offset -= d16
        if d17 != 0.0 or d18 != 0.0:
            self._C_bv = np.array(quat_to_dcm_floats(rotvec_to_quat_floats(0.0, d17, d18))) @ self._C_bv

    # --- initialisation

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
                self._stationary = payload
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
        P0[0:3] = np.asarray(pos_sd) ** 2
        P0[3:6] = vel_sd**2
        P0[6:9] = np.asarray(att_sd) ** 2
        P0[9:12] = sd_bg**2
        P0[12:15] = self._sd_ba0**2
        P0[15] = self._odo_sd0[0] ** 2
        P0[16] = self._odo_sd0[1] ** 2
        P0[17:19] = np.asarray(self._mount_init_sd()) ** 2
        imu = self.cfg.imu
        self._ekf = Ekf(np.diag(P0), self._q, imu.gyro_bias_tau_s, imu.accel_bias_tau_s, self.cfg.covariance.min_variance)
        self._mode = mode
        self._imu_prev = sample
        self._inc_prev = Increment.zero()
        self._omega_corr = np.array(sample.omega_ib_b) - self._state.b_g
        self._disp_hist.clear()
        self._disp_hist.append((sample.t_s, self._disp))
        self._align_imu.clear()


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
