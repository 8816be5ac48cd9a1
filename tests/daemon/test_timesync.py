"""Firmware clock -> GPS time: PPS fit with drift, coarse fallback, resets, jumps, wrap, holdover."""

from __future__ import annotations

import random

import pytest

from odonetd.timesync import COARSE, HOLDOVER, SYNCED, UNSYNCED, TimeSync, TimeSyncConfig

GPS0 = 2300 * 604800.0 + 100000.0  # GPS seconds at t = 0


class Box:
    """A firmware clock with offset and drift, a receiver with PPS and NAV-PVT, one host clock."""

    def __init__(self, drift_ppm=40.0, fw0_us=123_456_789, rx_offset=5000.0, pvt_latency=0.045, seed=0,
                 wrap_bits=32):
        self.drift = drift_ppm * 1e-6
        self.fw0_us = fw0_us
        self.rx_offset = rx_offset  # host monotonic = true time + rx_offset
        self.pvt_latency = pvt_latency
        self.rng = random.Random(seed)
        self.wrap = 1 << wrap_bits

    def fw_us(self, t: float) -> int:
        return int(round(self.fw0_us + t * (1 + self.drift) * 1e6)) % self.wrap

    def events(self, t0: float, t1: float, pps=True, pvt_hz=5.0):
        """(time, kind, args) for IMU at 50 Hz, PPS at whole seconds, NAV-PVT at pvt_hz."""
        ev = []
        k = int(t0 * 50)
        while k / 50 < t1:
            t = k / 50
            ev.append((t + 0.001 + self.rng.random() * 0.004, "imu", (self.fw_us(t), t)))
            k += 1
        for s in range(int(t0) + 1, int(t1) + 1):
            if pps:
                ev.append((s + 0.003 + self.rng.random() * 0.002, "pps", (self.fw_us(s),)))
        k = int(t0 * pvt_hz) + 1
        while k / pvt_hz < t1:
            t = k / pvt_hz
            ev.append((t + self.pvt_latency + self.rng.random() * 0.01, "pvt", (GPS0 + t,)))
            k += 1
        ev.sort()
        return [(rx + self.rx_offset, kind, args) for rx, kind, args in ev]


def run(ts: TimeSync, events):
    """Feed events; yields (true time, mapped time, state) per IMU sample."""
    out = []
    for rx, kind, args in events:
        if kind == "imu":
            mapped, state = ts.on_imu(args[0], rx)
            out.append((GPS0 + args[1], mapped, state))
        elif kind == "pps":
            ts.on_pps(args[0], rx)
        else:
            ts.on_gnss_time(args[0], rx)
    return out


def test_pps_fit_maps_to_gps_within_microseconds_and_estimates_drift():
    box = Box(drift_ppm=40.0)
    ts = TimeSync()
    out = run(ts, box.events(0.0, 30.0))
    assert ts.state == SYNCED
    late = [(true, m) for true, m, s in out if true > GPS0 + 5.0]
    assert max(abs(m - true) for true, m in late) < 5e-6
    assert ts.drift_ppm == pytest.approx(-40.0, abs=1.0)  # gps per fw second is 1/(1+drift)


def test_coarse_before_pps_is_flagged_and_within_the_pvt_latency():
    box = Box(pvt_latency=0.045)
    ts = TimeSync()
    out = run(ts, box.events(0.0, 10.0, pps=False))
    assert ts.state == COARSE
    errs = [m - true for true, m, s in out if s == COARSE and true > GPS0 + 2.0]
    assert errs and max(abs(e) for e in errs) < 0.06
    # and before any receiver time: receive clock, unsynced
    ts2 = TimeSync()
    out2 = run(ts2, [e for e in box.events(0.0, 2.0, pps=False) if e[1] == "imu"])
    assert {s for _, _, s in out2} == {UNSYNCED}


def test_firmware_reset_is_detected_and_resynced():
    box = Box()
    ts = TimeSync()
    run(ts, box.events(0.0, 10.0))
    epoch = ts.epoch
    box.fw0_us = 1000 - int(10.0 * 1e6)  # the board restarts its counter near zero at t = 10 s
    out = run(ts, box.events(10.0, 25.0))
    assert ts.counters["fw_resets"] == 1
    assert ts.epoch > epoch
    assert any(e.kind == "fw_reset" for e in ts.pop_events())
    assert ts.state == SYNCED
    late = [(true, m) for true, m, s in out if true > GPS0 + 15.0]
    assert max(abs(m - true) for true, m in late) < 5e-6


