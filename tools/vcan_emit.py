#!/usr/bin/env python3
"""A recorded drive, replayed through odonetd, onto a real vcan0 through the daemon's CAN output.

    # host: drive -> recording (tools/drive_to_recording.py) -> full replay through the daemon
    python tools/vcan_emit.py reference ../shared/data/drives/wid_trial02 OUT_DIR
    # vcan host or QEMU guest: the frames of OUT_DIR/sequence.json onto vcan0, paced, captured
    python tools/vcan_emit.py emit OUT_DIR/sequence.json --channel vcan0 --evidence OUT.json

Why it is split in two (measured in the QEMU TCG guest of tools/vcan_guest.py, 1 vCPU, on the
2-core CI machine): importing python-can takes ~7 s there, numpy ~4 s, odonetd.core ~5 s,
onnxruntime ~3 s; an OdoNet-sized model costs ~20 ms per window, and the processing core
(parsers, time sync, EKF, network, frame encoding) took 32 s for 44 s of wid_trial02 input
without the model and 90 s with it. The daemon must put a frame out every 20 ms; under
emulation it needs ~36 ms per sample, so a real-time replay inside the guest cannot hold the
rate it is tested for, and an as-fast-as-possible one has no rate to test. The core is
deterministic (same input bytes and receive times give the same output bits), so:

- ``reference`` (host, full speed): converts the drive with the project's own tool, replays it
  through the daemon exactly as ``odonetd replay LOG --out FILE`` does (daemon defaults, the
  shipped model, :class:`~odonetd.core.ProcessingCore`, :func:`~odonetd.io.replay.replay_records`,
  the daemon's candump ``.log`` backend) and writes ``reference.log`` (that backend's file) and
  ``sequence.json``: every frame with the receive time of the input record that produced it,
  i.e. when the daemon, running in real time, would have emitted it.
- ``emit`` (the guest, or any host whose kernel has CAN): the daemon's output stage, built as
  the daemon builds it (:func:`odonetd.daemon.make_can_output` with ``interface: socketcan``,
  ``channel: vcan0``, the default queue/age/retry settings), gets each frame of a slice at its
  recorded time (``submit``) and is polled every ``odonetd.daemon.TICK_S`` like the daemon's
  ticker; an independent reader (tests/vcan/can_capture.py, its own process and socket) captures
  vcan0. Mid-slice the link goes down and up (``ip link set vcan0 down/up``). The evidence file
  holds the capture (kernel receive timestamps), the submit times, the daemon's ``can.*``
  counters and state changes, and the link events; tests/vcan/frame_checks.py judges it.

So what crosses vcan0 is the daemon's own frames, through its own CAN output code and
python-can's ``socketcan`` interface, at the daemon's timing.

Without the model file (``speed.model``), ``reference`` replays with the network switched off
(``ProcessingCore(cfg, None)``: EKF with GNSS/NHC/ZUPT only) and says so in the sequence's
``model`` field; the frames are still the daemon's.

Deliberate fault for the self-test: ``ODONETD_VCAN_SELFTEST_BREAK_CRC=1`` makes ``emit`` flip one
bit of the CRC byte of one speed frame before handing it to the CAN output (a broken emitter:
the tests must then fail).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import selectors
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SEQUENCE_FORMAT = "odonetd-vcan-sequence/1"
EVIDENCE_FORMAT = "odonetd-vcan-evidence/1"
CAPTURE = REPO / "tests" / "vcan" / "can_capture.py"
DRIVE_TO_RECORDING = REPO / "tools" / "drive_to_recording.py"
END_ID = 0x1FFFFFFF  # the capture's end marker (tests/vcan/can_capture.py)
DEFAULT_SLICE_S = 45.0
READY_TIMEOUT_S = 180.0  # python-can's import under emulation


def log(msg: str) -> None:
    print(f"vcan-emit: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# The sequence file


@dataclass(frozen=True)
class SeqFrame:
    t_rx: float  # receive time of the input record that produced the frame (recording clock)
    t_s: float  # the frame's own time stamp (navigation time, as in the candump log)
    can_id: int
    ext: bool
    data: bytes
    name: str

    def to_json(self) -> list:
        return [self.t_rx, self.t_s, self.can_id, self.ext, self.data.hex(), self.name]

    @classmethod
    def from_json(cls, row: list) -> SeqFrame:
        t_rx, t_s, can_id, ext, data, name = row
        return cls(float(t_rx), float(t_s), int(can_id), bool(ext), bytes.fromhex(data), str(name))


def read_sequence(path: Path) -> dict:
    doc = json.loads(Path(path).read_text())
    if doc.get("format") != SEQUENCE_FORMAT:
        raise ValueError(f"{path}: field 'format' is {doc.get('format')!r}, expected {SEQUENCE_FORMAT!r}")
    doc["frames"] = [SeqFrame.from_json(r) for r in doc["frames"]]
    return doc


def write_sequence(path: Path, frames: list[SeqFrame], **meta) -> None:
    doc = {"format": SEQUENCE_FORMAT, **meta, "frames": [f.to_json() for f in frames]}
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    os.replace(tmp, path)


def default_slice(frames: list[SeqFrame], length_s: float = DEFAULT_SLICE_S) -> tuple[float, float]:
    """From 1 s before the first valid speed frame (else the start), ``length_s`` long; seconds
    relative to the first frame's receive time."""
    from firmware_protocol import can_frames as cf

    base = frames[0].t_rx
    start = 0.0
    for f in frames:
        if f.name == "speed":
            try:
                if cf.decode_speed(f.data).valid:
                    start = max(0.0, f.t_rx - base - 1.0)
                    break
            except ValueError:
                continue
    end = min(start + length_s, frames[-1].t_rx - base + 1e-6)
    start = max(0.0, min(start, end - length_s))
    return round(start, 3), round(end, 3)


