"""The daemon's frames on a REAL vcan0, through the daemon's own CAN output (issue 7).

Runs inside the QEMU guest of tools/vcan_guest.py (or on a host whose kernel has CAN); the host
side is tests/test_vcan_in_qemu.py, which replays a recorded drive through the daemon on the
host and hands the frame sequence in:

- ``ODONETD_VCAN_SEQUENCE``: a sequence.json from ``tools/vcan_emit.py reference`` (without it,
  a sequence built with firmware_protocol/can_frames.py's encoders is used);
- ``ODONETD_VCAN_EVIDENCE``: where to leave the evidence for the host (written before any
  assertion, so the host sees it even when this test fails);
- ``ODONETD_VCAN_SLICE``: ``START:END`` seconds of the sequence, or ``all`` (default: the slice
  the reference chose, 45 s from just before the first valid speed frame).

What runs here and why (see tools/vcan_emit.py for the measurements): the processing core with
the model cannot keep 50 Hz under emulation, so the host runs the full replay and this guest
runs the daemon's output stage, ``odonetd.daemon.make_can_output`` with ``interface:
socketcan``, ``channel: vcan0``, fed each frame at the time the daemon emitted it and polled
like the daemon's ticker. An independent reader process captures vcan0. 10 s before the end
of the slice the link goes down for 2.5 s (``ip link set vcan0 down`` / ``up``).

Checked here (tests/vcan/frame_checks.py), and again on the host against its own replay: the
captured stream is the sequence minus one block lost while the link was down, that block is
accounted for by the daemon's counters (``can.dropped_stale`` / ``can.dropped_queue_full``;
frames the kernel accepted while ``ip link set down`` was running and then dropped are allowed
only in that window), ``can.bus_down`` counted the refusals, sending resumed, every frame decodes
with cantools from the DBC with its CRC recomputed from the DBC's description and its alive
counter stepping by one, and the configured rates (50 Hz speed, 1 Hz status) held on the
reader's kernel timestamps (tolerances in frame_checks.py).

``ODONETD_VCAN_SELFTEST_BREAK_CRC=1`` makes the emitter corrupt one CRC: this test must fail.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
import frame_checks as fc  # noqa: E402

SEQUENCE = os.environ.get("ODONETD_VCAN_SEQUENCE")
EVIDENCE = os.environ.get("ODONETD_VCAN_EVIDENCE")
SLICE = os.environ.get("ODONETD_VCAN_SLICE")
DOWN_FOR_S = 2.5
AFTER_UP_S = 7.5


def _emitter():
    spec = importlib.util.spec_from_file_location("vcan_emit", REPO / "tools" / "vcan_emit.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("vcan_emit", mod)  # dataclasses look their module up there
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return sys.modules["vcan_emit"]


def rates_of(sequence: dict) -> dict[int, float]:
    from firmware_protocol import can_frames as cf

    o = sequence.get("output", {"speed_rate_hz": 50.0, "status_rate_hz": 1.0, "can_base_id": cf.DEFAULT_BASE_ID})
    ids = cf.frame_ids(o["can_base_id"])
    return {ids["ODONETD_SPEED"]: o["speed_rate_hz"], ids["ODONETD_STATUS"]: o["status_rate_hz"],
            ids["ODONETD_PSEUDO_ODO"]: o["status_rate_hz"]}


def down_at_for(length_s: float) -> float:
    """Take the link down AFTER_UP_S + DOWN_FOR_S before the end (the clean part before it is
    the full comparison and the rate measurement)."""
    return max(0.6 * length_s, length_s - AFTER_UP_S - DOWN_FOR_S) if length_s >= 8 else 0.5 * length_s


def test_daemon_frames_cross_vcan0_intact_at_rate_and_survive_link_down_up(vcan: str) -> None:
    ve = _emitter()
    if SEQUENCE:
        seq = ve.read_sequence(Path(SEQUENCE))
    else:
        frames = ve.synthetic_sequence(15.0)
        seq = {"format": ve.SEQUENCE_FORMAT, "model": "none: synthetic frames from can_frames.py's encoders",
               "frames": frames, "slice_s": [0.0, 15.0]}
    slice_s = ve.parse_slice(SLICE) or tuple(seq["slice_s"])
    base = seq["frames"][0].t_rx
    last = seq["frames"][-1].t_rx - base
    length = min(slice_s[1], last + 0.02) - slice_s[0]
    down_at = down_at_for(length)
    evidence = ve.emit(seq, vcan, slice_s, down_at_s=down_at, down_for_s=DOWN_FOR_S)
    if EVIDENCE:
        Path(EVIDENCE).write_text(json.dumps(evidence) + "\n")
    i0, i1 = evidence["slice_index"]
    reference = [fc.Frame(f.t_rx, f.can_id, f.ext, f.data) for f in seq["frames"][i0:i1]]
    j = fc.judge(evidence, reference, fc.DbcChecker(), rates_of(seq))
    print(f"\n{vcan}: model {seq.get('model')}; slice {slice_s} s, link down at {down_at:.1f} s for "
          f"{DOWN_FOR_S} s; emitter lateness {evidence['lateness_ms']}\n{j.summary()}")
    assert not j.failures, "the daemon's frames on {}:\n- {}".format(vcan, "\n- ".join(j.failures))
