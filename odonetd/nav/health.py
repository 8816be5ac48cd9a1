"""Health of the navigation filter: per-update acceptance counters and innovation test ratios.

The test ratio of an update is ``max_i(NIS_i) / gate`` over its components (PX4 style: below 0.5
normal, above 1 rejected). ``NavHealth`` is a frozen snapshot; the navigator keeps the mutable
counters in :class:`HealthCounters`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

UPDATE_KINDS = ("gnss", "gnss_velocity", "nhc", "pseudo_odo", "wheel_odo", "wheel_line", "zupt", "zaru")

INPUT_COUNTERS = (
    "imu_bad",  # non-finite IMU sample (skipped)
    "imu_out_of_order",  # IMU time not after the previous sample (skipped)
    "imu_gaps",  # gap longer than imu.max_gap_s (not integrated across)
    "gnss_bad",  # non-finite position (skipped)
    "gate_inflations",  # lock-out escapes: covariance grown after gating.soft_after rejections (gating.inflate_kinds: a real wheel odometer, GNSS)
    "gnss_fix_type_refused",  # fix type not allowed
    "gnss_sd_too_large",  # reported (or fallback) std above gnss.max_sd_m
    "gnss_velocity_sd_too_large",  # reported velocity std (sAcc) above gnss.velocity_max_sd_mps
    "gnss_sd_fallback",  # fix without std, configured fallback used
    "gnss_too_late",  # older than gnss.max_latency_s when it arrived (dropped)
    "gnss_resets",  # position/velocity reset to GNSS after a long rejection streak
    "gnss_steps",  # GNSS glitches: the innovation stepped between fixes (fixes left out until back in the gate)
    "gnss_drift_resets",  # position/velocity reset to GNSS: the innovation stepped along one line (the filter's velocity off)
    "speed_bad",  # non-finite or negative std speed (skipped)
    "speed_too_late",  # older than odometer.max_age_s (dropped)
    "speed_before_init",  # arrived before the filter was aligned (dropped)
    "covariance_repairs",  # P had to be floored or made positive definite
    "integrity_alarms",  # consistency monitor: episodes of NHC innovations persistently outside their covariance
    "integrity_failures",  # ... of which grossly so (speed not to be used)
    "integrity_inflations",  # its recovery step: velocity/attitude/gyro bias covariance inflated
    "speed_mounting_unknown",  # odometer speeds left out while the mounting is searched (odonetd.nav.mount_search)
    "imu_noise_raised",  # the process noise raised to the IMU noise measured at a standstill (odonetd.nav.imu_noise)
    "pseudo_odo_refused_in_outage",  # the network's recent error too large to use it in this outage
    "pseudo_odo_unverified_in_outage",  # the network not yet compared with GNSS for long enough on this drive: not used in this outage
    "zupt_refused_in_outage",  # a standstill flagged by the network not used: the network is refused in this outage
    "zupt_refused_gnss_moving",  # a standstill flagged by the network not used: GNSS measures the car moving
    "pseudo_odo_outage_sd_raised",  # an outage's network error std raised to its measured RMS (odometer.outage_error_from_recent)
    "mounting_found",  # the search concluded (the rotation set, status coarse)
    "mounting_found_at_gnss_loss",  # ... of those, concluded early because the fixes stopped (mounting.search_min_time_at_loss_s)
    "mounting_prior_disagrees",  # ... more than nav.mounting.prior_tolerance_deg from the installer's axes
)


@dataclass(frozen=True)
class UpdateHealth:
    accepted: int  # updates with at least one component used (accepted or inflated)
    rejected_components: int  # components refused by the NIS gate
    components: int  # components tested
    inflated_components: int  # used with inflated variance after a run of rejections (gating.soft_after)
    test_ratio: float  # last update's max NIS / gate (nan before the first)
    test_ratio_max: float  # largest test ratio seen
    last_t_s: float  # time of the last update with a component used (nan if none)


@dataclass(frozen=True)
class NavHealth:
    updates: dict[str, UpdateHealth]
    counters: dict[str, int]

    def __getitem__(self, kind: str) -> UpdateHealth:
        return self.updates[kind]


@dataclass
class _Stats:
    accepted: int = 0
    rejected_components: int = 0
    components: int = 0
    inflated_components: int = 0
    test_ratio: float = float("nan")
    test_ratio_max: float = 0.0
    last_t_s: float = float("nan")


@dataclass
class HealthCounters:
    stats: dict[str, _Stats] = field(default_factory=lambda: {k: _Stats() for k in UPDATE_KINDS})
    counters: dict[str, int] = field(default_factory=lambda: {k: 0 for k in INPUT_COUNTERS})

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] += n

    def record(
        self, kind: str, t_s: float, max_nis: float, gate: float, n_components: int, n_accepted: int, n_inflated: int = 0
    ) -> None:
        s = self.stats[kind]
        ratio = max_nis / gate
        s.test_ratio = ratio
        if ratio > s.test_ratio_max:
            s.test_ratio_max = ratio
        s.components += n_components
        s.rejected_components += n_components - n_accepted
        s.inflated_components += n_inflated
        if n_accepted or n_inflated:
            s.accepted += 1
            s.last_t_s = t_s

    def snapshot(self) -> NavHealth:
        return NavHealth(
            updates={
                k: UpdateHealth(
                    s.accepted, s.rejected_components, s.components, s.inflated_components, s.test_ratio,
                    s.test_ratio_max, s.last_t_s,
                )  # fmt: skip
                for k, s in self.stats.items()
            },
            counters=dict(self.counters),
        )
