"""Configuration of the navigation core (:class:`NavConfig` and its sections).

Defaults are the OdoNet paper's measurement standard deviations (NHC and ZUPT 0.1 m/s, ZARU
0.1 deg/s, pseudo-odometer 0.3 m/s, wheel odometer 0.1 m/s, GNSS used below 1 m, gate 3.84) and
IMU noise for a consumer MEMS IMU of the Xsens DOT class. The DOT's data sheet gives a gyro noise
density of about 0.007 deg/s/sqrt(Hz) (ARW 0.42 deg/sqrt(h)), an accelerometer noise density of
about 120 ug/sqrt(Hz) (VRW 0.07 m/s/sqrt(h)) and an in-run gyro bias stability of about 10 deg/h.
In a car, engine vibration dominates: on the WID drives (a DOT on a Skoda body, idling) the 1 s
means of the gyro and accelerometer scatter like white noise of 0.5-1.0 deg/sqrt(h) and
0.1-0.5 m/s/sqrt(h) (tools/nav_real_drives.py --noise prints this); the defaults (ARW 1.0,
VRW 0.3) are these in-vehicle values, not the data sheet's. The biases are modelled as
first-order Gauss-Markov processes with a steady-state sigma of 20 deg/h and 1 mg over one hour,
which also covers temperature drift over a drive. The turn-on bias is a separate, larger initial
uncertainty (0.3 deg/s, 0.3 m/s^2 = 30 mg: consumer parts are specified at +-40 mg) unless a
persisted estimate is restored.

Lever arms are given in the VEHICLE frame (forward, right, down, metres, from the IMU), because
that is what can be measured with a tape in a car whatever way the sensor is mounted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from odonetd.params import param, section


@dataclass(frozen=True)
class ImuNoiseConfig:
    arw_deg_per_sqrt_h: float = param(1.0, lo=1e-4, hi=100.0, unit="deg/sqrt(h)", doc="gyro angle random walk")
    vrw_mps_per_sqrt_h: float = param(0.3, lo=1e-5, hi=100.0, unit="m/s/sqrt(h)", doc="accelerometer velocity random walk")
    measure_in_vehicle: bool = param(
        True, doc="measure the noise at standstills (engine vibration included) and use it where it is larger than "
        "arw/vrw (odonetd.nav.imu_noise)",
    )  # fmt: skip
    gyro_bias_sd_deg_per_h: float = param(
        20.0, lo=0.0, hi=1e5, unit="deg/h", doc="gyro bias instability: steady-state sigma of the Gauss-Markov bias"
    )
    accel_bias_sd_mg: float = param(
        1.0, lo=0.0, hi=1e3, unit="mg", doc="accel bias instability: steady-state sigma of the Gauss-Markov bias"
    )
    gyro_bias_tau_s: float = param(3600.0, lo=1.0, hi=1e7, unit="s", doc="gyro bias correlation time")
    accel_bias_tau_s: float = param(3600.0, lo=1.0, hi=1e7, unit="s", doc="accel bias correlation time")
    gyro_bias_init_sd_deg_per_s: float = param(
        0.3, lo=1e-5, hi=10.0, unit="deg/s", doc="initial gyro bias uncertainty (turn-on bias) when none is restored"
    )
    accel_bias_init_sd_mps2: float = param(
        0.3, lo=1e-5, hi=5.0, unit="m/s^2", doc="initial accel bias uncertainty when none is restored"
    )
    sample_convention: Literal["instant", "average"] = param(
        "instant",
        doc="instant: a sample is the value at its stamp (trapezoid between samples); "
        "average: the mean over the interval ending at its stamp (increment = sample * dt)",
    )
    max_gap_s: float = param(
        0.1, lo=0.001, hi=5.0, unit="s", doc="an IMU gap longer than this is not integrated across (counted)"
    )
    gap_accel_mps2: float = param(
        2.0, lo=0.0, hi=20.0, unit="m/s^2",
        doc="the horizontal acceleration the vehicle may have had through such a gap: the velocity's "
        "std grows by it times the gap's length (the bridge holds the velocity)",
    )
    gap_rate_deg_per_s: tuple[float, float] = param(
        (2.0, 6.0), lo=0.0, hi=1000.0, unit="deg/s",
        doc="the (level, heading) angular rate the vehicle may have had through such a gap: the tilt's and the "
        "heading's std grow by it times the gap's length, as the bridge holds the attitude (a car's RMS "
        "pitch/roll and yaw rates)",
    )


@dataclass(frozen=True)
class LeverArmConfig:
    gnss_antenna_v_m: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="m", doc="IMU to GNSS antenna phase centre, vehicle frame (forward, right, down)", user=True,
    )
    wheel_point_v_m: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0),
        unit="m",
        doc="IMU to the speed/NHC measurement point (rear axle centre on the ground), vehicle frame", user=True,
    )


@dataclass(frozen=True)
class GnssUpdateConfig:
    enabled: bool = param(True, doc="use GNSS position fixes")
    max_sd_m: float = param(1.0, lo=0.0, hi=100.0, unit="m", doc="use a fix only when its horizontal std is below this")
    fix_types: tuple[str, ...] = param(
        ("rtk_fixed", "rtk_float", "dgnss", "single"),
        doc="fix types that may be used (of none, dead_reckoning, single, dgnss, rtk_float, rtk_fixed)",
    )
    fallback_sd_rtk_fixed_m: float = param(0.05, lo=0.001, hi=100.0, unit="m", doc="std assumed for an RTK fixed fix without std")
    fallback_sd_rtk_float_m: float = param(0.5, lo=0.001, hi=100.0, unit="m", doc="std assumed for an RTK float fix without std")
    fallback_sd_other_m: float = param(3.0, lo=0.001, hi=100.0, unit="m", doc="std assumed for other fixes without std")
    min_sd_m: float = param(
        0.02, lo=0.0, hi=10.0, unit="m", doc="floor on the std used (receivers' RTK std is often optimistic)"
    )
    max_latency_s: float = param(
        0.5, lo=0.0, hi=5.0, unit="s", doc="a fix older than the IMU by up to this is still applied at its time"
    )
    timeout_s: float = param(2.0, lo=0.1, hi=60.0, unit="s", doc="fusion mode is dead_reckoning after this without a used fix")
    velocity: bool = param(
        False, doc="use the receiver's velocity (NAV-PVT velN/velE/velD) as a measurement beside the position "
        "(off by default: a velocity that disagrees with the positions pulls the filter off the fixes that "
        "outages start from, and slows the recovery from IMU faults; docs/results.md)"
    )
    velocity_fallback_sd_mps: float = param(
        0.1, lo=0.001, hi=10.0, unit="m/s", doc="std assumed for a velocity without its accuracy (sAcc 0)"
    )
    velocity_min_sd_mps: float = param(
        0.05, lo=0.0, hi=10.0, unit="m/s", doc="floor on the velocity std used (per axis; sAcc is often optimistic)"
    )
    velocity_max_sd_mps: float = param(
        1.0, lo=0.0, hi=100.0, unit="m/s", doc="use a velocity only when its std is below this"
    )


@dataclass(frozen=True)
class NhcConfig:
    enabled: bool = param(True, doc="apply the non-holonomic constraint (zero lateral and vertical velocity)")
    sigma_mps: float = param(0.1, lo=1e-3, hi=10.0, unit="m/s", doc="std of the lateral and vertical zero velocity (paper)")
    interval_s: float = param(
        0.1,
        lo=0.0,
        hi=10.0,
        unit="s",
        doc="minimum time between NHC updates (0: every IMU sample); its violations (suspension, slip) are "
        "correlated in time, so updating at 10 Hz rather than 50 Hz keeps the filter from over-confidence",
    )


@dataclass(frozen=True)
class OdometerConfig:
    pseudo_sigma_mps: float = param(0.3, lo=1e-3, hi=10.0, unit="m/s", doc="default std of the learned pseudo-odometer (paper)")
    wheel_sigma_mps: float = param(0.1, lo=1e-3, hi=10.0, unit="m/s", doc="default std of a wheel odometer (paper)")
    max_age_s: float = param(0.2, lo=0.0, hi=5.0, unit="s", doc="a speed older than this when it arrives is dropped (counted)")
    scale_init_sd: float = param(0.1, lo=1e-5, hi=1.0, doc="initial std of the pseudo-odometer scale factor error")
    offset_init_sd_mps: float = param(0.3, lo=1e-5, hi=10.0, unit="m/s", doc="initial std of the pseudo-odometer offset")
    scale_rw_per_sqrt_s: float = param(
        1e-3, lo=0.0, hi=1.0, unit="1/sqrt(s)", doc="random walk of the scale factor while it is estimated"
    )
    offset_rw_mps_per_sqrt_s: float = param(
        2e-3, lo=0.0, hi=1.0, unit="m/s/sqrt(s)", doc="random walk of the offset while it is estimated"
    )
    hold_after_gnss_s: float = param(
        1.0,
        lo=0.0,
        hi=60.0,
        unit="s",
        doc="scale and offset are estimated only within this time of a used GNSS fix, otherwise held",
    )
    pseudo_calibrate_only_with_gnss: bool = param(
        True,
        doc="within hold_after_gnss_s of a usable GNSS fix (type, std and latency accepted, whether or not the "
        "gate lets it in), the pseudo-odometer update corrects only its own scale and offset (a Schmidt "
        "'consider' update: zero gain for the navigation states), so a network error of ~1 m/s neither "
        "pulls the GNSS-aided velocity nor, by that, gets the fixes gated out; without fixes it is applied "
        "fully (scale and offset held)",
    )
    pseudo_calibration_in_outages: Literal["auto", "always", "never"] = param(
        "auto",
        doc="without a usable fix (beyond hold_after_gnss_s), apply the scale and offset learned with GNSS to the"
        " pseudo-odometer ('always'), use the network speed as it is ('never'), or apply them only while they"
        " have predicted the network's error better than no calibration, tested with the calibration of "
        "calibration_check_lag_s earlier ('auto', odonetd/nav/odo_calibration.py). 'never' suits a network "
        "whose errors are segment-long offsets (what the states fit before an outage does not hold in it), "
        "'always' one whose error is a stable scale/offset of the car",
    )
    outage_error_tau_s: float = param(
        5.0, lo=0.0, hi=3600.0, unit="s",
        doc="without a usable fix, the network's error beyond the calibration in use is a first-order Gauss-"
        "Markov process with this correlation time, started at zero when the fixes stop and estimated with "
        "the navigation states (the INS velocity GNSS left, NHC in turns, ZUPT), riding in the offset state; "
        "the learned offset is restored when fixes return. 0 = off (the network speed taken as white noise "
        "around the calibration). The network's errors are correlated over seconds (odonetd/speed/config.py "
        "pseudo_odo_sd_mps)",
    )
    outage_error_sd_mps: float = param(
        0.3, lo=1e-3, hi=10.0, unit="m/s", doc="steady-state std of that outage error (see outage_error_tau_s)"
    )
    outage_error_from_recent: bool = param(
        False,
        doc="the outage error's std is at least the RMS of the network's error against the GNSS-aided speed "
        "measured before the outage (odonetd/nav/odo_calibration.py, over calibration_check_window_s; counted "
        "pseudo_odo_outage_sd_raised): a network that has been off by metres per second on this drive is "
        "weighted as such, not as outage_error_sd_mps says (an adaptive measurement noise, Mohamed and "
        "Schwarz 1999)",
    )
    outage_refuse_above_mps: float = param(
        1.0, lo=0.0, hi=10.0, unit="m/s",
        doc="without a usable fix, the pseudo-odometer is not used at all (counted "
        "pseudo_odo_refused_in_outage; NHC and the wheel line stay), nor the network's standstill flag "
        "(counted zupt_refused_in_outage; the IMU-only detector's flag is used instead), while the mean of "
        "the network's error "
        "against the GNSS-aided speed measured before the outage (its bias on this drive, over "
        "calibration_check_window_s; none where the learned calibration is applied) is larger than this: "
        "an outage integrates a bias of metres per second into position, further than NHC alone lets it "
        "drift, while a zero-mean error of the same size averages out (0: never refused)",
    )
    outage_refuse_unverified: bool = param(
        True,
        doc="without a usable fix, the pseudo-odometer and the network's standstill flag are also not used "
        "(counted pseudo_odo_unverified_in_outage; NHC, the wheel line and the IMU-only standstill detector "
        "stay, as with outage_refuse_above_mps) while the network has been compared with the GNSS-aided "
        "speed on this drive for less than calibration_check_min_s: a network not yet checked on this car "
        "is of unknown depth, so an outage that comes that soon after the mounting is found is driven on "
        "NHC alone",
    )
    calibration_check_lag_s: float = param(
        30.0, lo=1.0, hi=3600.0, unit="s",
        doc="'auto': the calibration is judged by how well the scale/offset of this long ago predict the error now",
    )
    calibration_check_window_s: float = param(
        120.0, lo=1.0, hi=36000.0, unit="s", doc="'auto': time constant of the two mean squared errors compared"
    )
    calibration_check_ratio: float = param(
        0.5, lo=0.0, hi=1.0,
        doc="'auto': the calibration is used when its mean squared error is below this fraction of the raw speed's",
    )
    calibration_check_min_s: float = param(
        20.0, lo=0.0, hi=36000.0, unit="s", doc="'auto': seconds of comparison needed before the calibration is used"
    )


@dataclass(frozen=True)
class ZuptConfig:
    enabled: bool = param(True, doc="apply ZUPT and ZARU while the vehicle is flagged stationary")
    zupt_sigma_mps: float = param(0.1, lo=1e-4, hi=10.0, unit="m/s", doc="std of the zero velocity (paper)")
    zaru_sigma_deg_per_s: float = param(0.1, lo=1e-4, hi=10.0, unit="deg/s", doc="std of the zero angular rate (paper)")
    interval_s: float = param(
        0.1,
        lo=0.0,
        hi=10.0,
        unit="s",
        doc="time between ZUPT/ZARU updates (0: every sample); ZARU uses the mean rate over it",
    )
    gnss_moving_speed_mps: float = param(
        1.0,
        lo=0.1,
        hi=10.0,
        unit="m/s",
        doc="the network's standstill flag is not used while a fix of the last second has a GNSS speed above "
        "this (counted zupt_refused_gnss_moving): well above the speed noise of a receiver at rest, below any "
        "driving",
    )


@dataclass(frozen=True)
class GatingConfig:
    nis_threshold: float = param(
        3.84, lo=0.1, hi=1e6, doc="a component with y^2/S above this is rejected (3.84 = chi-square 1 dof, 95 %)"
    )
    gnss_nis_threshold: float = param(
        25.0, lo=0.1, hi=1e6, doc="the gate of the GNSS position components: y^2/S above this is rejected (25 = 5 sigma, "
        "PX4 EKF2's EKF2_GPS_P_GATE; RTK errors are correlated over seconds, a 2 sigma gate refuses good fixes)",
    )  # fmt: skip
    soft_after: int = param(
        5,
        lo=0,
        hi=1000,
        doc="after this many consecutive rejections of a component (0: never), the next one is used with its "
        "variance inflated so that its NIS equals the gate (protects against gate lock-out; counted)",
    )
    gnss_step_m: float = param(
        0.3,
        lo=0.01,
        hi=100.0,
        unit="m",
        doc="a GNSS innovation that steps by more than this (or 5 sigma) between consecutive fixes marks a "
        "glitch: whole fixes are left out until one passes the gate in every component (or gnss_glitch_s)",
    )
    gnss_drift_steps: int = param(
        3,
        lo=0,
        hi=1000,
        doc="this many consecutive GNSS steps (gnss_step_m), each within gnss_step_m of the one before, are the "
        "filter's velocity off, not a receiver's jump: position and velocity are reset to GNSS at once (counted "
        "gnss_drift_resets; 0: never). As after an IMU and GNSS gap, the fixes back while the velocity is not",
    )
    gnss_glitch_s: float = param(
        3.0,
        lo=0.0,
        hi=600.0,
        unit="s",
        doc="after a glitch, fixes are left out at most this long; then gated (and soft-used) again",
    )
    inflate_kinds: tuple[str, ...] = param(
        ("wheel_odo", "wheel_line", "gnss"),
        doc="update kinds whose run of soft_after rejections means the FILTER is off: the next one grows the "
        "variance of what it measures (a speed the velocity, a fix its position axis) until its NIS is just "
        "below the gate and is then used with its own variance (inflating R instead gives a gain near zero: a "
        "lock-out); counted gate_inflations. For 'gnss' (consistent fixes refused by a filter whose own "
        "states went wrong) only components within gnss_escape_max_m, and the consistency alarm then stands "
        "(frames degraded) until fixes pass the gate again",
    )
    gnss_escape_max_m: float = param(
        5.0,
        lo=0.0,
        hi=1e6,
        unit="m",
        doc="the GNSS lock-out escape takes back only components whose innovation is within this: what a filter "
        "off by integrity.inflate_velocity_sd_mps drifts in gnss_reset_after_s (0.5 m/s x 10 s); a receiver "
        "further off has jumped, and is left to the reset",
    )
    inflate_at_once_kinds: tuple[str, ...] = param(
        ("wheel_line",),
        doc="update kinds validated before they reach the filter (the wheel line's contrast, margin and "
        "confirmation): already their first rejection grows the velocity variances as inflate_kinds do (a "
        "validated speed refused says the filter is off)",
    )
    gnss_reset_after_s: float = param(
        10.0,
        lo=0.5,
        hi=3600.0,
        unit="s",
        doc="after GNSS is rejected this long without a fix used, position and velocity are reset to GNSS",
    )


@dataclass(frozen=True)
class MountingConfig:
    euler_deg: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="deg", doc="initial C_bv (IMU body to vehicle) as ZYX Euler (roll, pitch, yaw)", user=True,
    )
    status: Literal["none", "coarse", "fine"] = param(
        "none", doc="how well euler_deg is known: none (a guess), coarse (a few deg), fine (a fraction of a deg)", user=True,
    )
    sd_deg: tuple[float, float] = param(
        (0.0, 0.0), lo=0.0, hi=30.0, unit="deg",
        doc="std of euler_deg's pitch and yaw where it is known (e.g. the navigator's own after a calibration drive): the "
        "online states start with it; 0: the std of the status (init_sd_*)",
    )  # fmt: skip
    axes: str = param(
        "", doc="the installer's coarse orientation in words, the directions two IMU axes point in the vehicle, e.g. "
        "'x forward, z up' or 'x backward, z down' (upside down and turned); replaces euler_deg when given. With "
        "status none it is only checked against the rotation found while driving", user=True,
    )  # fmt: skip
    online: bool = param(True, doc="refine the pitch and heading mounting angles online (2 filter states)")
    search: bool = param(
        True, doc="with status none and nothing saved, find the whole rotation while driving (odonetd.nav.mount_search): "
        "body attitude by velocity matching, the forward axis from the velocity direction; NHC and the odometers wait for it",
    )  # fmt: skip
    search_min_speed_mps: float = param(
        3.0, lo=0.5, hi=30.0, unit="m/s", doc="the search takes the velocity direction only above this speed"
    )
    search_max_turn_deg_per_s: float = param(
        3.0, lo=0.1, hi=90.0, unit="deg/s", doc="and only while the yaw rate is below this (side slip in turns)"
    )
    search_time_s: float = param(5.0, lo=0.5, hi=600.0, unit="s", doc="straight driving the search averages over")
    search_max_spread_deg: float = param(
        5.0, lo=0.1, hi=45.0, unit="deg", doc="largest rms spread of the velocity directions for the search to conclude"
    )
    search_min_time_at_loss_s: float = param(
        2.5, lo=0.0, hi=600.0, unit="s",
        doc="when the fixes stop (dead reckoning) before the search has its search_time_s, it concludes with the "
        "epochs it has if they span this and their directions' std (spread over root n) is below coarse_below_deg (counted "
        "nav.mounting_found_at_gnss_loss): an outage is then driven with NHC and the odometers; half of "
        "search_time_s (0: the search waits for the fixes)",
    )
    prior_tolerance_deg: float = param(
        30.0, lo=1.0, hi=180.0, unit="deg", doc="the rotation found and the axes given may differ by this much before "
        "it is counted (nav.mounting_prior_disagrees) and logged; the rotation found is used",
    )  # fmt: skip

    def __post_init__(self) -> None:
        if self.axes:
            from odonetd.nav.mount_search import axes_to_dcm

            axes_to_dcm(self.axes, "axes")  # ValueError: the loader names the file and section
    init_sd_none_deg: float = param(5.0, lo=0.01, hi=30.0, unit="deg", doc="initial std of the online states for status none")
    init_sd_coarse_deg: float = param(2.0, lo=0.01, hi=30.0, unit="deg", doc="initial std for status coarse")
    init_sd_fine_deg: float = param(0.3, lo=0.001, hi=30.0, unit="deg", doc="initial std for status fine")
    coarse_below_deg: float = param(2.0, lo=0.001, hi=30.0, unit="deg", doc="status coarse once both stds are below this")
    fine_below_deg: float = param(0.5, lo=0.001, hi=30.0, unit="deg", doc="status fine once both stds are below this")
    rw_deg_per_sqrt_h: float = param(
        0.1, lo=0.0, hi=100.0, unit="deg/sqrt(h)", doc="random walk of the mounting angles while estimated"
    )


@dataclass(frozen=True)
class InitConfig:
    level_window_s: float = param(1.0, lo=0.1, hi=60.0, unit="s", doc="stationary IMU averaging time for roll and pitch")
    static_speed_mps: float = param(
        0.2, lo=0.0, hi=2.0, unit="m/s", doc="GNSS speed below which the vehicle counts as stationary for levelling"
    )
    static_gyro_max_deg_per_s: float = param(
        3.0, lo=0.01, hi=90.0, unit="deg/s", doc="largest bias-free rate norm allowed in the levelling window"
    )
    static_accel_sd_max_mps2: float = param(
        0.5, lo=0.001, hi=10.0, unit="m/s^2", doc="largest specific force std allowed in the levelling window"
    )
    course_speed_mps: float = param(
        2.0, lo=0.3, hi=50.0, unit="m/s", doc="GNSS speed above which the course gives the vehicle heading"
    )
    course_baseline_s: float = param(
        0.4, lo=0.05, hi=5.0, unit="s", doc="time between the two positions that give the course when velocity is missing"
    )
    course_consistency_deg: float = param(
        5.0, lo=0.1, hi=90.0, unit="deg", doc="two successive course estimates must agree this well"
    )
    in_motion_dv_mps: float = param(
        3.0, lo=0.5, hi=50.0, unit="m/s", doc="mounting unknown and moving: the in-motion alignment concludes once the "
        "horizontal GNSS velocity has changed this much (turning or speeding up)",
    )  # fmt: skip
    in_motion_window_s: float = param(
        30.0, lo=5.0, hi=600.0, unit="s", doc="the in-motion alignment restarts its window after this (gyro bias)"
    )
    level_sd_deg: float = param(2.0, lo=0.01, hi=30.0, unit="deg", doc="initial roll/pitch std after levelling")
    heading_sd_deg: float = param(3.0, lo=0.01, hi=90.0, unit="deg", doc="initial heading std from the GNSS course")
    position_sd_m: float = param(0.0, lo=0.0, hi=1e4, unit="m", doc="initial position std (0: the fix's own std)")
    velocity_sd_mps: float = param(0.3, lo=1e-3, hi=100.0, unit="m/s", doc="initial velocity std")
    estimate_gyro_bias: bool = param(True, doc="take the initial gyro bias from the stationary levelling window")
    measure_over_restored: bool = param(
        True,
        doc="with estimate_gyro_bias, a stationary start measures the gyro bias even where the saved state has "
        "one, and the measurement replaces it with its own std (the saved one is the filter's estimate at the"
        " end of the last drive, and a MEMS gyro's bias moves from one power-up to the next); off: the saved "
        "bias and its std are kept",
    )
    gyro_bias_deg_per_s: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="deg/s", doc="initial gyro bias (body frame) when none is restored or estimated"
    )
    accel_bias_mps2: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="m/s^2", doc="initial accel bias (body frame) when none is restored"
    )


@dataclass(frozen=True)
class CovarianceConfig:
    min_variance: float = param(1e-14, lo=0.0, hi=1.0, doc="floor on every diagonal element of P")
    pd_check_every: int = param(50, lo=1, hi=100000, doc="check P positive definite (Cholesky) every this many propagations")
    propagate_interval_s: float = param(
        0.1, lo=0.0, hi=1.0, unit="s",
        doc="the covariance is propagated over at most this long at once, and before any measurement uses it; "
        "the strapdown integrates every sample (PX4 EKF2 predicts the covariance on down-sampled IMU data). "
        "0: every sample",
    )


@dataclass(frozen=True)
class IntegrityConfig:
    """Filter consistency monitor (:mod:`odonetd.nav.integrity`; Groves 2013, 17.3-17.4): the
    normalised innovation squared (NIS, y^2/S before the update) of each NHC component is averaged
    over a sliding window; a consistent filter keeps it near 1 (chi-square 1 dof), so a mean far
    above its bound means the covariance no longer covers the real error (an IMU fault the gating
    only partly sees). The bounds are far above the chi-square 99.9 % bound of the window mean
    (about 2) because real NHC violations (slip, suspension, a road grade against a mounting pitch
    error) are correlated in time, so a healthy filter on a real car reaches window means of
    tens, while a gyro bias step of a fraction of a deg/s reaches hundreds and a stuck gyro axis
    thousands (the figures: docs/studies/parameter-studies.md). The vertical bound is higher: suspension and grade make that component the
    least reliable (Groves 2013, 16.4.4)."""

    enabled: bool = param(True, doc="run the consistency monitor (flags the solution, inflates the covariance)")
    window_s: float = param(2.0, lo=0.2, hi=60.0, unit="s", doc="sliding window of the NHC NIS means")
    min_samples: int = param(10, lo=1, hi=10000, doc="a window mean is judged only with at least this many updates")
    nhc_nis_max: tuple[float, float] = param(
        (50.0, 200.0), lo=1.0, hi=1e9, doc="bound on the window mean NIS of the NHC (lateral, vertical) component"
    )
    gross_factor: float = param(
        20.0, lo=1.0, hi=1e6, doc="a window mean above this times its bound is a gross failure: speed 'not available'"
    )
    clear_s: float = param(
        3.0, lo=0.0, hi=600.0, unit="s",
        doc="the alarm clears once the NHC means have been within bounds this long and GNSS has "
        "confirmed the filter (clear_fixes fixes taken whole in the horizontal) in that time",
    )
    clear_fixes: int = param(5, lo=0, hi=1000, doc="fixes taken whole within clear_s needed to clear the alarm")
    recover: bool = param(
        True, doc="on an alarm, inflate the velocity, attitude and gyro bias variances so the filter can take GNSS again"
    )
    recover_every_s: float = param(
        5.0, lo=0.1, hi=600.0, unit="s", doc="while the alarm condition persists the inflation is repeated this often"
    )
    reset_after_s: float = param(
        3.0, lo=0.5, hi=3600.0, unit="s",
        doc="while the alarm stands, position and velocity are reset to GNSS after fixes are rejected this long "
        "(instead of gating.gnss_reset_after_s): the filter, not the receiver, is then known to be off",
    )
    inflate_velocity_sd_mps: float = param(0.5, lo=0.0, hi=100.0, unit="m/s", doc="velocity std at least this after an inflation")
    inflate_level_sd_deg: float = param(1.0, lo=0.0, hi=90.0, unit="deg", doc="roll/pitch std at least this after an inflation")
    inflate_heading_sd_deg: float = param(5.0, lo=0.0, hi=180.0, unit="deg", doc="heading std at least this after an inflation")
    inflate_gyro_bias_sd_deg_per_s: float = param(
        0.3, lo=0.0, hi=10.0, unit="deg/s", doc="gyro bias std at least this after an inflation"
    )


@dataclass(frozen=True)
class NavConfig:
    """Root of the navigation core's configuration (composed into the daemon's config as ``nav``)."""

    imu: ImuNoiseConfig = section(ImuNoiseConfig, "IMU noise and bias model")
    lever_arms: LeverArmConfig = section(LeverArmConfig, "lever arms from the IMU, vehicle frame")
    gnss: GnssUpdateConfig = section(GnssUpdateConfig, "GNSS position and velocity updates")
    nhc: NhcConfig = section(NhcConfig, "non-holonomic constraint")
    odometer: OdometerConfig = section(OdometerConfig, "forward speed updates (pseudo-odometer and wheel odometer)")
    zupt: ZuptConfig = section(ZuptConfig, "zero velocity and zero angular rate updates")
    gating: GatingConfig = section(GatingConfig, "innovation gating")
    mounting: MountingConfig = section(MountingConfig, "IMU-to-vehicle mounting rotation")
    init: InitConfig = section(InitConfig, "initial alignment")
    covariance: CovarianceConfig = section(CovarianceConfig, "covariance conditioning")
    integrity: IntegrityConfig = section(IntegrityConfig, "filter consistency (integrity) monitor")
