"""Host side of the real-SocketCAN tests (issue 7): a recorded drive, replayed through the
daemon, onto a real vcan0 through the daemon's own CAN output, checked against the host's replay.

1. Here, on the host: ``tools/vcan_emit.py reference`` converts ../shared/data/drives/wid_trial02
   with the project's converter (tools/drive_to_recording.py) and replays the whole recording
   through the daemon as ``odonetd replay`` does (processing core, model, candump ``.log``
   backend of the daemon's CAN output): ``reference.log`` plus ``sequence.json`` (each frame
   with the receive time of the input that produced it). In parallel with the guest run,
   ``odonetd replay drive.orec --out cli.log`` (the command itself) must write the same frames.
2. tools/vcan_guest.py boots a Debian kernel under QEMU (TCG) with vcan0 (or, on a host whose
   kernel has CAN, uses the host's vcan0 directly) and runs ``pytest tests/vcan`` there:
   python-can on vcan0 (test_socketcan_vcan.py) and the daemon's output stage emitting a 45 s
   slice of the sequence at its recorded pace onto vcan0, with an independent reader process
   and the link going down and up mid-slice (test_daemon_output_vcan.py). The guest leaves its
   evidence (capture with kernel timestamps, the daemon's counters) in the shared folder.
3. Here again: the capture is decoded with cantools and firmware_protocol/odonetd.dbc and judged
   against ``reference.log`` as read by python-can's candump reader: same frames, IDs and
   payloads (minus the block lost while the link was down, which the daemon's counters account
   for), CRCs recomputed from the DBC's description, alive counters, and the configured rates on
   the reader's kernel timestamps (tests/vcan/frame_checks.py; tolerances stated there).

Why the split (measured, see tools/vcan_emit.py): under TCG the processing core with the model
needs ~36 ms per 20 ms sample, so the full daemon cannot run at real time in the guest; its
output is deterministic, so the host computes it and the guest puts it on vcan0 through the
daemon's CAN output code at the daemon's timing.

QEMU exits 0 whatever the guest did: the tool returns the guest command's exit code, and the
pytest summary must show tests that ran and passed, none skipped.

Skipped only when QEMU is missing and cannot be installed (not root, no apt-get) on a host
without SocketCAN; ODONETD_VCAN_REQUIRE=1 or CI=true turns that skip into a failure. Without
../shared/data the guest uses an encoder-built sequence and the comparison with the host's
replay is skipped (with the reason).

Self-tests (each must make this file fail): ODONETD_VCAN_SELFTEST_FAIL=1 corrupts one raw frame
in test_socketcan_vcan.py; ODONETD_VCAN_SELFTEST_BREAK_CRC=1 makes the guest's emitter corrupt
one CRC of the daemon's frames.
"""

from __future__ import annotations

import gzip
import json
import lzma
import os
import re
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "vcan_guest.py"
EMIT = REPO / "tools" / "vcan_emit.py"
DRIVE = os.environ.get("ODONETD_VCAN_DRIVE", "wid_trial02")
GUEST_TIMEOUT_S = 900
sys.path.insert(0, str(REPO / "tests" / "vcan"))
import frame_checks as fc  # noqa: E402


def _tool():
    from odonetlab.faults import vcan_guest

    return vcan_guest


def _python() -> str:
    return ".venv/bin/python" if (REPO / ".venv" / "bin" / "python").exists() else sys.executable


@dataclass
class Reference:
    dir: Path
    sequence: Path
    log: Path
    recording: Path
    wall_s: float