def synthetic_sequence(duration_s: float = 15.0, speed_hz: float = 50.0, status_hz: float = 1.0) -> list[SeqFrame]:
    """A frame sequence built with firmware_protocol/can_frames.py's encoders (for a vcan test
    without recorded drives): SPEED at 50 Hz, STATUS + PSEUDO_ODO at 1 Hz, as the core orders them."""
    from firmware_protocol import can_frames as cf

    ids = cf.frame_ids()
    alive = {k: cf.AliveCounter() for k in ("speed", "status", "odo")}
    out: list[SeqFrame] = []
    n = int(round(duration_s * speed_hz))
    per_status = int(round(speed_hz / status_hz))
    for k in range(n):
        t = 1000.0 + k / speed_hz
        v = 8.0 * min(1.0, k / (3 * speed_hz))
        sp = cf.SpeedFrame(speed_mps=round(v, 2), speed_sd_mps=0.05 + 0.001 * (k % 7), valid=k > 10,
                           zero_velocity=v == 0.0, gnss_aided=True, latency_ms=k % 5,
                           counter=alive["speed"].next())
        out.append(SeqFrame(t, t, ids["ODONETD_SPEED"], False, cf.encode_speed(sp), "speed"))
        if k % per_status == 0:
            st = cf.StatusFrame(fusion_mode=cf.FusionMode.GNSS_AIDED, input_errors=k // 100,
                                gnss_age_s=0, counter=alive["status"].next())
            po = cf.PseudoOdoFrame(net_speed_raw_mps=v, net_speed_filtered_mps=v, odo_scale=1.0,
                                   odo_offset_mps=0.0, counter=alive["odo"].next())
            out.append(SeqFrame(t, t, ids["ODONETD_STATUS"], False, cf.encode_status(st), "status"))
            out.append(SeqFrame(t, t, ids["ODONETD_PSEUDO_ODO"], False, cf.encode_pseudo_odo(po), "pseudo_odo"))
    return out


# --------------------------------------------------------------------------------------------
# reference: the full replay on the host


def make_recording(drive: Path, out: Path) -> None:
    """The project's own converter (tools/drive_to_recording.py), as a user runs it."""
    res = subprocess.run([sys.executable, str(DRIVE_TO_RECORDING), str(drive), "-o", str(out)],
                         capture_output=True, text=True, cwd=REPO)
    if res.returncode != 0:
        raise RuntimeError(f"{DRIVE_TO_RECORDING.name} {drive} failed (exit {res.returncode}): "
                           f"{res.stderr.strip() or res.stdout.strip()}")
    log(res.stdout.strip())


