"""Checks of a CAN capture against a reference, used inside the vcan guest and on the host.

Pure functions, no CAN socket: tests/vcan/test_daemon_output_vcan.py (inside the guest, on the
capture it just made) and tests/test_vcan_in_qemu.py (on the host, on the evidence the guest
left, against the host's own replay) run the same checks.

Independent of the daemon's code on purpose: frames are decoded with cantools from
firmware_protocol/odonetd.dbc, and the E2E CRC is recomputed here from what the DBC says
(its file comment names the algorithm, CRC-8/SAE-J1850 "poly 0x1D, init 0xFF, xorout 0xFF",
the covered bytes and the per-frame data IDs; the CRC signal's position comes from the DBC's
signal table) by a bitwise implementation of its own, never by firmware_protocol.crc.

Public API::

    Frame(t, can_id, ext, data)                       # one frame; t = a time stamp in s
    DbcChecker(dbc_path)                              # .decode(frame) / .frame_problems(frame)
    crc8(data, poly, init, xorout) -> int             # bitwise, MSB first (no table)
    split_gap(captured, reference) -> Gap             # captured == reference minus one block?
    counter_problems(frames, checker, gap) -> list[str]
    interval_stats(ts) -> dict                        # rate, median/p99/max interval, ms
    judge(evidence, reference, checker, rates_hz) -> Judgement   # one tools/vcan_emit.py run
"""

from __future__ import annotations

import json
import math
import re
import statistics
from dataclasses import dataclass
from pathlib import Path

import cantools

REPO = Path(__file__).resolve().parents[2]
DBC_PATH = REPO / "firmware_protocol" / "odonetd.dbc"
CRC_CHECK_INPUT = b"123456789"  # the CRC catalogue's check input ("reveng")


@dataclass(frozen=True)
class Frame:
    t: float
    can_id: int
    ext: bool
    data: bytes

    @property
    def key(self) -> tuple[int, bool, bytes]:
        """What must be identical on the wire: ID, ID format, payload."""
        return (self.can_id, self.ext, self.data)

    def __str__(self) -> str:
        return f"{self.can_id:0{8 if self.ext else 3}X}#{self.data.hex().upper()} (t={self.t:.4f})"


def crc8(data: bytes, poly: int, init: int, xorout: int) -> int:
    """A plain bitwise, MSB-first, non-reflected CRC-8 (the textbook shift register)."""
    reg = init
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ xorout


@dataclass(frozen=True)
class E2ESpec:
    """What the DBC says about the E2E protection, read from its text."""

    poly: int
    init: int
    xorout: int
    data_ids: dict[str, int]  # message name -> data ID


def e2e_spec_from_dbc_text(text: str, where: str = "DBC") -> E2ESpec:
    m = re.search(r"poly 0x([0-9A-Fa-f]+), init 0x([0-9A-Fa-f]+), xorout 0x([0-9A-Fa-f]+)", text)
    if not m:
        raise ValueError(f"{where}: no 'poly 0x.., init 0x.., xorout 0x..' in its comments")
    ids = re.search(r"data IDs ([^.;\"]+)", text)
    if not ids:
        raise ValueError(f"{where}: no 'data IDs NAME 0x...' in its comments")
    data_ids = {name: int(v, 16) for name, v in re.findall(r"(\w+) 0x([0-9A-Fa-f]+)", ids.group(1))}
    if not data_ids:
        raise ValueError(f"{where}: cannot read the data IDs from {ids.group(0)!r}")
    if "low byte first" not in text or "bytes 1..7" not in text:
        raise ValueError(f"{where}: the CRC coverage ('data ID (low byte first) and bytes 1..7') changed: "
                         "update tests/vcan/frame_checks.py")
    return E2ESpec(int(m.group(1), 16), int(m.group(2), 16), int(m.group(3), 16), data_ids)