@dataclass
class GuestRun:
    returncode: int
    stdout: str
    wall_s: float
    report: str
    evidence: Path | None
    cli: subprocess.CompletedProcess | None
    cli_log: Path | None


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Reference | None:
    """The whole drive replayed through the daemon on the host (None without ../shared/data)."""
    drive = REPO.parent / "shared" / "data" / "drives" / DRIVE
    if not drive.is_dir():
        return None
    out = tmp_path_factory.mktemp("vcan-share")
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, str(EMIT), "reference", str(drive), str(out)], cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - t0
    print(f"$ tools/vcan_emit.py reference {drive} {out}: exit {res.returncode} in {wall:.1f} s\n"
          f"{res.stderr[-3000:]}")
    assert res.returncode == 0, f"the host replay of {drive} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return Reference(out, out / "sequence.json", out / "reference.log", out / "drive.orec", wall)


@pytest.fixture(scope="module")
def guest_run(reference: Reference | None, tmp_path_factory) -> GuestRun:
    if os.environ.get("ODONETD_VCAN_GUEST") == "1":
        pytest.skip("already inside the vcan guest: not booting another one")
    reason = _tool().cannot_prepare_reason()
    if reason is not None:
        if os.environ.get("ODONETD_VCAN_REQUIRE") == "1" or os.environ.get("CI") == "true":
            pytest.fail(f"CI (or ODONETD_VCAN_REQUIRE=1) needs the vcan test, but {reason}")
        pytest.skip(reason)
    share = reference.dir if reference is not None else tmp_path_factory.mktemp("vcan-share")
    env = dict(os.environ)
    env.pop("ODONETD_VCAN_SEQUENCE", None)
    evidence = share / "evidence.json"
    env["ODONETD_VCAN_EVIDENCE"] = str(evidence)
    if reference is not None:
        env["ODONETD_VCAN_SEQUENCE"] = str(reference.sequence)
    cli = cli_log = None
    cli_proc = None
    if reference is not None:  # `odonetd replay` itself, on the host, while the guest runs
        cli_log = share / "cli.log"
        cli_proc = subprocess.Popen([sys.executable, "-m", "odonetd", "replay", str(reference.recording),
                                     "--out", str(cli_log)], cwd=REPO, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
    cmd = [sys.executable, str(TOOL), "run", "--timeout", str(GUEST_TIMEOUT_S), "--share", str(share), "--",
           _python(), "-m", "pytest", "-q", "-rs", "-s", "--durations=0", "-p", "no:cacheprovider", "tests/vcan"]
    t0 = time.monotonic()
    try:
        res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                             timeout=GUEST_TIMEOUT_S + 600, env=env)
    finally:
        if cli_proc is not None:
            out, err = cli_proc.communicate(timeout=600)
            cli = subprocess.CompletedProcess(cli_proc.args, cli_proc.returncode, out, err)
    wall = time.monotonic() - t0
    report = (f"$ {' '.join(cmd)}\nexit {res.returncode} after {wall:.1f} s\n"
              f"--- stdout (guest command) ---\n{res.stdout[-8000:]}\n"
              f"--- stderr (vcan_guest) ---\n{res.stderr[-4000:]}")
    print(report)
    return GuestRun(res.returncode, res.stdout, wall, report, evidence if evidence.is_file() else None, cli, cli_log)


def test_vcan_tests_pass_on_a_real_vcan0(guest_run: GuestRun) -> None:
    assert guest_run.returncode == 0, f"tests/vcan failed on vcan0:\n{guest_run.report}"
    summary = [line for line in guest_run.stdout.splitlines()
               if re.search(r"\d+ (passed|failed|skipped|errors?)\b", line)]
    assert summary, f"no pytest summary line in the guest output:\n{guest_run.report}"
    last = summary[-1]
    assert re.search(r"\b[1-9]\d* passed\b", last), f"no test passed on vcan0: {last!r}\n{guest_run.report}"
    assert not re.search(r"\b(failed|skipped|errors?|deselected)\b", last), (
        f"tests/vcan did not all run and pass on vcan0: {last!r}\n{guest_run.report}")


def read_candump(path: Path) -> list[fc.Frame]:
    """A candump .log as python-can's own reader reads it (not the daemon's code)."""
    return [fc.Frame(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data))
            for m in can.LogReader(str(path)) if not m.is_error_frame]