def replay_reference(recording: Path, out_dir: Path, config_path: Path | None = None) -> dict:
    """Replay ``recording`` as ``odonetd replay RECORDING --out reference.log`` does (see
    odonetd/io/replay.py: replay_to_output) and also keep each frame's receive time."""
    from odonetd.config import config_from_mapping, load_config
    from odonetd.core import ProcessingCore, load_model
    from odonetd.io.can_output import CandumpLogBackend, CanOutput, OutFrame
    from odonetd.io.replay import replay_records
    from odonetd.recorder import read_recording

    # no file: the daemon's own defaults (Config() + DAEMON_DEFAULTS), as `odonetd replay` uses
    cfg = load_config(config_path) if config_path else config_from_mapping({}, source="<defaults>")
    config_dir = config_path.resolve().parent if config_path else None
    try:
        model = load_model(cfg, config_dir)
        model_note = f"{cfg.speed.model.onnx_path} (sha256 {getattr(getattr(model, 'info', None), 'sha256', '?')})"
    except Exception as exc:  # ModelError / ConfigError: the file is not there (yet)
        model = None
        model_note = f"absent ({' '.join(str(exc).split())}): replayed with the network switched off"
        log(f"WARNING: model {model_note}")
    core = ProcessingCore(cfg, model)
    ref_log = out_dir / "reference.log"
    output = CanOutput(CandumpLogBackend(ref_log, cfg.output.channel), health=core.health, max_age_s=1e9)
    if not output.open():
        raise RuntimeError(f"cannot write {ref_log}: {core.health.states.get('can.bus')}")
    frames: list[SeqFrame] = []
    current = {"t_rx": None}

    def records():
        for rec in read_recording(recording):
            current["t_rx"] = rec.t_rx
            yield rec

    def sink(o) -> None:
        if isinstance(o, OutFrame):
            output.submit(o)
            frames.append(SeqFrame(current["t_rx"], o.t_s, o.can_id, o.extended, bytes(o.data), o.name))

    t0 = time.monotonic()
    try:
        stats = replay_records(core, records(), sink)
    finally:
        output.flush()
        output.close()
    wall = time.monotonic() - t0
    if output.sent != len(frames) or output.queue:
        raise RuntimeError(f"{ref_log}: {output.sent} of {len(frames)} frames written")
    o = cfg.output
    meta = {
        "recording": str(recording), "model": model_note, "replay_wall_s": round(wall, 2),
        "records": stats.records, "span_s": round(stats.span_s, 3),
        "output": {"speed_rate_hz": o.speed_rate_hz, "status_rate_hz": o.status_rate_hz,
                   "can_base_id": o.can_base_id, "frame_format": o.frame_format,
                   "max_age_s": o.max_age_s, "queue_max": o.queue_max, "retry_period_s": o.retry_period_s},
        "slice_s": list(default_slice(frames)) if frames else [0.0, 0.0],
    }
    write_sequence(out_dir / "sequence.json", frames, **meta)
    log(f"replayed {recording.name}: {stats.records} records ({stats.span_s:.1f} s) in {wall:.1f} s, "
        f"{len(frames)} frames -> {ref_log}, {out_dir / 'sequence.json'}; model {model_note}")
    return meta


def cmd_reference(args: argparse.Namespace) -> int:
    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    rec = out / "drive.orec"
    if args.drive.suffix == ".orec":
        rec = args.drive
    else:
        make_recording(args.drive, rec)
    meta = replay_reference(rec, out, args.config)
    print(json.dumps({k: v for k, v in meta.items()}, indent=1))
    return 0


# --------------------------------------------------------------------------------------------
# emit: the daemon's output stage on a real SocketCAN interface


