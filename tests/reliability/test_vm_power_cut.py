"""Power cuts of a whole machine: the daemon recording onto ext4 on a virtio disk in a QEMU guest,
QEMU killed at random moments (:mod:`faults.vm_power_cut`; the >= 20-cut run and its table are
in docs/reliability.md).

Here ``ODONETD_VM_POWER_CUTS`` cuts (default 2): each recording reads back to within the bound
of the cut (the recorder's flush period plus 0.5 s), is an exact prefix of the input, the state
file loads every time and the next daemon takes it, the kernel replayed the journal at every
mount after a cut and ``e2fsck -fn`` finds nothing after it. Skipped only when QEMU is missing
and cannot be installed or mkfs.ext4 is missing; CI=true or ODONETD_VCAN_REQUIRE=1 turns that
skip into a failure (as tests/test_vcan_in_qemu.py does).

The judging itself is checked on synthetic cuts: a recording that stops 2 s before the cut and
one whose bytes differ from the input must be reported; a daemon that had stopped reading
(the bytes still in the pty) loses nothing it read.
"""

from __future__ import annotations

import os

import pytest

from odonetlab.faults import vm_power_cut as vpc
from odonetlab.faults.vm_power_cut_guest import write_records

CUTS = int(os.environ.get("ODONETD_VM_POWER_CUTS", "2"))


def _required() -> bool:
    return os.environ.get("ODONETD_VCAN_REQUIRE") == "1" or os.environ.get("CI") == "true"


def test_qemu_killed_while_recording_loses_at_most_the_flush_period(tmp_path):
    if os.environ.get("ODONETD_VCAN_GUEST") == "1":
        pytest.skip("already inside a QEMU guest: not booting another one")
    reason = vpc.cannot_run_reason()
    if reason is not None:
        if _required():
            pytest.fail(f"CI (or ODONETD_VCAN_REQUIRE=1) needs the power-cut test, but {reason}")
        pytest.skip(reason)
    try:
        # cuts 4-8 s after feeding began: in the first seconds after READY=1 the emulated daemon is at
        # its slowest and the input's age, counted from its write, includes how far it is behind
        # (the 20-cut run of the tool cuts from 1 s on: docs/reliability.md)
        r = vpc.run_vm_power_cuts(tmp_path, CUTS, seed=3, run_s=(4.0, 8.0))
    except vpc.vcan_guest.PrepareError as exc:
        if _required():
            raise
        pytest.skip(f"the guest kernel could not be fetched: {exc}")
    print("\n" + "\n".join(r.lines()))
    assert not r.failures, r.failures
    assert len(r.cuts) == CUTS
    for c in r.cuts:
        assert not c.failures, (c.index, c.failures)
        assert c.state in ("loaded", "absent"), c.state
        assert c.fsck_rc == 0 and c.journal_recovered, (c.index, c.fsck_rc, c.journal_recovered)
        assert c.lost_s <= r.loss_bound_s, (c.index, c.lost_s)
        assert c.recorded_bytes.get("imu", 0) > 0, (c.index, c.recorded_bytes)  # the recorder was exercised
        assert c.state_refused_by_daemon is not True
    assert sum(c.state == "loaded" for c in r.cuts) >= CUTS - 1  # the first cut may come before the first save
    assert r.final_fsck_rc == 0


def test_the_judging_reports_a_lost_tail_and_a_recording_that_is_not_the_input(tmp_path):
    from odonetd.recorder import Recorder

    records = [(1, 100.0 + 0.02 * k, bytes([k % 251]) * 50) for k in range(500)]  # 10 s of IMU bytes
    write_records(tmp_path / "records.bin", [("imu", t, d) for _s, t, d in records])
    feed = tmp_path / "feed"
    feed.mkdir()
    total, lines = 0, []
    for _s, t, d in records:
        total += len(d)
        lines.append(f"{t:.6f} 1 {total} 0\n")
    (feed / "feed.log").write_text("".join(lines))

    def readout(name: str, upto_s: float, corrupt: bool = False):
        rec = Recorder(tmp_path / name / "rec", fsync=False)
        for _s, t, d in records:
            if t <= 100.0 + upto_s:
                rec.write("imu", bytes([d[0] ^ 1]) * len(d) if corrupt and t > 103 else d, t + 0.01)
        rec.close()
        return tmp_path / name

    ok = vpc.Cut(0, 10.0, 0)
    vpc.judge_cut(ok, feed, readout("ok", 9.7), set(), records, loss_bound_s=1.0)
    assert not ok.failures and ok.lost_s == pytest.approx(0.28, abs=0.03), (ok.failures, ok.lost_s)
    lost = vpc.Cut(1, 10.0, 0)
    vpc.judge_cut(lost, feed, readout("lost", 8.0), set(), records, loss_bound_s=1.0)
    assert lost.lost_s == pytest.approx(1.98, abs=0.03) and any("more than 1.0 s before the cut lost" in f for f in lost.failures)
    # the daemon stopped reading at 8 s (the bytes after it sat in the pty): nothing it read was lost
    stalled = tmp_path / "stalled"
    stalled.mkdir()
    at8 = sum(len(d) for _s, t, d in records if t <= 108.0)
    (stalled / "feed.log").write_text("".join(
        f"{ln.split()[0]} 1 {ln.split()[2]} {max(0, int(ln.split()[2]) - at8)}\n" for ln in lines))
    behind = vpc.Cut(3, 10.0, 0)
    vpc.judge_cut(behind, stalled, tmp_path / "lost", set(), records, loss_bound_s=1.0)
    assert not behind.failures and behind.lost_s == 0.0, (behind.failures, behind.lost_s)
    assert behind.lost_written_s == pytest.approx(1.98, abs=0.03) and behind.unread_max > 0
    bad = vpc.Cut(2, 10.0, 0)
    vpc.judge_cut(bad, feed, readout("bad", 9.7, corrupt=True), set(), records, loss_bound_s=1.0)
    assert any("not a prefix" in f for f in bad.failures), bad.failures