def test_one_bad_pps_second_is_an_outlier_but_a_lasting_jump_is_followed():
    box = Box()
    ts = TimeSync()
    run(ts, box.events(0.0, 10.0))
    ts.pop_events()
    # one PPS latched 30 ms late (a glitch): outlier, mapping unchanged
    ev = box.events(10.0, 12.0)
    ev = [(rx, k, (a[0] + 30000,) if k == "pps" and abs(rx - box.rx_offset - 11.004) < 0.01 else a) for rx, k, a in ev]
    out = run(ts, ev)
    assert ts.counters["pps_outliers"] == 1 and ts.counters["pps_jumps"] == 0
    assert max(abs(m - t) for t, m, _ in out) < 5e-6
    # the firmware clock steps 30 ms for good (less than fw_jump_s, so not a reset): the PPS
    # pairs confirm the jump and the mapping follows it
    box.fw0_us += 30000
    out = run(ts, box.events(12.0, 18.0))
    assert ts.counters["pps_jumps"] == 1 and ts.counters["fw_resets"] == 0
    assert any(e.kind == "pps_jump" for e in ts.pop_events())
    assert abs(out[-1][1] - out[-1][0]) < 5e-6
    assert ts.counters["gnss_label_rejected"] == 0


def _shifted_labels(box, t0, t1, shift_s):
    """The receiver's time labels ``shift_s`` off in [t0, t1) (its PPS edges unchanged)."""
    return [(rx, k, (a[0] + shift_s,) if k == "pvt" and t0 <= a[0] - GPS0 < t1 else a)
            for rx, k, a in box.events(t0, t1)]


def test_receiver_labels_off_by_seconds_are_refused_and_leave_the_time_base():
    """A receiver stamping its epochs 2 s late for 6 s (valid, fully resolved) while its PPS and the
    firmware clock go on: every label refused (on_gnss_time returns False), none paired with a
    PPS, the mapping and its epoch unchanged."""
    box = Box()
    ts = TimeSync()
    run(ts, box.events(0.0, 10.0))
    ts.pop_events()
    epoch = ts.epoch
    refused = []
    out = []
    bad = _shifted_labels(box, 10.0, 16.0, 2.0)
    n_bad = sum(k == "pvt" for _, k, _ in bad)  # 6 s of 5 Hz labels
    for rx, kind, args in bad + box.events(16.0, 20.0):
        if kind == "pvt":
            refused.append(not ts.on_gnss_time(args[0], rx))
        else:
            out += run(ts, [(rx, kind, args)])
    assert n_bad == 29 and all(refused[:n_bad]) and ts.counters["gnss_label_rejected"] == n_bad
    assert not any(refused[n_bad:])  # the right labels are taken again at once
    assert ts.epoch == epoch and ts.state == SYNCED and not ts.pop_events()
    assert ts.counters["pps_jumps"] == ts.counters["pps_outliers"] == ts.counters["gnss_label_jumps"] == 0
    assert max(abs(m - t) for t, m, _ in out) < 5e-6
    # a lone wrong label between right ones: refused too, and it does not start a jump
    assert not ts.on_gnss_time(GPS0 + 20.2 - 3.0, box.rx_offset + 20.25)
    assert ts.on_gnss_time(GPS0 + 20.4, box.rx_offset + 20.45)


def test_receiver_time_that_keeps_a_new_offset_is_followed_after_label_confirm_s():
    """Labels 1 s off that persist: refused for ``label_confirm_s``, then the mapping moves by
    exactly 1 s (a new epoch, a ``gnss_jump`` event) and the PPS pairs agree with it."""
    global GPS0
    cfg = TimeSyncConfig(label_confirm_s=4.0)
    box = Box()
    ts = TimeSync(cfg)
    run(ts, box.events(0.0, 10.0))
    ts.pop_events()
    epoch = ts.epoch
    saved = GPS0
    try:
        GPS0 = saved + 1.0
        out = run(ts, box.events(10.0, 20.0))
    finally:
        GPS0 = saved
    ev = ts.pop_events()
    assert [e.kind for e in ev] == ["gnss_jump"] and ts.epoch == epoch + 1
    assert ts.counters["gnss_label_jumps"] == 1 and ts.counters["pps_jumps"] == 0
    assert 19 <= ts.counters["gnss_label_rejected"] <= 21  # 4 s of 5 Hz labels
    assert ts.state == SYNCED and ts.counters["pps_outliers"] == 0
    late = [(t, m) for t, m, _ in out if t > saved + 1.0 + 15.0]  # t: the new (receiver's) GPS time
    assert max(abs(m - t) for t, m in late) < 5e-6
    # a firmware reset is still one (the label check does not hide it)
    box.fw0_us = 1000 - int(20.0 * 1e6)
    GPS0 = saved + 1.0
    try:
        run(ts, box.events(20.0, 30.0))
    finally:
        GPS0 = saved
    assert ts.counters["fw_resets"] == 1 and ts.state == SYNCED
    assert ts.counters["gnss_label_jumps"] == 1


