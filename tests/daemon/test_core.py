"""The processing core on the demo's simulated drive, as recorded bytes: determinism, the speed
it puts on CAN, and bad input of every class (counted, flagged degraded, never a crash)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_protocol import can_frames as cf
from firmware_protocol.imu_link import ImuSample, PpsSync, decode_frame, encode
from odonetd.config import config_from_mapping
from odonetd.core import ProcessingCore, load_model
from odonetd.data.drive import load_drive
from odonetd.gnss.ubx_fix import encode_nav_hpposllh, encode_nav_pvt
from odonetd.io.can_output import OutFrame
from odonetd.io.demo import ANTENNA_FROM_IMU_V, IMU_FROM_AXLE_V, MOUNTING_DEG, OUTAGE_S
from odonetd.io.drive_stream import DEFAULT_GPS0_S, StreamRecord, drive_fixes
from odonetd.recorder import read_recording

from daemon_helpers import with_model

GPS0 = DEFAULT_GPS0_S


def demo_cfg(tiny_model, **extra):
    # the stand-in model is no speedometer: give its pseudo-odometer little weight
    m = {"speed": {"pseudo_odo_sd_mps": 3.0}, "nav": {"imu": {"sample_convention": "average"}, "lever_arms": {"gnss_antenna_v_m": list(ANTENNA_FROM_IMU_V),
                                "wheel_point_v_m": [-x for x in IMU_FROM_AXLE_V]},
                 "mounting": {"euler_deg": list(MOUNTING_DEG), "status": "fine"}}}
    for k, v in extra.items():
        m.setdefault(k, {}).update(v)
    return config_from_mapping(with_model(m, *tiny_model))


@pytest.fixture(scope="module")
def drive(sim_drive):
    return load_drive(sim_drive[0])


@pytest.fixture(scope="module")
def records(sim_drive):
    return [StreamRecord(r.source, r.t_rx, r.payload) for r in read_recording(sim_drive[1])]


def run(cfg, records, until_s: float | None = None, core=None):
    core = core or ProcessingCore(cfg, load_model(cfg))
    frames: list[OutFrame] = []
    for r in records:
        if r.source == "note":
            continue
        if until_s is not None and r.t_rx - 1000.0 > until_s:
            break
        frames += [o for o in core.feed(r.source, r.data, r.t_rx) + core.tick(r.t_rx) if isinstance(o, OutFrame)]
    return core, frames


def speeds(frames):
    out = []
    for f in frames:
        if f.name == "speed":
            out.append((f.t_s - GPS0, cf.decode_speed(f.data)))
    return out


def test_same_input_gives_the_same_output_bits(tiny_model, records):
    cfg = demo_cfg(tiny_model)
    _, a = run(cfg, records, until_s=40)
    _, b = run(cfg, records, until_s=40)
    assert len(a) > 1500
    assert [(f.t_s, f.can_id, f.data) for f in a] == [(f.t_s, f.can_id, f.data) for f in b]


def test_speed_frames_at_the_configured_rate_and_close_to_the_truth(tiny_model, records, drive):
    cfg = demo_cfg(tiny_model)
    core, frames = run(cfg, records)
    sp = speeds(frames)
    t = np.array([s[0] for s in sp])
    # 50 Hz on the navigation time base, alive counters incrementing mod 16
    synced = t[(t > 5) & (t < 110)]
    assert np.allclose(np.diff(synced), 0.02, atol=1e-3)
    counters = [s[1].counter for s in sp]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
    st = [f for f in frames if f.name == "status"]
    assert 110 <= len(st) <= 125  # 1 Hz over 117 s (+ one at the start of each time base)
    # GNSS-aided speed of the filter against the truth (the tiny model only matters in the outage)
    # every valid frame while the drive has GNSS, up to its outage (demo.OUTAGE_S; after it the stand-in
    # model has let the filter drift too far for the last 15 s of the drive), whatever the flags say
    ok = [(ti, s.speed_mps) for ti, s in sp if s.valid and 20 < ti < OUTAGE_S[0]]
    tt, v = np.array(ok).T
    ref = drive.speed_ref.at(tt)
    err = np.abs(v - ref)[np.isfinite(ref)]
    rmse = float(np.sqrt(np.mean(err**2)))
    assert rmse < 0.35 and np.median(err) < 0.25, (rmse, np.median(err))  # measured 0.22, 0.16
    assert core.input_errors() == 0
    assert core.health.get("time.pps_paired") > 80  # none in the 30 s without receiver messages


def _imu_msgs(records):
    for i, r in enumerate(records):
        if r.source == "imu":
            yield i, decode_frame(r.data)


def test_corrupt_and_truncated_imu_frames_are_counted_and_skipped(tiny_model, records):
    cfg = demo_cfg(tiny_model)
    bad = list(records)
    rng = np.random.default_rng(1)
    hit = 0
    for i, msg in _imu_msgs(records):
        if isinstance(msg, ImuSample) and 1020 < bad[i].t_rx < 1030 and rng.random() < 0.2:
            data = bytearray(bad[i].data)
            if hit % 2:
                data[rng.integers(10, len(data))] ^= 0x40  # a bit flip
            else:
                data = data[: rng.integers(3, len(data))]  # truncated
            bad[i] = StreamRecord("imu", bad[i].t_rx, bytes(data))
            hit += 1
    core, frames = run(cfg, bad, until_s=40)
    lc = core.imu_decoder.counters
    assert hit > 50
    assert lc.bad_checksum + lc.bad_length > 0 and lc.sequence_gap >= hit // 2
    assert core.input_errors() > 0
    sp = speeds(frames)
    assert sp[-1][0] > 39  # kept running
    assert core.health.get("imu.gaps") == 0  # single missing samples are not gaps


def test_ubx_with_bad_checksums_is_counted(tiny_model, records):
    cfg = demo_cfg(tiny_model)
    bad = list(records)
    n = 0
    for i, r in enumerate(bad):
        if r.source == "gnss" and 1020 < r.t_rx < 1030:
            data = bytearray(r.data)
            data[20] ^= 0xFF
            bad[i] = StreamRecord("gnss", r.t_rx, bytes(data))
            n += 1
    core, frames = run(cfg, bad, until_s=40)
    assert core.ubx.counters.bad_checksum >= n
    assert core.health.get("gnss.ubx.bad_checksum") >= n
    late = [s for t, s in speeds(frames) if 25 < t < 28]
    assert late and not any(s.gnss_aided for s in late[-5:])  # no GNSS for 10 s: not GNSS-aided
    assert all(s.valid for s in late)


def _with_fix(records, drive, change):
    """Records with the GNSS re-encoded from the drive's fixes, ``change(fix) -> fix | None``."""
    fixes = {round(f.t_s, 3): f for f in drive_fixes(drive.gnss, GPS0)}
    out = []
    for r in records:
        if r.source == "gnss":
            t = round(r.t_rx - 1000.0 - 0.040 + GPS0, 3)
            f = change(fixes[t]) if t in fixes else None
            if f is None:
                continue
            r = StreamRecord("gnss", r.t_rx, encode_nav_pvt(f) + encode_nav_hpposllh(f))
        out.append(r)
    return out


