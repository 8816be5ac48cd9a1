"""A 2 s host stall of the running daemon: ``odonetd run`` stopped with SIGSTOP for 2 s and
continued with SIGCONT while a simulated drive is written in real time onto its two ptys
(:mod:`faults.host_stall`).

The serial driver keeps what arrives meanwhile; when the daemon runs again it reads those 2 s
in one burst. Its firmware clock and frame sequence continue, so it must be taken for a stall,
not for a firmware reset: no time re-basing, no restart of the navigation filter (before the
timekeeping used the firmware's own evidence, the burst's first sample was a ``time.fw_reset``
and the filter restarted). Nothing that was written is lost: the recording holds exactly the
bytes written to each port, and replays through ``odonetd replay`` without a restart either.
"""

from __future__ import annotations

from odonetlab.faults.host_stall import run_host_stall


def test_sigstop_for_2_s_is_a_stall_not_a_reset_and_loses_nothing(tmp_path, standin, base_drive):
    r = run_host_stall(tmp_path, standin, base_drive[2], stall_s=2.0)
    assert r.exit_status == 0, r.log_tail
    c = r.counters
    figures = {k: c.get(k, 0) for k in ("time.host_stalls", "time.fw_resets", "time.pps_jumps", "time.pps_paired_by_fit",
                                       "time.pps_late", "time.pvt_late", "time.gnss_label_rejected", "nav.restarts",
                                       "out.speed_frames", "out.speed_not_available", "core.exceptions")}
    print("\nhost stall of 2 s:", figures, "time state", r.metrics.get("time_state"), "lost bytes", r.lost_bytes())
    assert r.before.get("time_state") == "synced" and r.before.get("nav_running"), r.before.get("time_state")
    assert c.get("time.host_stalls", 0) >= 1  # it was seen, as a stall
    assert c.get("time.fw_resets", 0) == 0 and c.get("time.fw_reset", 0) == 0 and c.get("time.pps_jump", 0) == 0
    assert r.metrics["nav_restarts"] == 0 and c.get("nav.restarts", 0) == 0
    assert r.metrics["time_state"] == "synced" and c.get("core.exceptions", 0) == 0
    # every byte written to the ports is in the recording, in order
    st = r.read_stats
    assert st.corrupt == 0 and st.torn_tail == 0 and not st.bad_files
    assert r.lost_bytes() == {"imu": 0, "gnss": 0}, {k: (len(r.recorded[k]), len(v)) for k, v in r.written.items()}
    assert r.replay_rc == 0, r.replay_out
    assert "nav restarts 0" in r.replay_out, r.replay_out