class DbcChecker:
    """Decodes frames with cantools and checks their E2E CRC as the DBC describes it."""

    def __init__(self, dbc_path: Path = DBC_PATH) -> None:
        text = Path(dbc_path).read_text()
        self.db = cantools.database.load_string(text, database_format="dbc")
        self.e2e = e2e_spec_from_dbc_text(text, str(dbc_path))
        self._crc_byte: dict[int, int] = {}
        self._counter: dict[int, str] = {}
        self._decoded: dict[tuple[int, bytes], dict] = {}
        for msg in self.db.messages:
            crc = [s for s in msg.signals if s.name.endswith("_CRC")]
            cnt = [s for s in msg.signals if s.name.endswith("_Counter")]
            if crc:
                s = crc[0]
                if s.length != 8 or s.start % 8 or s.byte_order != "little_endian":
                    raise ValueError(f"{dbc_path}: {msg.name}.{s.name} is not one whole byte")
                if msg.name not in self.e2e.data_ids:
                    raise ValueError(f"{dbc_path}: {msg.name} has a CRC but no data ID in the comment")
                self._crc_byte[msg.frame_id] = s.start // 8
            if cnt:
                self._counter[msg.frame_id] = cnt[0].name

    def message(self, frame: Frame):
        try:
            return self.db.get_message_by_frame_id(frame.can_id)
        except KeyError:
            return None

    def name(self, frame: Frame) -> str:
        msg = self.message(frame)
        return msg.name if msg is not None else f"0x{frame.can_id:X}"

    def decode(self, frame: Frame) -> dict:
        """Physical values (choices not applied), as cantools reads them from the DBC."""
        key = (frame.can_id, frame.data)
        if key not in self._decoded:
            self._decoded[key] = dict(self.db.decode_message(frame.can_id, frame.data, decode_choices=False))
        return self._decoded[key]

    def expected_crc(self, frame: Frame) -> int | None:
        """The CRC recomputed from the DBC's description; None for a frame without one."""
        msg = self.message(frame)
        pos = self._crc_byte.get(frame.can_id)
        if msg is None or pos is None:
            return None
        did = self.e2e.data_ids[msg.name]
        covered = bytes((did & 0xFF, did >> 8)) + frame.data[:pos] + frame.data[pos + 1:]
        return crc8(covered, self.e2e.poly, self.e2e.init, self.e2e.xorout)

    def counter(self, frame: Frame) -> int | None:
        sig = self._counter.get(frame.can_id)
        return None if sig is None else int(self.decode(frame)[sig])

    def frame_problems(self, frame: Frame) -> list[str]:
        msg = self.message(frame)
        if msg is None:
            return [f"{frame}: ID not in the DBC"]
        if frame.ext != msg.is_extended_frame:
            return [f"{frame}: {msg.name} is {'extended' if msg.is_extended_frame else 'standard'} in the DBC"]
        if len(frame.data) != msg.length:
            return [f"{frame}: {msg.name} has {len(frame.data)} bytes, the DBC says {msg.length}"]
        try:
            self.decode(frame)
        except Exception as exc:  # cantools raises several types
            return [f"{frame}: cantools cannot decode it as {msg.name}: {exc}"]
        want = self.expected_crc(frame)
        if want is not None:
            got = frame.data[self._crc_byte[frame.can_id]]
            if got != want:
                return [f"{frame}: {msg.name} CRC 0x{got:02X}, the DBC's CRC-8 of its bytes is 0x{want:02X}"]
        return []


@dataclass(frozen=True)
class Gap:
    """``captured == reference[:start] + reference[start + length:]``."""

    start: int
    length: int


def split_gap(captured: list[Frame], reference: list[Frame]) -> Gap | str:
    """The one contiguous block of ``reference`` that ``captured`` lacks (length 0 if none), or a
    string saying where the two differ otherwise (a changed, extra or reordered frame)."""
    got = [f.key for f in captured]
    want = [f.key for f in reference]
    n = len(want) - len(got)
    if n < 0:
        return f"{len(got)} frames captured, more than the {len(want)} sent"
    pre = 0
    while pre < len(got) and got[pre] == want[pre]:
        pre += 1
    if got[pre:] == want[pre + n:]:
        return Gap(pre, n)
    return (f"captured frame {pre} is {captured[pre]}, the reference has {reference[pre]} there"
            + (f" (or {reference[pre + n]} after a gap of {n})" if n else "")
            + f"; {len(captured)} frames captured, {len(reference)} sent, the first {pre} identical")