def test_fixes_with_huge_standard_deviation_are_refused_and_output_degrades(tiny_model, records, drive):
    cfg = demo_cfg(tiny_model)

    def huge(f):
        if f.t_s - GPS0 > 20:
            return dataclasses.replace(f, sd_ned_m=np.array([80.0, 80.0, 150.0]))
        return f

    core, frames = run(cfg, _with_fix(records, drive, huge), until_s=60)
    assert core.nav.health.counters["gnss_sd_too_large"] > 100
    tail = [s for t, s in speeds(frames) if t > 50]
    assert tail and not any(s.gnss_aided for s in tail)


def test_nan_in_the_imu_is_counted_and_flags_degraded(tiny_model, records):
    cfg = demo_cfg(tiny_model)
    core = ProcessingCore(cfg, load_model(cfg))
    head = [r for r in records if r.t_rx < 1030.0]
    tail = [r for r in records if r.t_rx >= 1030.0]
    run(cfg, head, core=core)
    last_fw = max(m.t_fw_us for _, m in _imu_msgs(head) if isinstance(m, ImuSample))
    nan = ImuSample(t_fw_us=last_fw + 10_000, omega_ib_b=(math.nan, 0.0, 0.0), f_ib_b=(0.0, 0.0, -9.8))
    core.feed_imu_sample(nan, 1030.0)
    assert core.health.get("imu.non_finite") == 1
    _, frames = run(cfg, tail, until_s=40, core=core)
    sp = speeds(frames)
    assert all(s.degraded for t, s in sp if t < 31.5)
    assert any(s.valid and not s.degraded for t, s in sp if t > 35)
    assert core.input_errors() == 1