def test_32_bit_counter_wrap_is_continuous():
    box = Box(fw0_us=(1 << 32) - 5_000_000)  # wraps 5 s in (a firmware with a 32-bit counter)
    ts = TimeSync(TimeSyncConfig(fw_wrap_bits=32))
    out = run(ts, box.events(0.0, 20.0))
    assert ts.counters["fw_wraps"] == 1 and ts.counters["fw_resets"] == 0
    late = [(true, m) for true, m, s in out if true > GPS0 + 3.0]
    assert max(abs(m - true) for true, m in late) < 5e-6


def test_pps_loss_holds_over_then_degrades():
    cfg = TimeSyncConfig(holdover_s=5.0, pps_timeout_s=2.5)
    box = Box()
    ts = TimeSync(cfg)
    run(ts, box.events(0.0, 10.0))
    out = run(ts, box.events(10.0, 15.0, pps=False))
    assert ts.state == HOLDOVER
    assert max(abs(m - t) for t, m, s in out) < 1e-4  # the drift model keeps it close
    run(ts, box.events(15.0, 20.0, pps=False))
    assert ts.state == COARSE
    run(ts, box.events(20.0, 25.0))
    assert ts.state == SYNCED


def run_seq(ts: TimeSync, events, seq0: int = 1000):
    """As :func:`run`, with the IMU link's frame sequence number (one counter for IMU_SAMPLE and
    PPS_SYNC frames, in the order the firmware sent them) passed with every IMU sample."""
    out = []
    seq = seq0
    for rx, kind, args in events:
        if kind == "imu":
            mapped, state = ts.on_imu(args[0], rx, seq)
            out.append((GPS0 + args[1], mapped, state))
        elif kind == "pps":
            ts.on_pps(args[0], rx)
        else:
            ts.on_gnss_time(args[0], rx)
        if kind in ("imu", "pps"):
            seq += 1
    return out


def _stalled(events, t_stall: float, stall_s: float, rx_offset: float):
    """The host stops reading at ``t_stall`` for ``stall_s``: everything sent meanwhile is received
    in one burst when it runs again (in order, 0.1 ms apart), as a serial driver's queue delivers it."""
    out, k = [], 0
    t_end = rx_offset + t_stall + stall_s
    for rx, kind, args in events:
        if rx_offset + t_stall <= rx < t_end:
            rx = t_end + 1e-4 * k
            k += 1
        out.append((max(rx, out[-1][0]) if out else rx, kind, args))
    return out


@pytest.mark.parametrize("with_seq", [True, False], ids=["seq", "timestamps-only"])
@pytest.mark.parametrize("state_before", [SYNCED, COARSE])
def test_a_host_stall_is_not_a_firmware_reset(with_seq, state_before):
    """A 2 s host stall: the IMU samples, PPS_SYNC and NAV-PVT of those 2 s arrive in one burst.
    The firmware time and sequence continue, so no reset, no new epoch, every sample mapped (the
    old check took the burst's first sample for a reset: fw_resets 1 and a restart of the filter).
    The PPS edges of the burst are paired through the fit, not by their late receive times."""
    box = Box()
    ts = TimeSync()
    pps = state_before == SYNCED
    feed = run_seq if with_seq else run
    feed(ts, box.events(0.0, 10.0, pps=pps))
    assert ts.state == state_before
    ts.pop_events()
    epoch = ts.epoch
    out = feed(ts, _stalled(box.events(10.0, 20.0, pps=pps), 12.0, 2.0, box.rx_offset))
    assert ts.counters["fw_resets"] == 0 and ts.counters["host_stalls"] == 1
    assert 1.9 < ts.max_stall_s < 2.1
    assert ts.epoch == epoch and not [e for e in ts.pop_events() if e.kind != "state"]
    assert ts.counters["gnss_time_jumps"] == 0 and ts.counters["pps_jumps"] == 0
    assert all(m is not None for _, m, _ in out) and len(out) == 500
    assert ts.state == state_before
    if pps:
        assert ts.counters["pps_paired_by_fit"] >= 1 and ts.counters["pps_outliers"] == 0
        assert max(abs(m - t) for t, m, _ in out) < 5e-6  # the firmware clock is right throughout
    else:
        assert ts.counters["pvt_late"] >= 1