def counter_problems(frames: list[Frame], checker: DbcChecker, gap: Gap | None = None,
                     dropped: list[Frame] = ()) -> list[str]:
    """Each ID's alive counter steps by 1 (mod 16) from one captured frame to the next; across
    the gap (the first frame of the ID at or after ``gap.start``) by 1 + the number of frames of
    that ID in ``dropped``."""
    n_dropped: dict[int, int] = {}
    for f in dropped:
        n_dropped[f.can_id] = n_dropped.get(f.can_id, 0) + 1
    last: dict[int, int] = {}
    crossed: set[int] = set()
    problems: list[str] = []
    for i, f in enumerate(frames):
        c = checker.counter(f)
        if c is None:
            continue
        if f.can_id in last:
            want_step = 1
            if gap is not None and i >= gap.start and f.can_id not in crossed:
                crossed.add(f.can_id)
                want_step = (1 + n_dropped.get(f.can_id, 0)) % 16
            if (c - last[f.can_id]) % 16 != want_step:
                problems.append(f"{checker.name(f)} {f}: alive counter {c} after {last[f.can_id]} "
                                f"(expected a step of {want_step})")
        elif gap is not None and i >= gap.start:
            crossed.add(f.can_id)
        last[f.can_id] = c
    return problems


def interval_stats(ts: list[float]) -> dict[str, float]:
    if len(ts) < 3:
        return {"n": len(ts)}
    d = sorted(b - a for a, b in zip(ts, ts[1:]))
    return {"n": len(ts), "rate_hz": (len(ts) - 1) / (ts[-1] - ts[0]),
            "median_ms": 1e3 * statistics.median(d), "min_ms": 1e3 * d[0],
            "p01_ms": 1e3 * d[int(0.01 * (len(d) - 1))], "p99_ms": 1e3 * d[int(0.99 * (len(d) - 1))],
            "max_ms": 1e3 * d[-1]}


# --------------------------------------------------------------------------------------------
# The whole judgement of one emit run (tools/vcan_emit.py's evidence)

# Tolerances of the rate check, on the reader's kernel receive timestamps (SO_TIMESTAMP).
# The mean rate and the median interval are the rate the daemon holds; single intervals are not
# bounded tightly: under QEMU TCG on the shared 2-core CI machine the guest's vCPU is descheduled
# by the host for up to ~0.2 s now and then (measured), which says nothing about the daemon.
RATE_TOL = 0.01  # mean rate within 1 % of the configured rate (clean part of the run)
RATE_TOL_AFTER_UP = 0.03  # after the link came back (a shorter stretch)
MEDIAN_TOL_S = {"fast": 0.001, "slow": 0.010}  # median interval: periods < 0.1 s / slower frames
MAX_INTERVAL_PERIODS = 25  # no silence longer than 25 periods (0.5 s at 50 Hz) while the link is up
MAX_KERNEL_LOST = 25  # frames the kernel accepts while `ip link set down` runs, then drops (0.5 s)
RESUME_WITHIN_S = 0.5  # first frame after `ip link set up` completes
# The daemon sends a status and a pseudo-odometer frame at the start of each time base besides its
# 1 Hz schedule (start, coarse time, PPS sync: three in the first second of a drive), so the rates
# are measured from this long after the first frame captured.
STARTUP_S = 2.0


@dataclass
class Judgement:
    failures: list[str]
    figures: dict

    def summary(self) -> str:
        return json.dumps(self.figures, indent=1, default=str)


def captured_frames(evidence: dict) -> list[Frame]:
    return [Frame(f["ts"], f["id"], f["ext"], bytes.fromhex(f["data"])) for f in evidence["capture"]["frames"]]