def test_daemon_replay_on_vcan0_matches_the_host_replay(guest_run: GuestRun, reference: Reference | None) -> None:
    if reference is None:
        pytest.skip(f"../shared/data/drives/{DRIVE} not found: the guest ran the daemon's output on an "
                    "encoder-built sequence, there is no drive replay to compare with")
    assert guest_run.evidence is not None, f"the guest left no evidence file:\n{guest_run.report}"
    evidence = json.loads(guest_run.evidence.read_text())
    seq = json.loads(reference.sequence.read_text())
    ref_all = read_candump(reference.log)
    seq_keys = [(f[2], f[3], bytes.fromhex(f[4])) for f in seq["frames"]]
    assert [f.key for f in ref_all] == seq_keys, "sequence.json and reference.log differ (same replay)"

    # `odonetd replay --out` (the CLI) wrote the same frames, time stamps included
    if guest_run.cli is not None:
        if guest_run.cli.returncode != 0 and "model" in guest_run.cli.stderr and seq["model"].startswith("absent"):
            print(f"`odonetd replay` cross-check not possible without the model: {guest_run.cli.stderr.strip()}")
        else:
            assert guest_run.cli.returncode == 0, f"odonetd replay failed: {guest_run.cli.stderr[-2000:]}"
            cli_frames = read_candump(guest_run.cli_log)
            assert [(round(f.t, 6), f.key) for f in cli_frames] == [(round(f.t, 6), f.key) for f in ref_all], (
                "`odonetd replay --out` wrote other frames than tools/vcan_emit.py reference")

    i0, i1 = evidence["slice_index"]
    reference_slice = ref_all[i0:i1]
    from firmware_protocol import can_frames as cf

    o = seq["output"]
    ids = cf.frame_ids(o["can_base_id"])
    rates = {ids["ODONETD_SPEED"]: o["speed_rate_hz"], ids["ODONETD_STATUS"]: o["status_rate_hz"],
             ids["ODONETD_PSEUDO_ODO"]: o["status_rate_hz"]}
    j = fc.judge(evidence, reference_slice, fc.DbcChecker(), rates)
    valid = sum(1 for f in reference_slice if f.can_id == ids["ODONETD_SPEED"] and cf.decode_speed(f.data).valid)
    print(f"\nhost replay of {DRIVE}: {len(ref_all)} frames in {reference.wall_s:.1f} s (model {seq['model']}); "
          f"slice {evidence['slice_s']} s = frames {i0}..{i1} ({valid} valid speed frames); guest run "
          f"{guest_run.wall_s:.1f} s\n{j.summary()}")
    assert not j.failures, "vcan0 capture vs the host's replay of {}:\n- {}".format(DRIVE, "\n- ".join(j.failures))


def test_module_load_order_puts_dependencies_first_and_names_what_is_missing() -> None:
    tool = _tool()
    infos = {"vcan": {"depends": ["can-dev"]}, "can_dev": {"depends": [""]},
             "can_raw": {"depends": ["can"]}, "can": {"depends": [""]},
             "virtio_pci": {"depends": ["virtio,virtio_ring"]}, "virtio": {"depends": [""]},
             "9pnet_virtio": {"depends": ["9pnet,virtio_ring"]}, "9pnet": {"depends": [""]},
             "9p": {"depends": ["9pnet,netfs"]}, "netfs": {"depends": [""]}}
    roots = ("vcan", "can_raw", "virtio_pci", "9pnet_virtio", "9p")  # the CAN and 9p part of ROOT_MODULES
    assert set(roots) <= set(tool.ROOT_MODULES)
    order = tool.module_load_order(infos, builtin={"virtio_ring"}, roots=roots)
    assert sorted(order) == sorted(infos)  # builtin virtio_ring is not loaded
    for mod, info in infos.items():
        for dep in filter(None, info["depends"][0].split(",")):
            if dep != "virtio_ring":
                assert order.index(dep.replace("-", "_")) < order.index(mod), (dep, mod, order)
    del infos["netfs"]
    with pytest.raises(tool.PrepareError, match=r"module netfs \(needed by 9p\)"):
        tool.module_load_order(infos, builtin={"virtio_ring"}, roots=roots)