def test_five_second_gap_is_bridged_counted_and_flagged(tiny_model, records):
    cfg = demo_cfg(tiny_model)
    gap = [r for r in records if not (r.source == "imu" and 1030.0 < r.t_rx < 1035.0)]
    core, frames = run(cfg, gap, until_s=90)
    assert core.health.get("imu.gaps") == 1
    sp = speeds(frames)
    during = [s for t, s in sp if 1030.3 - 1000 < t < 1034.8 - 1000]
    assert during and all(not s.valid and s.speed_mps is None for s in during)  # 'not available'
    after = [s for t, s in sp if 35.1 < t < 36.5]
    assert after and all(s.degraded for s in after)
    # until the filter takes GNSS again the speed is flagged, never sent as good while fixes are refused
    later = [s for t, s in sp if 40 < t < 45]
    assert later and all(s.degraded or s.gnss_aided for s in later)
    # some seconds later, before the demo drive's GNSS outage, it is GNSS-aided and good again
    assert OUTAGE_S[0] > 70
    back = [s for t, s in sp if 60 < t < 70]
    assert any(s.valid and not s.degraded and s.gnss_aided for s in back)
    assert core.health.states["imu.stream"] == "streaming"  # silent during the gap, logged once each way
    assert core.health.get("out.speed_not_available") >= 200


def test_silent_in_s_says_when_the_tick_starts_to_have_work(tiny_model, records):
    """The daemon's tick sleeps until the IMU could turn silent (``Daemon._tick_sleep_s``): the core
    says when that is, and its tick makes nothing before and the 'not available' frames from then on."""
    cfg = demo_cfg(tiny_model)
    fresh = ProcessingCore(cfg, load_model(cfg))
    assert fresh.silent_in_s(1000.0) == math.inf and fresh.tick(1000.0) == []  # no IMU sample yet
    head = [r for r in records if r.t_rx < 1010.0]
    core, _ = run(cfg, head)
    last = max(r.t_rx for i, r in enumerate(head) if r.source == "imu" and isinstance(decode_frame(r.data), ImuSample))
    timeout = cfg.core.imu_timeout_s
    assert core.silent_in_s(last) == pytest.approx(timeout)
    assert core.silent_in_s(last + 0.5 * timeout) == pytest.approx(0.5 * timeout)
    assert core.tick(last + timeout - 1e-3) == []
    assert core.silent_in_s(last + timeout + 1e-3) == 0.0
    frames = core.tick(last + timeout + 0.05)
    assert frames and all(not cf.decode_speed(f.data).valid for f in frames if f.name == "speed")