def test_one_late_backwards_timestamp_is_skipped_never_a_restart():
    """One sample stamped 3 s in the past (sequence continuing), one 5 s in the future: each
    skipped and counted, the mapping and epoch unchanged, the next samples mapped as before."""
    box = Box()
    ts = TimeSync()
    run_seq(ts, box.events(0.0, 10.0))
    ts.pop_events()
    epoch = ts.epoch
    ev = box.events(10.0, 14.0)
    imu_idx = [i for i, e in enumerate(ev) if e[1] == "imu"]
    for i, dt_s in ((imu_idx[20], -3.0), (imu_idx[120], +5.0)):
        rx, kind, (fw, t) = ev[i]
        ev[i] = (rx, kind, (fw + int(dt_s * 1e6), t))
    out = run_seq(ts, ev)
    assert ts.counters["fw_time_backwards"] == 1 and ts.counters["fw_time_leaps"] == 1
    assert ts.counters["fw_resets"] == 0 and ts.epoch == epoch and not ts.pop_events()
    assert sum(m is None for _, m, _ in out) == 2
    assert max(abs(m - t) for t, m, _ in out if m is not None) < 5e-6


def test_a_reboot_restarts_timestamps_and_sequence_and_is_a_reset_at_once():
    """The board reboots: its clock and its frame counter restart. The first sample after it is
    a reset (nothing skipped); the mapping re-syncs to PPS."""
    box = Box()
    ts = TimeSync()
    run_seq(ts, box.events(0.0, 10.0), seq0=50_000)
    box.fw0_us = 1000 - int(10.0 * 1e6)
    out = run_seq(ts, box.events(10.0, 25.0), seq0=0)
    assert ts.counters["fw_resets"] == 1 and ts.counters["fw_time_backwards"] == 0
    assert all(m is not None for _, m, _ in out)
    assert ts.state == SYNCED
    late = [(t, m) for t, m, s in out if t > GPS0 + 15.0]
    assert max(abs(m - t) for t, m in late) < 5e-6


def test_a_lasting_backwards_step_with_the_sequence_going_on_is_confirmed_then_followed():
    """The firmware re-bases its clock without rebooting (sequence continuing): skipped until
    ``reset_confirm`` samples agree on the new timeline, then a reset from that timeline."""
    box = Box()
    ts = TimeSync(TimeSyncConfig(reset_confirm=5))
    run_seq(ts, box.events(0.0, 10.0))
    box.fw0_us -= 4_000_000
    out = run_seq(ts, box.events(10.0, 25.0), seq0=2000)
    assert ts.counters["fw_resets"] == 1 and ts.counters["fw_time_backwards"] == 4
    assert sum(m is None for _, m, _ in out) == 4
    assert ts.state == SYNCED


@pytest.mark.parametrize("window", [250, 37])
def test_the_latency_envelope_is_the_minimum_of_the_last_window_samples(window):
    """``rx_latency_s``: the last sample's receive latency above the minimum over the last
    ``latency_window`` samples, also once the smallest ones have left the window (a window that is
    not a multiple of 50 included)."""
    ts = TimeSync(TimeSyncConfig(latency_window=window))
    rng = random.Random(7)
    seen: list[float] = []  # t_rx - firmware time of each sample, as the sync computes it
    for k in range(3 * window + 11):
        lat = 0.002 + 0.004 * rng.random() + (0.01 if (k // 40) % 2 else 0.0)  # calm and loaded stretches
        fw_us, t_rx = 1_000_000 + k * 20_000, 5000.0 + k * 0.02 + lat
        ts.on_imu(fw_us, t_rx)
        seen.append(t_rx - fw_us * 1e-6)
        assert ts.rx_latency_s(t_rx) == seen[-1] - min(seen[-window:]), k
