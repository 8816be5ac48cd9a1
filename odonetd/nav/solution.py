"""What the navigator gives out: its mode, the full solution, the speed and the speed track.

:class:`NavSolution` is everything the filter knows at one instant (the daemon's status frames and
logs, the evaluation); :class:`SpeedSolution` is the part a speed frame needs, cheap enough for
every sample; :class:`SpeedTrack` is the forward speed as :mod:`odonetd.speed.wheel_line` learns from.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Literal

import numpy as np

from odonetd.nav.integrity import IntegrityLevel

Array = np.ndarray
MountingStatus = Literal["none", "coarse", "fine"]  # as u-blox reports its IMU-mount alignment
SpeedSource = Literal["pseudo", "wheel", "wheel_line"]
StandstillSource = Literal["detector", "pseudo", "imu"]  # an outside detector, the network's own flag, the box's IMU detector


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
