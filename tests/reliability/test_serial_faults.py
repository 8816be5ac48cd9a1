"""Serial faults on the IMU and GNSS ptys while ``odonetd run`` (a real subprocess) reads them.

One session (:mod:`faults.serial_scenario`): the simulated drive is written in real time through
two fault proxies (:mod:`faults.serial_proxy`), and after a 14 s warm-up each fault class is
applied to both ports for 2.5 s, then 3.5 s without fault (10 s after the unplug, its recovery
bound, so that the next class starts from a recovered filter): bytes dropped, duplicated,
bit-flipped (0.2 % each), the line stalled (2 % of writes stall 0.35 s), both ports unplugged
and plugged back, a flood of every chunk sent 10 times. For each class: the daemon keeps
sending speed frames at the configured rate (frames continue, "not available" while the IMU is
silent), the class is counted by its own counters, the fault shows on the bus, and the output is
back to valid, not degraded and GNSS-aided within ``RECOVERY_S`` of the end of the fault. The
daemon never dies and stops cleanly on SIGTERM.
"""

from __future__ import annotations

import pytest

from odonetlab.faults.serial_scenario import FAULTS, run_session

# stated recovery bounds (s after the fault stops); measured 2026-12-13 (3 sessions): 0 s for byte
# faults, stalls and the flood, 3.7-4.5 s after a 2.5 s unplug (the IMU gap flags 2 s, then the
# filter takes the first fixes back). The flood once seemed not to recover: it started while the
# filter was still recovering from the unplug before it (then 3.5 s later; now 10 s later)
RECOVERY_S = {"drop": 1.0, "duplicate": 1.0, "bit-flip": 1.0, "delay": 1.0, "close/reopen": 10.0, "flood 10x": 2.0}
MIN_RATE_HZ = {"drop": 35.0, "duplicate": 35.0, "bit-flip": 35.0}  # speed frames ride on IMU samples that arrive


@pytest.fixture(scope="module")
def session(tmp_path_factory, standin, base_drive):
    _, _, records = base_drive
    return run_session(tmp_path_factory.mktemp("serial"), standin, records)


def test_the_daemon_survives_and_stops_cleanly(session):
    assert session.exit_status == 0, session.daemon_log[-3000:]
    assert session.stop_s is not None and session.stop_s < 5.0
    assert "Traceback" not in session.daemon_log, session.daemon_log[-3000:]
    assert session.warm_good  # the baseline before the first fault was clean


@pytest.mark.parametrize("name", [f.name for f in FAULTS])
def test_fault_class_is_counted_flagged_and_recovered(session, name):
    r = next(x for x in session.faults if x.fault.name == name)
    info = (f"{name}: counted {r.counted} {r.fault.counters}, frames {r.frames_hz:.1f} Hz, not available "
            f"{r.not_available}, input_errors +{r.input_errors_rise}, stale {r.stale_seen}, recovered {r.recovered_s}, "
            f"counts {r.counts}, proxy {r.proxy}")
    print("\n" + info)
    assert r.counted > 0, info
    assert r.flagged, info
    assert r.frames_hz >= MIN_RATE_HZ.get(name, 48.0), info
    assert r.recovered_s is not None and r.recovered_s <= RECOVERY_S[name], info


def test_a_flood_of_repeated_gnss_epochs_is_not_fed_to_the_filter_twice(session):
    """A 10x flood repeats every UBX epoch: the duplicates must be dropped (counted) before the
    filter, as the IMU link drops its duplicates. Today a NAV-PVT with an iTOW already used
    goes to the filter again: hundreds of GNSS components are gated during the flood and the
    output loses its GNSS aiding."""
    r = next(x for x in session.faults if x.fault.name == "flood 10x")
    epochs = 5.0 * (r.t1 - r.t0 + 3.5)  # 5 Hz over the fault and the clean time after it
    used = r.counts.get("nav.accepted.gnss", 0)  # fixes taken (a partly gated fix is still one fix)
    assert r.counts.get("gnss.fix_duplicate", 0) > 0, r.counts  # the repeats were seen and counted
    assert used <= 1.2 * epochs, f"{used:.0f} GNSS updates for {epochs:.0f} epochs during the flood ({r.counts})"
