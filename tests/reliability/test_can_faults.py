"""CAN faults under the daemon's output: ENOBUFS, the interface down, gone and back, bus-off.

The daemon runs in this process (its asyncio loop, serial inputs on ptys, the simulated drive
in real time); its CAN output is the daemon's own CanOutput / PythonCanBackend over a CAN
environment (:mod:`faults.can_env`) that behaves as SocketCAN does. Phases: up 2 s, full 2 s,
up, down 2 s, up, gone 2.5 s, up, bus-off 2 s, up. What must hold: no exception, the queue
never grows past ``output.queue_max`` (stale frames are dropped), each fault class is counted,
frames reach the wire again soon after each fault (within the retry period, or the reopen
period after the interface was gone), and every frame that got out decodes with the DBC and
passes its E2E CRC.
"""

from __future__ import annotations

import pytest

from odonetlab.faults.can_scenario import run_can_session

RESUME_S = {"full": 0.5, "down": 0.5, "bus-off": 0.5, "gone": 1.5}  # retry_period 0.1 s, reopen_period 1 s (+ CI load)


@pytest.fixture(scope="module")
def session(tmp_path_factory, standin, base_drive):
    return run_can_session(tmp_path_factory.mktemp("can"), standin, base_drive[2])


def test_no_crash_no_unbounded_queue_and_every_frame_sound(session):
    assert session.exceptions == 0
    assert max(p.queue_max for p in session.phases) <= session.queue_max_cfg
    assert session.frames_rx > 400
    assert session.decode_errors == 0 and session.e2e_errors == 0
    assert session.loop_max_gap_s < 1.0  # the event loop never blocked on the bus (measured 0.07 s)


@pytest.mark.parametrize("mode", ["full", "down", "gone", "bus-off"])
def test_fault_is_counted_and_frames_resume(session, mode):
    p = next(x for x in session.phases if x.mode == mode)
    info = f"{mode}: counted {p.counted}, queue <= {p.queue_max}, on wire {p.on_wire}, resume {p.resume_s}, {p.counts}"
    print("\n" + info)
    assert p.counted > 0, info
    assert p.on_wire == 0, info  # nothing got out while the bus refused
    assert p.resume_s is not None and p.resume_s <= RESUME_S[mode], info
    after = session.phases[session.phases.index(p) + 1]
    assert after.mode == "up" and after.on_wire > 40 * (after.t1 - after.t0) * 0.8, (info, after.on_wire)