def test_the_daemon_ticks_when_the_imu_would_turn_silent_or_the_watchdog_is_due(tiny_model, records, tmp_path):
    """While the IMU streams and nothing waits for the bus, the daemon's tick sleeps until the IMU
    could turn silent or the next watchdog slot, whichever is first (at most ``IDLE_TICK_S``);
    every ``TICK_S`` while the IMU is silent or frames are queued."""
    from odonetd.daemon import IDLE_TICK_S, TICK_S, Daemon
    from odonetd.io.notify import SystemdNotifier

    cfg = demo_cfg(tiny_model, output={"interface": "candump-log", "log_path": str(tmp_path / "can.log")},
                   recorder={"enabled": False}, persistence={"state_file": str(tmp_path / "state.json")},
                   health={"metrics_file": str(tmp_path / "metrics.json")})  # fmt: skip
    d = Daemon(cfg, notifier=SystemdNotifier(environ={}))
    d.prepare()
    try:
        head = [r for r in records if r.t_rx < 1010.0]
        run(cfg, head, core=d.core)
        last = max(r.t_rx for r in head if r.source == "imu" and isinstance(decode_frame(r.data), ImuSample))
        timeout = cfg.core.imu_timeout_s
        assert timeout < IDLE_TICK_S
        assert d._tick_sleep_s(last + 0.02) == pytest.approx(timeout - 0.02)  # until the IMU turns silent
        assert d._tick_sleep_s(last + 0.02, last + 0.07) == pytest.approx(0.05)  # the watchdog comes first
        assert d._tick_sleep_s(last + 0.02, last) == TICK_S  # a slot already due: at once, not in the past
        assert d._tick_sleep_s(last + timeout + 0.01) == TICK_S  # silent: the 'not available' frames' rate
        d.output.queue.append((last, OutFrame(last, 0x2A0, bytes(8))))
        assert d._tick_sleep_s(last + 0.02) == TICK_S  # a frame waits for the bus
    finally:
        d.output.close()


def test_firmware_reboot_restarts_the_filter_and_flags_degraded(tiny_model, records):
    """The IMU board reboots at t = 30 s: its clock and sequence counter restart from 0 and it
    announces a new boot_id."""
    from firmware_protocol.imu_link import DeviceInfo

    cfg = demo_cfg(tiny_model)
    rebooted = []
    seq = 0
    for r in records:
        if r.source == "imu" and r.t_rx > 1030.0:
            msg = decode_frame(r.data)
            if isinstance(msg, ImuSample):
                msg = dataclasses.replace(msg, t_fw_us=msg.t_fw_us - 32_000_000)
            elif isinstance(msg, PpsSync):
                msg = dataclasses.replace(msg, t_pps_us=msg.t_pps_us - 32_000_000, pps_count=msg.pps_count - 30)
            elif isinstance(msg, DeviceInfo):
                msg = dataclasses.replace(msg, boot_id=msg.boot_id + 1)
            if seq == 0:  # the first frame after boot is DEVICE_INFO
                info = next(decode_frame(x.data) for x in records if x.source == "imu"
                            and isinstance(decode_frame(x.data), DeviceInfo))
                rebooted.append(StreamRecord("imu", r.t_rx - 1e-4,
                                             encode(dataclasses.replace(info, boot_id=info.boot_id + 1, seq=0))))
                seq = 1
            r = StreamRecord("imu", r.t_rx, encode(dataclasses.replace(msg, seq=seq)))
            seq += 1
        rebooted.append(r)
    core, frames = run(cfg, rebooted, until_s=45)
    assert core.imu_decoder.counters.restarts == 1
    assert core.time.counters["fw_resets"] == 1 and core.health.get("time.fw_reset") == 1
    assert core.nav_restarts == 1
    sp = speeds(frames)
    after = [s for t, s in sp if 30.0 < t < 31.5]
    assert after and all(s.degraded or not s.valid for s in after)
    assert core.nav_running and core.time.state == "synced"  # resynchronised and navigating again
    assert any(s.valid and not s.degraded for t, s in sp if t > 40)


def test_missing_and_mismatched_model_refused_with_one_line(tiny_model, tmp_path):
    from odonetd.speed.model import ModelError

    cfg = config_from_mapping(with_model({}, tmp_path / "none.onnx", tiny_model[1]))
    with pytest.raises(ModelError, match="model file not found"):
        load_model(cfg)
    cfg = config_from_mapping(with_model({"speed": {"model": {"window": 40}}}, *tiny_model))
    with pytest.raises(ModelError, match="window"):
        load_model(cfg)


