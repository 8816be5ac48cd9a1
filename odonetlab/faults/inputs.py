"""Input bytes from the simulator, and sensor faults injected into them.

A simulated drive (:func:`odonetd.sim.simulate`) is written as a drive folder and turned into
the bytes the box's two serial ports carry by the project's own converter
(:func:`odonetd.io.drive_stream.drive_stream`): IMU_SAMPLE / PPS_SYNC / DEVICE_INFO frames of the
firmware protocol at 50 Hz, and UBX NAV-PVT + NAV-HPPOSLLH per fix. So everything reaches the
daemon through its real parsers.

Sensor faults come from two places, as on a real box:

- the physics, from the simulator: a stuck axis, a gyro bias step (:class:`odonetd.sim.ImuFault`),
  a saturated axis (``ImuErrors.gyro_range_rad_s``), a GNSS jump and fix-type segments
  (:class:`odonetd.sim.GnssConfig`);
- what the firmware and the receiver put on the wire, applied to the frames afterwards:
  the saturation status bits the IMU firmware sets when a raw sample reaches its range
  (:func:`flag_saturation`), a stuck axis held bit-exact (:func:`stuck_axis`, as a sensor that
  stopped updating repeats its last register value), fixes stamped with a wrong time
  (:func:`wrong_fix_time`).

Drive time ``t`` (0 at the start of the scenario) is ``t_rx - RX0_S`` of a record, up to the
few milliseconds of simulated serial latency; fault windows are given in drive time.
"""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from firmware_protocol.imu_link import ImuSample, ImuStatus, decode_frame, encode
from odonetd.gnss.fix import GnssFix
from odonetd.gnss.ubx_fix import encode_nav_hpposllh, encode_nav_pvt
from odonetd.io.demo import ANTENNA_FROM_IMU_V, IMU_FROM_AXLE_V, MOUNTING_DEG
from odonetd.io.drive_stream import DEFAULT_GPS0_S, StreamRecord, StreamTiming, drive_fixes, drive_stream

GPS0_S = DEFAULT_GPS0_S
RX0_S = StreamTiming().rx0_s

_GYRO_SAT = (ImuStatus.GYRO_SAT_X, ImuStatus.GYRO_SAT_Y, ImuStatus.GYRO_SAT_Z)
_ACCEL_SAT = (ImuStatus.ACCEL_SAT_X, ImuStatus.ACCEL_SAT_Y, ImuStatus.ACCEL_SAT_Z)


def fault_scenario():
    """The drive of the sensor-fault tests (about 72 s): a stop for the levelling (0-6 s), a start
    and a gentle turn (yaw rate 0.2 rad/s), a straight stretch at 12 m/s (about 30-50 s, where the
    faults are injected), a sharp turn (0.48 rad/s, about 50-55 s: it saturates a gyro of
    +-0.35 rad/s), a straight, a stop."""
    from odonetd.sim import Scenario, accelerate, brake, cruise, stop, turn

    segs = [stop(6.0), accelerate(12.0, 1.5), turn(60, radius_m=60.0), cruise(20.0), turn(90, radius_m=25.0),
            cruise(6.0), brake(0.0, 2.5), stop(2.0)]
    return Scenario("reliability", tuple(segs), heading0_rad=0.3)


def long_scenario(duration_s: float, seed: int = 11):
    """A random plausible drive of at least ``duration_s`` (the soak test)."""
    from odonetd.sim import random_drive

    return random_drive(seed, duration_s, max_speed_mps=22.0)


def simulate_drive(folder: str | Path, scenario=None, *, imu_errors=None, gnss_cfg=None, seed: int = 5):
    """Simulate ``scenario`` (default :func:`fault_scenario`) with a consumer MEMS IMU mounted as
    in the demo; write it as a drive folder in ``folder`` and load it back.
    Returns ``(Drive, SimResult)``."""
    from odonetd.data.drive import load_drive
    from odonetd.sim import GnssConfig, ImuErrors, LeverArms, simulate, to_drive_folder

    res = simulate(
        scenario if scenario is not None else fault_scenario(),
        imu_errors if imu_errors is not None else consumer_imu(),
        gnss_cfg if gnss_cfg is not None else GnssConfig(),
        mounting=np.radians(MOUNTING_DEG),
        lever_arms=LeverArms(IMU_FROM_AXLE_V, ANTENNA_FROM_IMU_V),
        seed=seed,
    )
    folder = Path(folder)
    to_drive_folder(res, folder)
    return load_drive(folder), res


def consumer_imu(**overrides):
    from odonetd.sim import ImuErrors

    # light road vibration: within the filter's default IMU noise model (the demo's heavier
    # vibration is not, and its filter then gates most RTK fixes even without a fault)
    base = dict(vibration_accel_rms_mps2=0.03, vibration_gyro_rms_rad_s=0.0005)
    base.update(overrides)
    return ImuErrors.consumer_mems(**base)


def records_of(drive, timing: StreamTiming | None = None) -> list[StreamRecord]:
    """The receive-ordered records (note, imu, gnss) of ``drive``."""
    return drive_stream(drive, timing)