def judge(evidence: dict, reference: list[Frame], checker: DbcChecker, rates_hz: dict[int, float]) -> Judgement:
    """Check one run: ``reference`` is the slice that was handed to the daemon's CAN output (in
    order), ``rates_hz`` the configured rate per CAN ID. Returns every failure found."""
    fail: list[str] = []
    fig: dict = {}
    cap = evidence["capture"]
    out = evidence["output"]
    counters = out["counters"]
    captured = captured_frames(evidence)
    sw = evidence["submit_wall"]
    fig["frames"] = {"reference_slice": len(reference), "submitted": len(sw), "sent": out["sent"],
                     "captured": len(captured)}
    if evidence.get("crashed"):
        fail.append(f"the emitter / the daemon's CAN output raised: {evidence['crashed']}")
    if not cap.get("ended"):
        fail.append("the reader never saw the end marker")
    if len(sw) != len(reference):
        fail.append(f"{len(sw)} frames submitted, the slice has {len(reference)}")
    odd = [f for f in cap["frames"] if f["error_frame"] or f["remote"]]
    if odd:
        fail.append(f"{len(odd)} error/remote frames captured, first {odd[0]}")

    # every captured frame: known to the DBC, decodable, CRC as the DBC describes it
    bad = [p for f in captured for p in checker.frame_problems(f)]
    fig["dbc_problems"] = len(bad)
    if bad:
        fail.append(f"{len(bad)} captured frames fail the DBC check; first: {bad[0]}")
    ref_bad = [p for f in reference for p in checker.frame_problems(f)]
    if ref_bad:
        fail.append(f"{len(ref_bad)} reference frames fail the DBC check; first: {ref_bad[0]}")

    # the stream: the reference, minus at most one block (the frames lost while the link was down)
    gap = split_gap(captured, reference)
    if isinstance(gap, str):
        fail.append(f"the captured stream is not the reference: {gap}")
        return Judgement(fail, fig)
    dropped = reference[gap.start:gap.start + gap.length]
    fig["gap"] = {"start": gap.start, "length": gap.length}
    decoded_diff = next((i for i, (c, r) in enumerate(zip(captured, reference[:gap.start] + reference[gap.start + gap.length:]))
                         if checker.decode(c) != checker.decode(r)), None)
    if decoded_diff is not None:
        fail.append(f"captured frame {decoded_diff} decodes differently from the reference")
    cnt = counter_problems(captured, checker, gap, dropped)
    if cnt:
        fail.append(f"{len(cnt)} alive counter problems; first: {cnt[0]}")

    n_drop = counters.get("can.dropped_stale", 0) + counters.get("can.dropped_queue_full", 0)
    kernel_lost = out["sent"] - len(captured)
    fig["daemon_counters"] = counters
    fig["kernel_lost"] = kernel_lost
    if out["queue_left"]:
        fail.append(f"{out['queue_left']} frames still queued in the CAN output at the end")
    if len(sw) != out["sent"] + n_drop + out["queue_left"]:
        fail.append(f"the daemon's counters do not add up: {len(sw)} submitted != {out['sent']} sent + "
                    f"{n_drop} dropped + {out['queue_left']} queued ({counters})")
    if kernel_lost < 0:
        fail.append(f"the reader captured {len(captured)} frames, more than the {out['sent']} the output sent")

    down = next((e for e in evidence["link_events"] if e["state"] == "down"), None)
    up = next((e for e in evidence["link_events"] if e["state"] == "up"), None)
    errors = cap["errors"]
    fig["reader_errors"] = len(errors)
    t_end_clean = math.inf
    if evidence.get("down_at_s") is None:
        if gap.length or kernel_lost or n_drop:
            fail.append(f"frames lost with the link up: gap {gap}, dropped {n_drop}, kernel lost {kernel_lost}")
        if errors:
            fail.append(f"the reader saw receive errors with the link up: {errors[:3]}")
    elif down is None or up is None or down["rc"] or up["rc"]:
        fail.append(f"`ip link set down/up` did not both run: {evidence['link_events']}")
    else:
        t_end_clean = down["t_start"]
        refusals = [t for t, line in out["state_log"] if "-> down" in line]
        t_refused = refusals[0] if refusals else math.inf
        fig["link"] = {"ip_down_s": down["t_done"] - down["t_start"], "ip_up_s": up["t_done"] - up["t_start"],
                       "down_s": up["t_done"] - down["t_start"]}
        if counters.get("can.bus_down", 0) < 1 or not refusals:
            fail.append(f"the link was down but the daemon counted no refusal (can.bus_down): {counters}")
        if not any("down -> up" in line for t, line in out["state_log"] if t >= up["t_start"]):
            fail.append(f"the daemon's CAN output never went back up: {out['state_log']}")
        if gap.length == 0:
            fail.append("the link was down and not a frame was lost: was it really down?")
        else:
            first_t, last_t = sw[gap.start], sw[gap.start + gap.length - 1]
            if first_t < down["t_start"] or last_t > up["t_done"]:
                fail.append(f"frames lost outside the down period: submitted {first_t - down['t_start']:+.3f} s .. "
                            f"{last_t - up['t_done']:+.3f} s around it")
            if gap.length != n_drop + kernel_lost:
                fail.append(f"{gap.length} frames missing, the daemon counted {n_drop} dropped and the "
                            f"kernel took {kernel_lost} it never delivered")
            lost_t = sw[gap.start:gap.start + max(kernel_lost, 0)]
            if kernel_lost > MAX_KERNEL_LOST or any(not down["t_start"] <= t <= t_refused for t in lost_t):
                fail.append(f"{kernel_lost} frames accepted by the kernel but never delivered, submitted at "
                            f"{[round(t - down['t_start'], 3) for t in lost_t]} s after `ip link set down` "
                            f"started (first refusal at {t_refused - down['t_start']:+.3f} s): only frames sent "
                            "while the link is going down may vanish like that")
            if gap.start < len(captured):
                resume = captured[gap.start].t - up["t_done"]
                fig["link"]["resume_s"] = resume
                if not -0.05 <= resume <= RESUME_WITHIN_S:
                    fail.append(f"sending resumed {resume:.3f} s after `ip link set up` completed")
            else:
                fail.append("not a frame was captured after the link came back up")
        late_err = [e for e in errors if e.get("errno") != 100 or not down["t_start"] - 0.05 <= e["t"] <= up["t_done"] + 0.5]
        if late_err:
            fail.append(f"reader errors other than ENETDOWN while the link was down: {late_err[:3]}")

    # rates, from the reader's kernel timestamps
    fig["rates"] = {}
    for can_id, hz in sorted(rates_hz.items()):
        name = checker.name(Frame(0, can_id, False, b""))
        period = 1.0 / hz
        t0_clean = captured[0].t + STARTUP_S if captured else 0.0
        clean = [f.t for f in captured if f.can_id == can_id and t0_clean <= f.t < t_end_clean]
        st = interval_stats(clean)
        fig["rates"][name] = {"clean": st}
        if st["n"] < 3:
            if any(f.can_id == can_id for f in reference):
                fail.append(f"{name}: only {st['n']} frames in the clean part of the run")
            continue
        tol = MEDIAN_TOL_S["fast" if period < 0.1 else "slow"]
        if abs(st["rate_hz"] - hz) > RATE_TOL * hz:
            fail.append(f"{name}: {st['rate_hz']:.3f} Hz on vcan0, configured {hz:g} Hz (tolerance {RATE_TOL:.0%})")
        if abs(st["median_ms"] / 1e3 - period) > tol:
            fail.append(f"{name}: median interval {st['median_ms']:.2f} ms, period {1e3 * period:g} ms "
                        f"(tolerance {1e3 * tol:g} ms)")
        if st["max_ms"] / 1e3 > MAX_INTERVAL_PERIODS * period and period < 0.1:
            fail.append(f"{name}: a {st['max_ms']:.0f} ms silence with the link up")
        if up is not None and t_end_clean < math.inf:
            after = [f.t for f in captured if f.can_id == can_id and f.t > up["t_done"] + 1.0]
            sa = interval_stats(after)
            fig["rates"][name]["after_up"] = sa
            if period < 0.1 and sa["n"] >= 3 and abs(sa["rate_hz"] - hz) > RATE_TOL_AFTER_UP * hz:
                fail.append(f"{name}: {sa['rate_hz']:.3f} Hz after the link came back, configured {hz:g} Hz")
            if period < 0.1 and sa["n"] < 3:
                fail.append(f"{name}: {sa['n']} frames more than 1 s after the link came back")
    return Judgement(fail, fig)