def test_ccvs1_format(tiny_model, records):
    cfg = demo_cfg(tiny_model, output={"frame_format": "j1939-ccvs1", "speed_rate_hz": 10.0,
                                        "j1939_source_address": 0x42})
    core, frames = run(cfg, records, until_s=30)
    assert frames and {f.name for f in frames} == {"ccvs1"}
    assert all(f.extended and f.can_id == cf.ccvs1_can_id(0x42) for f in frames)
    kmh = [cf.decode_ccvs1(f.data).wheel_speed_kmh for f in frames if f.t_s - GPS0 > 25]
    assert kmh and all(k is not None and k > 10 for k in kmh)
    dt = np.diff([f.t_s for f in frames if f.t_s - GPS0 > 5])
    assert np.allclose(dt, 0.1, atol=1e-3)


def test_esf_meas_speed_for_a_dead_reckoning_receiver(tiny_model, records):
    from pyubx2 import UBXReader

    from odonetd.core import SerialOut

    cfg = demo_cfg(tiny_model, output={"esf_meas": {"enabled": True, "rate_hz": 10.0}})
    core = ProcessingCore(cfg, load_model(cfg))
    esf = []
    for r in records:
        if r.source == "note":
            continue
        if r.t_rx - 1000.0 > 30:
            break
        esf += [o for o in core.feed(r.source, r.data, r.t_rx) if isinstance(o, SerialOut)]
    msgs = [UBXReader.parse(o.data) for o in esf]
    assert len(msgs) > 200 and all(m.identity == "ESF-MEAS" for m in msgs)
    t = np.array([o.t_s for o in esf])
    steady = np.diff(t[t - GPS0 > 10])
    assert np.allclose(steady, 0.1, atol=1e-3)  # a steady 10 Hz, as the receiver wants
    assert all(m.dataType_01 == 11 for m in msgs)


class BiasedSpeedometer:
    """A pseudo-odometer that knows the truth but is deliberately wrong like a poor network:
    8 % scale error, +0.4 m/s offset and a slow +-0.6 m/s wander (1.4 m/s RMS in all); it reads
    the time of the sample being processed from the core's navigator."""

    def __init__(self, drive, core_ref):
        self.drive = drive
        self.core_ref = core_ref

    def predict(self, window) -> float:
        st = self.core_ref[0].nav.state
        if st is None:
            return 0.0
        t = st.t_s - GPS0
        v = float(self.drive.speed_ref.at(np.array([t]))[0])
        if not math.isfinite(v) or v < 0.05:
            return 0.0  # standstill is recognised
        return 1.08 * v + 0.4 + 0.6 * math.sin(2 * math.pi * t / 20.0)