def box_config(onnx_path: str | Path, card_path: str | Path, **sections) -> dict:
    """The config mapping of the simulated box (its mounting and lever arms are known, as in the
    demo) with the given model; ``sections`` are merged into the top-level sections."""
    m: dict = {
        "speed": {"pseudo_odo_sd_mps": 3.0,
                  "model": {"onnx_path": str(onnx_path), "card_path": str(card_path)}},
        "nav": {"imu": {"sample_convention": "average"},
                "lever_arms": {"gnss_antenna_v_m": list(ANTENNA_FROM_IMU_V),
                               "wheel_point_v_m": [-x for x in IMU_FROM_AXLE_V]},
                "mounting": {"euler_deg": list(MOUNTING_DEG), "status": "fine"}},
    }
    for k, v in sections.items():
        if isinstance(v, dict):
            m.setdefault(k, {}).update(v)
        else:
            m[k] = v
    return m


# ---------------------------------------------------------------------------------------------
# Wire-level transforms of the records


def drive_time(r: StreamRecord) -> float:
    return r.t_rx - RX0_S


def map_imu_samples(records: Iterable[StreamRecord], fn: Callable[[float, ImuSample], ImuSample]) -> list[StreamRecord]:
    """Apply ``fn(drive_time, sample) -> sample`` to every IMU_SAMPLE frame (re-encoded)."""
    out = []
    for r in records:
        if r.source == "imu":
            msg = decode_frame(r.data)
            if isinstance(msg, ImuSample):
                new = fn(drive_time(r), msg)
                if new is not msg:
                    r = StreamRecord("imu", r.t_rx, encode(new))
        out.append(r)
    return out


def flag_saturation(records, gyro_range_rad_s: float = float("inf"), accel_range_mps2: float = float("inf")):
    """Set the GYRO_SAT_* / ACCEL_SAT_* status bits where a value reached its range, as the IMU
    firmware does (SPEC.md). Returns ``(records, number of flagged samples)``."""
    n = [0]

    def fn(t, m: ImuSample) -> ImuSample:
        bits = ImuStatus(0)
        for i in range(3):
            if abs(m.omega_ib_b[i]) >= gyro_range_rad_s - 2e-6:
                bits |= _GYRO_SAT[i]
            if abs(m.f_ib_b[i]) >= accel_range_mps2 - 2e-5:
                bits |= _ACCEL_SAT[i]
        if not bits:
            return m
        n[0] += 1
        return dataclasses.replace(m, status=m.status | bits)

    out = map_imu_samples(records, fn)
    return out, n[0]


def stuck_axis(records, sensor: str, axis: int, t0: float, t1: float = float("inf")):
    """Hold ``sensor`` ("gyro"/"accel") ``axis`` bit-exact at its last value before ``t0`` until ``t1``."""
    held: list[float] = []
    attr = "omega_ib_b" if sensor == "gyro" else "f_ib_b"

    def fn(t, m: ImuSample) -> ImuSample:
        v = list(getattr(m, attr))
        if t < t0:
            held[:] = [v[axis]]
            return m
        if t >= t1 or not held:
            return m
        v[axis] = held[0]
        return dataclasses.replace(m, **{attr: tuple(v)})

    return map_imu_samples(records, fn)


def _pvt_itow_ms(data: bytes) -> int | None:
    """iTOW of the NAV-PVT at the start of a GNSS record (class 0x01, id 0x07)."""
    if len(data) >= 10 and data[:4] == b"\xb5\x62\x01\x07":
        return struct.unpack_from("<I", data, 6)[0]
    return None


def map_fixes(records, drive, fn: Callable[[float, GnssFix], "GnssFix | bytes | None"], gps0_s: float = GPS0_S):
    """Re-encode each GNSS record from its fix through ``fn(drive_time, fix)``, which returns a
    fix (encoded as NAV-PVT + NAV-HPPOSLLH), raw bytes (sent as they are) or None (dropped)."""
    by_itow = {int(round((f.t_s % 604800) * 1000)): f for f in drive_fixes(drive.gnss, gps0_s)}
    out = []
    for r in records:
        if r.source == "gnss":
            itow = _pvt_itow_ms(r.data)
            fix = by_itow.get(itow) if itow is not None else None
            if fix is not None:
                new = fn(fix.t_s - gps0_s, fix)
                if new is None:
                    continue
                if isinstance(new, GnssFix):
                    if new is fix:
                        out.append(r)
                        continue
                    new = encode_nav_pvt(new) + encode_nav_hpposllh(new)
                r = StreamRecord("gnss", r.t_rx, new)
        out.append(r)
    return out


def wrong_fix_time(records, drive, t0: float, t1: float, offset_s: float):
    """Fixes of drive time [t0, t1) stamped ``offset_s`` off (a receiver with a wrong time)."""
    def fn(t, f: GnssFix):
        return dataclasses.replace(f, t_s=f.t_s + offset_s) if t0 <= t < t1 else f

    return map_fixes(records, drive, fn)


def imu_frames(records) -> bytes:
    return b"".join(r.data for r in records if r.source == "imu")


__all__ = [
    "GPS0_S", "RX0_S", "box_config", "consumer_imu", "drive_time", "fault_scenario", "flag_saturation",
    "imu_frames", "long_scenario", "map_fixes", "map_imu_samples", "records_of", "simulate_drive",
    "stuck_axis", "wrong_fix_time",
]