class _StateLog(logging.Handler):
    """Collects the daemon's health log lines (one per state change)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.lines: list[tuple[float, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append((time.time(), record.getMessage()))


class Reader:
    """tests/vcan/can_capture.py in its own process: an independent reader on the channel."""

    def __init__(self, channel: str, timeout_s: float) -> None:
        self.channel = channel
        self.proc = subprocess.Popen(
            [sys.executable, str(CAPTURE), "--channel", channel, "--timeout", str(timeout_s)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if sel.select(timeout=1.0):
                line = self.proc.stdout.readline()
                if line.strip() == "READY":
                    return
                if line == "":
                    break
        self.proc.kill()
        _, err = self.proc.communicate()
        raise RuntimeError(f"capture process never became READY on {channel}: {err[-2000:]}")

    def finish(self) -> dict:
        import can

        with can.Bus(interface="socketcan", channel=self.channel) as bus:
            bus.send(can.Message(arbitration_id=END_ID, is_extended_id=True, data=b"END"))
        try:
            out, err = self.proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        if self.proc.returncode != 0:
            raise RuntimeError(f"capture process exited {self.proc.returncode} (2: end marker never "
                               f"arrived): {err[-2000:]}")
        return json.loads(out)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def _ip_link(channel: str, state: str, events: list[dict]) -> None:
    ip = shutil.which("ip") or "/usr/sbin/ip"
    t0 = time.time()
    res = subprocess.run([ip, "link", "set", channel, state], capture_output=True, text=True)
    events.append({"state": state, "t_start": t0, "t_done": time.time(), "rc": res.returncode,
                   "stderr": res.stderr.strip()})


def link_is_up(channel: str) -> bool:
    return bool(int((Path("/sys/class/net") / channel / "flags").read_text(), 16) & 0x1)


def emit(sequence: dict, channel: str = "vcan0", slice_s: tuple[float, float] | None = None,
         down_at_s: float | None = None, down_for_s: float = 2.5, lead_s: float = 0.3,
         break_crc: bool | None = None) -> dict:
    """Send a slice of the sequence through the daemon's CAN output on ``channel`` at the recorded
    pace, with an independent reader capturing it; returns the evidence (a JSON-able dict).

    ``slice_s`` is relative to the first frame's receive time; ``down_at_s`` relative to the start
    of the slice (None: the link stays up)."""
    from odonetd.config import config_from_mapping
    from odonetd.daemon import TICK_S, make_can_output
    from odonetd.health import Health
    from odonetd.io.can_output import OutFrame

    t_import = time.monotonic()
    frames_all: list[SeqFrame] = sequence["frames"]
    base = frames_all[0].t_rx
    a, b = slice_s if slice_s is not None else tuple(sequence.get("slice_s") or (0.0, 1e18))
    idx = [i for i, f in enumerate(frames_all) if a <= f.t_rx - base < b]
    if not idx:
        raise ValueError(f"slice {a}:{b} s holds no frame (the sequence spans "
                         f"{frames_all[-1].t_rx - base:.1f} s)")
    i0, i1 = idx[0], idx[-1] + 1
    frames = frames_all[i0:i1]
    if break_crc is None:
        break_crc = os.environ.get("ODONETD_VCAN_SELFTEST_BREAK_CRC") == "1"
    broken_at = None
    if break_crc:  # the deliberately broken emitter: one bit of one speed frame's CRC byte
        speed = [k for k, f in enumerate(frames) if f.name == "speed"]
        broken_at = speed[min(100, len(speed) - 1)]

    state_log = _StateLog()
    hlog = logging.getLogger("odonetd.vcan-emit.health")
    hlog.setLevel(logging.DEBUG)
    hlog.propagate = False
    hlog.addHandler(state_log)
    health = Health(hlog)
    cfg = config_from_mapping({"output": {"interface": "socketcan", "channel": channel}},
                              source="<tools/vcan_emit.py>")
    output = make_can_output(cfg, health)
    span = frames[-1].t_rx - frames[0].t_rx
    reader = Reader(channel, timeout_s=span + 240.0)
    t_ready = time.monotonic()
    link_events: list[dict] = []
    threads: list[threading.Thread] = []
    submit_wall: list[float] = []
    lateness: list[float] = []
    crashed = None
    try:
        if not output.open():
            raise RuntimeError(f"the daemon's CAN output cannot open {channel}: {health.states}")
        t0 = time.monotonic() + lead_s
        due = [t0 + (f.t_rx - frames[0].t_rx) for f in frames]
        events = []
        if down_at_s is not None:
            events = [(t0 + down_at_s, "down"), (t0 + down_at_s + down_for_s, "up")]
        next_tick = t0
        k = 0
        while k < len(frames):
            now = time.monotonic()
            if events and now >= events[0][0]:
                _, state = events.pop(0)
                th = threading.Thread(target=_ip_link, args=(channel, state, link_events), daemon=True)
                th.start()
                threads.append(th)
                continue
            if now >= due[k]:
                f = frames[k]
                data = f.data
                if k == broken_at:
                    data = bytes((data[0] ^ 0x01,)) + data[1:]
                lateness.append(now - due[k])
                submit_wall.append(time.time())
                output.submit(OutFrame(f.t_s, f.can_id, data, f.ext, f.name))
                k += 1
                continue
            if now >= next_tick:
                output.poll(now)
                next_tick = max(next_tick + TICK_S, now)
                continue
            wake = min(due[k], next_tick, events[0][0] if events else due[k])
            time.sleep(max(0.0, wake - now))
        for th in threads:
            th.join(10.0)
        # the daemon's stop path: flush what is still queued, then close
        t_end = time.monotonic() + 1.0
        while output.queue and time.monotonic() < t_end:
            output.poll()
            time.sleep(TICK_S)
        output.flush(0.5)
    except Exception as exc:  # the output must not raise: record it, the checks fail on it
        crashed = f"{type(exc).__name__}: {exc}"
    finally:
        if not link_is_up(channel):
            _ip_link(channel, "up", link_events)  # never leave the channel down
        try:
            capture = reader.finish()
        finally:
            reader.kill()
    output.close()
    return {
        "format": EVIDENCE_FORMAT,
        "channel": channel,
        "sequence": {k: v for k, v in sequence.items() if k != "frames"},
        "slice_s": [a, b],
        "slice_index": [i0, i1],
        "down_at_s": down_at_s, "down_for_s": down_for_s if down_at_s is not None else None,
        "link_events": link_events,
        "submit_wall": submit_wall,
        "lateness_ms": _percentiles_ms(lateness),
        "output": {"sent": output.sent, "queue_left": len(output.queue), "state": output.state,
                   "counters": {k: v for k, v in sorted(health.counters.items())},
                   "state_log": state_log.lines},
        "crashed": crashed,
        "reader_ready_s": round(t_ready - t_import, 2),
        "capture": capture,
    }


def _percentiles_ms(xs: list[float]) -> dict:
    """How late the emitter handed frames to the output vs the recorded schedule."""
    if not xs:
        return {}
    d = sorted(xs)
    q = lambda p: round(1e3 * d[min(len(d) - 1, int(p * (len(d) - 1)))], 3)  # noqa: E731
    return {"median": q(0.5), "p90": q(0.9), "p99": q(0.99), "max": q(1.0),
            "over_10ms": sum(x > 0.010 for x in d)}


def parse_slice(text: str | None) -> tuple[float, float] | None:
    if text is None or text == "":
        return None
    if text == "all":
        return (0.0, 1e18)
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise ValueError(f"slice {text!r}: expected START:END in seconds, or 'all'") from None
    if not b > a:
        raise ValueError(f"slice {text!r}: END must be after START")
    return (a, b)


def cmd_emit(args: argparse.Namespace) -> int:
    seq = read_sequence(args.sequence)
    ev = emit(seq, args.channel, parse_slice(args.slice), args.down_at, args.down_for)
    Path(args.evidence).write_text(json.dumps(ev) + "\n")
    cap = ev["capture"]
    log(f"{len(ev['submit_wall'])} frames submitted, {ev['output']['sent']} sent, "
        f"{len(cap['frames'])} captured; counters {ev['output']['counters']}; crashed: {ev['crashed']}")
    return 0 if ev["crashed"] is None else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="action", required=True)
    rp = sub.add_parser("reference", help="host: drive -> recording -> full replay -> sequence.json")
    rp.add_argument("drive", type=Path, help="a drive folder of ../shared/data/drives, or an .orec recording")
    rp.add_argument("out_dir", type=Path)
    rp.add_argument("--config", type=Path, help="daemon config file (default: built-in defaults)")
    rp.set_defaults(func=cmd_reference)
    ep = sub.add_parser("emit", help="vcan: a slice of sequence.json through the daemon's CAN output")
    ep.add_argument("sequence", type=Path)
    ep.add_argument("--channel", default="vcan0")
    ep.add_argument("--evidence", type=Path, required=True, help="JSON file to write")
    ep.add_argument("--slice", help="START:END s from the first frame, or 'all' (default: the sequence's slice_s)")
    ep.add_argument("--down-at", type=float, help="take the link down this many s into the slice")
    ep.add_argument("--down-for", type=float, default=2.5, help="for this many s")
    ep.set_defaults(func=cmd_emit)
    args = ap.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
