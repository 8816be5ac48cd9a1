"""Vehicle and sensor simulator with known truth.

    from odonetd.sim import simulate, urban_loop, ImuErrors, GnssConfig, LeverArms
    res = simulate(urban_loop(), ImuErrors.consumer_mems(), GnssConfig(), mounting=np.radians([180, 0, 90]))

Frames: n = local NED; v = vehicle forward-right-down, its origin at the rear-axle (wheel) point,
which moves along v's x axis only; b = IMU axes with ``x_v = C_bv @ x_b``. The mounting is given
as ``C_bv`` (3x3) or as Euler angles ``euler_bv = (roll, pitch, yaw)`` of the IMU in the vehicle
frame, ``C_bv = euler_to_dcm(euler_bv)`` (the same ZYX convention as ``C_bn``).

IMU sample convention (``convention=``): "instant" (default, as ``odonetd.nav.config``'s
``imu.sample_convention``): sample k is the true rate / specific force at its stamp t_k, and an
INS takes the trapezoid of two samples as the increment; "average": sample k is the mean over
(t_k - dt, t_k] (an integrating IMU), and the increment is ``sample * dt``. Either way the values
are exact (see :mod:`odonetd.sim.imu`). ``truth`` holds the state of the IMU point at the sample times: an INS initialised with
``truth.llh[0], truth.v_n[0], truth.C_bn[0]`` at ``t_s[0]`` and fed samples 1.. follows it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odonetd.gnss.fix import FixType, GnssFix
from odonetd.nav.rotation import dcm_to_euler, euler_to_dcm
from odonetd.sim.gnss import GnssConfig, fix_times, make_fixes
from odonetd.sim.imu import ImuErrors, ImuFault, ImuSamples, apply_errors, clean_samples
from odonetd.sim.trajectory import (
    SCENARIOS,
    Scenario,
    Segment,
    Trajectory,
    accelerate,
    brake,
    build_trajectory,
    cruise,
    grade,
    hill,
    highway,
    hills,
    point_state,
    random_drive,
    stationary,
    stop,
    turn,
    urban_loop,
)

Array = np.ndarray

__all__ = [
    "GnssConfig",
    "ImuErrors",
    "ImuFault",
    "ImuSamples",
    "LeverArms",
    "Scenario",
    "Segment",
    "SimResult",
    "Truth",
    "accelerate",
    "brake",
    "cruise",
    "grade",
    "highway",
    "hill",
    "hills",
    "mounting_dcm",
    "random_drive",
    "simulate",
    "stationary",
    "stop",
    "to_drive_folder",
    "turn",
    "urban_loop",
]


@dataclass(frozen=True)
class LeverArms:
    """Lever arms in the vehicle frame (forward, right, down), metres.

    ``imu_from_axle_v``: from the rear-axle (wheel, NHC) point to the IMU;
    ``antenna_from_imu_v``: from the IMU to the GNSS antenna phase centre.
    """

    imu_from_axle_v: tuple[float, float, float] = (1.2, 0.0, -0.8)
    antenna_from_imu_v: tuple[float, float, float] = (0.3, -0.05, -0.6)

    def __post_init__(self) -> None:
        for name in ("imu_from_axle_v", "antenna_from_imu_v"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"LeverArms.{name} = {getattr(self, name)!r}: need 3 finite numbers")
            object.__setattr__(self, name, tuple(float(x) for x in a))

    @staticmethod
    def zero() -> "LeverArms":
        return LeverArms((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def mounting_dcm(mounting) -> Array:
    """``C_bv`` from a 3x3 DCM or from ``euler_bv = (roll, pitch, yaw)`` in radians."""
    m = np.asarray(mounting, dtype=float)
    if m.shape == (3, 3):
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-9) or np.linalg.det(m) < 0:
            raise ValueError(f"mounting: {m.tolist()} is not a rotation matrix")
        return m.copy()
    if m.shape == (3,):
        return euler_to_dcm(m)
    raise ValueError(f"mounting: shape {m.shape} must be (3,) Euler angles or (3, 3) C_bv")


@dataclass(frozen=True)
class Truth:
    """True states at the IMU sample times (the IMU point unless named otherwise)."""

    llh: Array  # (N, 3) IMU position, rad, rad, m
    v_n: Array  # (N, 3) IMU velocity in its local NED
    C_bn: Array  # (N, 3, 3) IMU attitude
    euler_bn: Array  # (N, 3) roll, pitch, yaw of the IMU
    C_vn: Array  # (N, 3, 3) vehicle attitude (at the IMU's NED)
    euler_vn: Array  # (N, 3) vehicle roll, pitch (road grade), yaw (heading)
    llh_axle: Array  # (N, 3) rear-axle (wheel) point
    v_n_axle: Array  # (N, 3)
    speed_mps: Array  # (N,) forward speed at the rear-axle point (= |v_n_axle|, no side slip)
    omega_ib_b: Array  # (N, 3) error-free IMU samples (same convention as the IMU samples)
    f_ib_b: Array  # (N, 3)
    omega_iv_v: Array  # (N, 3) instantaneous inertial angular rate of the vehicle, vehicle axes
    f_v: Array  # (N, 3) instantaneous specific force at the IMU point, vehicle axes


@dataclass(frozen=True)
class SimResult:
    scenario: str
    t_s: Array  # (N,) IMU sample times (t0_s shifted)
    imu: ImuSamples
    truth: Truth
    gnss: list[GnssFix]
    gnss_truth_llh: Array  # (M, 3) true antenna positions at the fix times
    gnss_truth_v_n: Array  # (M, 3)
    gnss_error_ned_m: Array  # (M, 3) planted position errors
    C_bv: Array
    euler_bv: Array
    lever_arms: LeverArms
    imu_errors: ImuErrors
    gnss_cfg: GnssConfig
    rate_hz: float
    seed: int
    trajectory: Trajectory = field(repr=False)

    @property
    def gyro_bias_b(self) -> Array:
        return self.imu.gyro_bias_b

    @property
    def accel_bias_b(self) -> Array:
        return self.imu.accel_bias_b

    @property
    def lever_gnss_b(self) -> Array:
        """Antenna lever arm from the IMU in the IMU body frame."""
        return self.C_bv.T @ np.asarray(self.lever_arms.antenna_from_imu_v)

    @property
    def lever_wheel_b(self) -> Array:
        """Rear-axle (wheel / NHC) point from the IMU in the IMU body frame."""
        return -self.C_bv.T @ np.asarray(self.lever_arms.imu_from_axle_v)

    @property
    def speed_mps(self) -> Array:
        return self.truth.speed_mps


def _dcm_to_euler_many(C: Array) -> Array:
    """Vectorised :func:`odonetd.nav.rotation.dcm_to_euler` for (N, 3, 3)."""
    return np.column_stack(
        [
            np.arctan2(C[:, 2, 1], C[:, 2, 2]),
            np.arctan2(-C[:, 2, 0], np.hypot(C[:, 2, 1], C[:, 2, 2])),
            np.arctan2(C[:, 1, 0], C[:, 0, 0]),
        ]
    )


def simulate(
    scenario: Scenario | str,
    imu_errors: ImuErrors | None = None,
    gnss_cfg: GnssConfig | None = None,
    mounting=(0.0, 0.0, 0.0),
    lever_arms: LeverArms | None = None,
    rate_hz: float = 50.0,
    seed: int = 0,
    t0_s: float = 0.0,
    convention: str = "instant",
) -> SimResult:
    """Simulate ``scenario`` (a :class:`Scenario` or a name in ``urban_loop, highway, hills``).

    All times in the configuration (outages, faults, fix segments) are in the scenario's own
    time (0 at the start); the outputs are stamped ``t + t0_s``.
    """
    if isinstance(scenario, str):
        if scenario not in SCENARIOS:
            raise ValueError(f"simulate: unknown scenario {scenario!r}, known: {', '.join(SCENARIOS)}")
        scenario = SCENARIOS[scenario]()
    if not 1.0 <= rate_hz <= 2000.0:
        raise ValueError(f"simulate: rate_hz {rate_hz!r} outside 1..2000")
    imu_errors = imu_errors or ImuErrors()
    gnss_cfg = gnss_cfg or GnssConfig()
    lever_arms = lever_arms or LeverArms()
    C_bv = mounting_dcm(mounting)
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    traj = build_trajectory(scenario)
    n = int(np.floor(traj.duration_s * rate_hz + 1e-9)) + 1
    t = dt * np.arange(n)
    l_imu = np.asarray(lever_arms.imu_from_axle_v)
    l_ant = l_imu + np.asarray(lever_arms.antenna_from_imu_v)
    w_true, f_true = clean_samples(traj, t, dt, C_bv, l_imu, convention)
    ps = point_state(traj, t, l_imu)
    ax = point_state(traj, t, np.zeros(3))
    w_meas, f_meas, bg, ba = apply_errors(t, w_true, f_true, imu_errors, rng, speed_mps=ax.speed_axle_mps)
    imu = ImuSamples(t + t0_s, w_meas, f_meas, w_true, f_true, bg, ba, convention)
    C_bn = np.einsum("nij,jk->nik", ps.C_vn, C_bv)
    truth = Truth(
        llh=ps.llh,
        v_n=ps.v_n,
        C_bn=C_bn,
        euler_bn=_dcm_to_euler_many(C_bn),
        C_vn=ps.C_vn,
        euler_vn=_dcm_to_euler_many(ps.C_vn),
        llh_axle=ax.llh,
        v_n_axle=ax.v_n,
        speed_mps=ax.speed_axle_mps,
        omega_ib_b=w_true,
        f_ib_b=f_true,
        omega_iv_v=ps.omega_iv_v,
        f_v=ps.f_v,
    )
    tg = fix_times(gnss_cfg, traj.duration_s)
    ant = point_state(traj, tg, l_ant)
    fixes, gerr = make_fixes(gnss_cfg, tg, ant.llh, ant.v_n, rng, t_shift_s=t0_s)
    return SimResult(
        scenario=scenario.name,
        t_s=t + t0_s,
        imu=imu,
        truth=truth,
        gnss=fixes,
        gnss_truth_llh=ant.llh,
        gnss_truth_v_n=ant.v_n,
        gnss_error_ned_m=gerr,
        C_bv=C_bv,
        euler_bv=dcm_to_euler(C_bv),
        lever_arms=lever_arms,
        imu_errors=imu_errors,
        gnss_cfg=gnss_cfg,
        rate_hz=float(rate_hz),
        seed=int(seed),
        trajectory=traj,
    )


_FIX_TO_DRIVE = {FixType.RTK_FIXED: 1, FixType.RTK_FLOAT: 2}


def to_drive_folder(result: SimResult, path: str | Path, speed_ref_rate_hz: float = 10.0) -> Path:
    """Write ``result`` as a drive folder (imu.csv, gnss.csv, speed_ref.csv, meta.yaml) that
    :func:`odonetd.data.drive.load_drive` reads like a real drive. Fix types other than RTK
    fixed/float are written as 5 (single). The speed reference is the true forward speed at the
    rear-axle point, at ``speed_ref_rate_hz``. meta.yaml records the true mounting and lever arms
    under ``sim:``."""
    import yaml

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    imu = result.imu
    np.savetxt(
        path / "imu.csv",
        np.column_stack([imu.t_s, imu.omega_ib_b, imu.f_ib_b]),
        delimiter=",",
        header="t,gx,gy,gz,ax,ay,az",
        comments="",
        fmt=["%.6f"] + ["%.9f"] * 6,
    )
    rows = [
        [fx.t_s, np.degrees(fx.lat_rad), np.degrees(fx.lon_rad), fx.h_m, *fx.sd_ned_m, *fx.v_n, _FIX_TO_DRIVE.get(fx.fix_type, 5)]
        for fx in result.gnss
    ]
    with (path / "gnss.csv").open("w") as fh:
        fh.write("t,lat,lon,h,sd_n,sd_e,sd_u,vn,ve,vd,fix\n")
        for r in rows:
            fh.write(
                f"{r[0]:.4f},{r[1]:.10f},{r[2]:.10f},{r[3]:.4f},{r[4]:.4f},{r[5]:.4f},{r[6]:.4f},"
                f"{r[7]:.4f},{r[8]:.4f},{r[9]:.4f},{int(r[10])}\n"
            )
    step = max(1, int(round(result.rate_hz / speed_ref_rate_hz)))
    np.savetxt(
        path / "speed_ref.csv",
        np.column_stack([result.t_s[::step], result.truth.speed_mps[::step]]),
        delimiter=",",
        header="t,speed",
        comments="",
        fmt=["%.4f", "%.5f"],
    )
    la = result.lever_arms
    meta = {
        "source": f"odonetd.sim simulator, scenario {result.scenario}, seed {result.seed}",
        "vehicle": "simulated car (non-holonomic at the rear-axle point)",
        "imu": f"simulated IMU at {result.rate_hz:g} Hz, samples averaged over the interval before each stamp",
        "imu_rate_hz": float(result.rate_hz),
        "gnss": f"simulated fixes at {result.gnss_cfg.rate_hz:g} Hz",
        "time": "seconds of the simulation (plus t0_s)",
        "speed_ref": "true forward speed at the rear-axle point",
        "sim": {
            "C_bv": np.asarray(result.C_bv).round(12).tolist(),
            "euler_bv_deg": np.degrees(result.euler_bv).round(9).tolist(),
            "imu_from_axle_v_m": list(la.imu_from_axle_v),
            "antenna_from_imu_v_m": list(la.antenna_from_imu_v),
            "gyro_bias_mean_rad_s": result.gyro_bias_b.mean(axis=0).round(12).tolist(),
            "accel_bias_mean_mps2": result.accel_bias_b.mean(axis=0).round(12).tolist(),
        },
    }
    (path / "meta.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return path