def test_frame_checks_crc_is_the_catalogue_crc8_and_catches_a_flipped_bit() -> None:
    """The independent checker itself: CRC-8/SAE-J1850 check value, DBC parameters, one bit."""
    assert fc.crc8(fc.CRC_CHECK_INPUT, 0x1D, 0xFF, 0xFF) == 0x4B  # reveng catalogue check value
    checker = fc.DbcChecker()
    assert (checker.e2e.poly, checker.e2e.init, checker.e2e.xorout) == (0x1D, 0xFF, 0xFF)
    from firmware_protocol import can_frames as cf

    data = cf.encode_speed(cf.SpeedFrame(speed_mps=12.34, speed_sd_mps=0.2, valid=True, counter=5))
    good = fc.Frame(0.0, cf.frame_ids()["ODONETD_SPEED"], False, data)
    assert checker.frame_problems(good) == []
    assert checker.decode(good)["SPEED_Speed"] == pytest.approx(12.34)
    for byte in range(8):
        bad = fc.Frame(0.0, good.can_id, False, data[:byte] + bytes((data[byte] ^ 0x10,)) + data[byte + 1:])
        assert any("CRC" in p for p in checker.frame_problems(bad)), byte
    frames = [fc.Frame(k, good.can_id, False, cf.encode_speed(cf.SpeedFrame(counter=k % 16))) for k in range(40)]
    captured = frames[:10] + frames[14:]
    gap = fc.split_gap(captured, frames)
    assert gap == fc.Gap(10, 4)
    assert fc.counter_problems(captured, checker, gap, frames[10:14]) == []
    assert fc.counter_problems(captured, checker, gap, frames[10:13])  # a frame unaccounted for
    assert fc.split_gap(frames[:10] + frames[11:], frames) == fc.Gap(10, 1)
    assert isinstance(fc.split_gap(frames[:10] + [frames[12], frames[11]] + frames[13:], frames), str)


def _elf_with_note(owner: bytes, ntype: int) -> bytes:
    """A minimal ELF64 LE header with one PT_NOTE program header holding one note."""
    name = owner + b"\0"
    note = struct.pack("<III", len(name), 8, ntype) + name.ljust((len(name) + 3) // 4 * 4, b"\0") + b"\0" * 8
    ehdr = bytearray(64)
    ehdr[:6] = b"\x7fELF\x02\x01"
    struct.pack_into("<Q", ehdr, 0x20, 64)  # e_phoff
    struct.pack_into("<HH", ehdr, 0x36, 56, 1)  # e_phentsize, e_phnum
    phdr = struct.pack("<IIQQQQQQ", 4, 0, 64 + 56, 0, 0, len(note), len(note), 4)
    return bytes(ehdr) + phdr + note


def test_pvh_boot_kernel_is_found_inside_a_compressed_image_and_its_note_checked() -> None:
    tool = _tool()
    pvh, other = _elf_with_note(b"Xen", 18), _elf_with_note(b"Xen", 17)
    assert tool.elf_has_pvh_note(pvh)
    assert not tool.elf_has_pvh_note(other)
    assert not tool.elf_has_pvh_note(_elf_with_note(b"GNU", 18))
    assert not tool.elf_has_pvh_note(b"MZ" + pvh)
    bzimage = b"\x4d\x5a" + bytes(3000) + lzma.compress(pvh, format=lzma.FORMAT_XZ) + b"trailer"
    assert tool.extract_vmlinux(bzimage) == pvh
    assert tool.extract_vmlinux(b"\x1f\x8b\x08\x00" + bytes(100) + gzip.compress(pvh)) == pvh
    assert tool.extract_vmlinux(bytes(5000)) is None
