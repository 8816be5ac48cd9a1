"""Feeding a simulated drive (odonetd.sim) through the Navigator, for the navigation tests."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from odonetd.nav import earth
from odonetd.nav.config import LeverArmConfig, MountingConfig, NavConfig
from odonetd.nav.navigator import Navigator
from odonetd.sim import SimResult

MOUNT = np.radians([180.0, -5.0, 95.0])  # an upside-down, yawed IMU (like gnssimu_drive0708a's)


def config_for(res: SimResult, mount_error_rad=(0.0, 0.0, 0.0), status: str = "coarse", **sections) -> NavConfig:
    """A NavConfig with the simulation's lever arms and its mounting (optionally with an error:
    a small rotation about the vehicle x, y, z axes applied to the true C_bv)."""
    from odonetd.nav.rotation import dcm_to_euler, rotvec_to_dcm

    la = res.lever_arms
    C_bv = rotvec_to_dcm(np.asarray(mount_error_rad, dtype=float)) @ res.C_bv
    cfg = NavConfig(
        lever_arms=LeverArmConfig(
            gnss_antenna_v_m=la.antenna_from_imu_v, wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))
        ),
        mounting=MountingConfig(euler_deg=tuple(np.degrees(dcm_to_euler(C_bv))), status=status),
        **sections,
    )
    return cfg


@dataclass
class Run:
    nav: Navigator
    t_s: np.ndarray  # IMU times with an initialised solution
    err_ned: np.ndarray  # (N, 3) IMU position error vs truth
    speed_err: np.ndarray  # (N,) forward speed error at the wheel point
    k: np.ndarray  # sample indices
    snapshots: dict[float, dict] = field(default_factory=dict)


def run(
    res: SimResult,
    cfg: NavConfig,
    *,
    speed: str | None = None,
    speed_every: int = 5,
    speed_sigma: float = 0.1,
    speed_noise: float = 0.1,
    start_k: int = 0,
    gnss_delay_s: float = 0.0,
    stationary: bool = True,
    snapshot_at: tuple[float, ...] = (),
    seed: int = 7,
) -> Run:
    """Feed ``res`` (IMU from sample ``start_k``) in time order. ``speed`` "wheel"/"pseudo" feeds the
    true wheel-point speed plus white noise every ``speed_every`` samples; ``gnss_delay_s`` hands
    each fix over that long after its time of validity (receiver latency); ``stationary`` feeds the
    true standstill flag as the zero-velocity detector."""
    rng = np.random.default_rng(seed)
    nav = Navigator(cfg)
    t, W, A = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    spd = res.truth.speed_mps
    fixes = [f for f in res.gnss if f.t_s >= t[start_k] - 1e-9]
    gi = 0
    out_t, out_e, out_s, out_k = [], [], [], []
    snaps: dict[float, dict] = {}
    pending = list(snapshot_at)
    for k in range(start_k, t.size):
        while gi < len(fixes) and fixes[gi].t_s + gnss_delay_s <= t[k] + 1e-9:
            nav.add_gnss(fixes[gi])
            gi += 1
        if stationary:
            nav.set_stationary(t[k], bool(spd[k] < 0.01))
        if speed is not None and k % speed_every == 0:
            nav.add_speed(t[k], float(spd[k] + rng.normal(0.0, speed_noise)), speed_sigma, speed)
        nav.add_imu(t[k], W[k], A[k])
        sol = nav.solution
        if sol is None or not sol.initialised:
            continue
        if pending and t[k] >= pending[0] - 1e-9:
            snaps[pending.pop(0)] = {"P": nav.covariance, "sol": sol, "k": k}
        e = earth.llh_to_ned(sol.llh, res.truth.llh[k]) if k % 5 == 0 else None
        if e is not None:
            out_t.append(t[k])
            out_e.append(e)
            out_s.append(sol.speed_mps - spd[k])
            out_k.append(k)
    return Run(nav, np.array(out_t), np.array(out_e).reshape(-1, 3), np.array(out_s), np.array(out_k), snaps)


def horizontal(err_ned: np.ndarray) -> np.ndarray:
    return np.hypot(err_ned[:, 0], err_ned[:, 1])


def rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(math.sqrt(np.mean(x * x)))