def test_gnss_aided_bus_speed_is_not_pulled_by_a_biased_pseudo_odometer(tiny_model, records, drive):
    """A pseudo-odometer wrong by ~1.4 m/s RMS, given the real one's weight (0.3 m/s): while GNSS
    is good the bus speed must still be GNSS's. With nav.odometer.pseudo_calibrate_only_with_gnss
    (the default) the pseudo-odometer only moves its own scale and offset (measured: RMSE 0.06 m/s,
    mean +0.01 m/s; without the option, once the gate's lock-out escape was in, 0.10 m/s).
    The zero-velocity flag must not be set while the vehicle moves."""
    calibrate_only = True
    cfg = demo_cfg(tiny_model, speed={"pseudo_odo_sd_mps": 0.3},
                   nav={"odometer": {"pseudo_calibrate_only_with_gnss": calibrate_only}})
    core_ref = []
    pseudo = []
    core = ProcessingCore(cfg, BiasedSpeedometer(drive, core_ref), on_sample=lambda s: s.pseudo and pseudo.append(
        (s.t_s - GPS0, s.pseudo.speed_filtered_mps)))
    core_ref.append(core)
    core, frames = run(cfg, records, core=core)
    pt, pv = np.array(pseudo).T
    pseudo_err = pv - drive.speed_ref.at(pt)
    pseudo_rms = float(np.sqrt(np.nanmean(pseudo_err**2)))
    sp = speeds(frames)
    ok = [(ti, s.speed_mps) for ti, s in sp if s.valid and s.gnss_aided and not s.degraded and ti > 20]
    tt, v = np.array(ok).T
    ref = drive.speed_ref.at(tt)
    err = (v - ref)[np.isfinite(ref)]
    rmse = float(np.sqrt(np.mean(err**2)))
    print(f"\ncalibrate_only={calibrate_only}: pseudo-odometer error mean {np.nanmean(pseudo_err):+.2f} "
          f"rms {pseudo_rms:.2f} m/s; GNSS-aided bus speed RMSE {rmse:.3f} m/s, mean {np.mean(err):+.3f}, "
          f"median |err| {np.median(np.abs(err)):.3f} m/s")
    assert 0.5 < pseudo_rms < 2.0  # the pseudo-odometer really is off, but not so far that the gate refuses it
    assert rmse < 0.2 and abs(np.mean(err)) < 0.05 and np.median(np.abs(err)) < 0.1, rmse
    moving = [s for ti, s in sp if s.valid and drive.speed_ref.at(np.array([ti]))[0] > 1.0]
    assert len(moving) > 3000
    assert not any(s.zero_velocity for s in moving)


def test_speed_solution_is_the_speed_part_of_the_solution(tiny_model, records):
    """The speed frames are made from Navigator.speed_solution where nothing needs the whole
    solution: it carries the same values as the solution's fields of the same name."""
    core, _ = run(demo_cfg(tiny_model), records, until_s=60)
    sol, ss = core.nav.solution, core.nav.speed_solution
    assert sol is not None and ss is not None
    for name in ("t_s", "initialised", "speed_mps", "speed_sd_mps", "time_since_gnss_s", "stationary", "integrity"):
        assert getattr(ss, name) == getattr(sol, name), name


def test_a_new_box_sends_the_receivers_speed_until_its_filter_has_a_heading(tiny_model, records, drive):
    """Mounting unknown, nothing saved: the filter has no solution until it has levelled, found its
    heading and the forward axis; until then the best speed the box knows is the receiver's ground
    speed. It is sent valid, GNSS-aided, degraded and direction unknown, never as the filter's; with
    core.output_before_nav off those frames are 'not available'."""

    def first_frames(before_nav: bool):
        cfg = demo_cfg(tiny_model, core={"output_before_nav": before_nav},
                       nav={"mounting": {"euler_deg": [0.0, 0.0, 0.0], "status": "none"}})  # fmt: skip
        core, frames = run(cfg, records, until_s=40)
        t_up = core.nav.milestones["heading"] - GPS0
        return t_up, [(t, s) for t, s in speeds(frames) if t < t_up - 0.1]

    t_up, early = first_frames(True)
    valid = [(t, s) for t, s in early if s.valid]
    assert t_up > 5.0 and len(valid) > 0.8 * len([1 for t, _ in early if t > valid[0][0]]), (t_up, len(valid))
    assert all(s.gnss_aided and s.degraded and s.direction_unknown for _, s in valid)
    tt = np.array([t for t, _ in valid])
    err = np.array([s.speed_mps for _, s in valid]) - drive.speed_ref.at(tt)
    print(f"\nfilter up at {t_up:.1f} s; {len(valid)} receiver-speed frames from {tt[0]:.1f} s, "
          f"RMSE {np.sqrt(np.nanmean(err**2)):.3f} m/s")
    assert np.sqrt(np.nanmean(err**2)) < 0.2
    _, early_off = first_frames(False)
    assert not any(s.valid for _, s in early_off)
