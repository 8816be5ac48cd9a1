"""Power cut: ``odonetd run`` killed with SIGKILL at random moments while it records, 50 times.

The cycles and what is checked after each kill: :mod:`faults.power_cut`. Here: no check failed
in any cycle (every recording reads back and is an exact prefix of the input, the state file
always loads), the input missing at a kill was never older than ``LOSS_S`` (the 1 s flush
period plus 0.1 s for the write and fsync), and at the end the whole folder of recordings
replays through ``odonetd replay``; every daemon that was not killed during start-up sent READY=1
(STATUS running, not degraded) within ``READY_BOUND_S`` of its fork (measured: 0.01-0.1 s with
the fork server). Cycles: ``ODONETD_POWER_CUTS`` (default 50).
"""

from __future__ import annotations

import os
import subprocess
import sys

from odonetlab.faults.power_cut import run_power_cuts

CYCLES = int(os.environ.get("ODONETD_POWER_CUTS", "50"))
LOSS_S = 1.1
READY_BOUND_S = 3.0  # fork -> READY=1 (model loaded, both ptys open); the daemon's degraded fallback is 10 s


def test_sigkill_at_random_moments_loses_at_most_the_last_second(tmp_path, standin, base_drive):
    r = run_power_cuts(tmp_path, standin, base_drive[2], CYCLES, loss_bound_s=LOSS_S)
    lat = sorted(r.ready_latency_s)
    print(f"\n{r.cycles} SIGKILLs ({r.kills_before_ready} before READY) in {r.wall_s:.0f} s: worst input lost "
          f"{r.worst_loss_s:.3f} s, {r.torn_tails} torn last records skipped, {r.empty_files} empty new files, "
          f"state file present after {r.state_present} kills, {r.cycles_with_data} cycles recorded IMU bytes, "
          f"READY=1 missing in {r.ready_missing}, degraded in {r.ready_degraded}, fork -> READY=1 {_spread(lat)}")
    assert not r.failures, r.failures
    assert r.cycles == CYCLES
    assert len(lat) == CYCLES - (CYCLES + 1) // 8 and r.ready_missing == 0 and r.ready_degraded == 0, _spread(lat)
    assert max(lat) <= READY_BOUND_S, _spread(lat)
    assert r.worst_loss_s <= LOSS_S
    assert r.cycles_with_data >= CYCLES // 3 and r.state_present >= CYCLES // 3  # the recorder was exercised
    out = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(r.rec_dir), "--config", str(r.config)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "replayed" in out.stdout and "corrupt 0" in out.stdout, out.stdout
    assert r.temp_leftovers <= 1, f"{r.temp_leftovers} temporary state files left by kills"


def _spread(lat: list[float]) -> str:
    if not lat:
        return "none received"
    return f"min {lat[0]:.3f} s, median {lat[len(lat) // 2]:.3f} s, max {lat[-1]:.3f} s over {len(lat)} cycles"
