"""Replay: a recording fed back through the processing core, as fast as possible or in real time.

The records are handed to :meth:`odonetd.core.ProcessingCore.feed` with their recorded receive
times, so the same recording gives the same output bits every time, at any pace. A note record
``{"kind": "start"}`` (the daemon started a new session in the same folder) resets the core's
input state. :meth:`~odonetd.core.ProcessingCore.tick` (the frames sent while the IMU is silent)
runs where the daemon's tick produced output, which its recording marks with a
``{"kind": "tick"}`` note (a start note with ``"ticks": true``); in a recording without them (an
older daemon's, a converted drive) it runs after every record. Real-time mode
sleeps so that records are fed at their recorded spacing (the frames' timestamps are still
navigation time, as in the daemon).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from odonetd.core import Output, ProcessingCore, SerialOut, load_model
from odonetd.io.can_output import CandumpLogBackend, CanOutput, OutFrame, PythonCanBackend
from odonetd.io.track import TrackRecorder, write_track
from odonetd.recorder import ReadStats, Record, read_recording
from odonetd.speed.labels import LabelStore


class ReplayError(RuntimeError):
    """The replay cannot run: one line for the user."""


@dataclass
class ReplayStats:
    records: int = 0
    bytes: int = 0
    frames: int = 0
    speed_frames: int = 0
    serial_out: int = 0
    resets: int = 0
    ticks: int = 0
    notes: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    span_s: float = 0.0
    read: ReadStats = field(default_factory=ReadStats)


def replay_records(
    core: ProcessingCore,
    records: Iterable[Record],
    sink: Callable[[Output], None],
    *,
    realtime: bool = False,
    stats: ReplayStats | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> ReplayStats:
    st = stats if stats is not None else ReplayStats()
    t0_rec = None
    t0_wall = clock()
    first = last = None
    ticks_recorded = False
    for rec in records:
        if rec.source == "note":
            try:
                note = json.loads(rec.payload.decode())
            except (UnicodeDecodeError, json.JSONDecodeError):
                note = {"kind": "unreadable"}
            kind = note.get("kind") if isinstance(note, dict) else None
            if kind == "tick" and ticks_recorded:
                st.ticks += 1
                _sink_all(core.tick(rec.t_rx), sink, st)
                continue
            st.notes.append(note)
            if kind == "start":
                ticks_recorded = note.get("ticks") is True
                if st.records:
                    core.reset()
                    st.resets += 1
                    t0_rec = None
            continue
        if realtime:
            if t0_rec is None:
                t0_rec, t0_wall = rec.t_rx, clock()
            wait = (rec.t_rx - t0_rec) - (clock() - t0_wall)
            if wait > 0:
                sleep(wait)
        st.records += 1
        st.bytes += len(rec.payload)
        first = rec.t_rx if first is None else first
        last = rec.t_rx
        outs = core.feed(rec.source, rec.payload, rec.t_rx)
        _sink_all(outs if ticks_recorded else outs + core.tick(rec.t_rx), sink, st)
    st.wall_s = clock() - t0_wall
    st.span_s = (last - first) if first is not None else 0.0
    return st


def _sink_all(outs: list[Output], sink: Callable[[Output], None], st: ReplayStats) -> None:
    for out in outs:
        if isinstance(out, OutFrame):
            st.frames += 1
            st.speed_frames += out.name in ("speed", "ccvs1")
        elif isinstance(out, SerialOut):
            st.serial_out += 1
        sink(out)


def replay_to_output(
    cfg,
    log: str | Path,
    *,
    realtime: bool = False,
    out: str | None = None,
    interface: str | None = None,
    channel: str | None = None,
    print_frames: bool = False,
    config_dir: Path | None = None,
    labels_dir: Path | None = None,
    track: Path | None = None,
    track_every_s: float = 0.2,
) -> str:
    """``odonetd replay``: returns the one-paragraph summary to print. ``labels_dir``: harvest the
    recording's labelled samples into a label store there (as the daemon does with
    ``speed.label_store``), for ``tools/odonet_finetune.py``. ``track``: write the fused
    trajectory there (GPX 1.1, CSV for a ``.csv`` name; :mod:`odonetd.io.track`), a point every
    ``track_every_s`` seconds (0: every IMU sample)."""
    from firmware_protocol import can_frames as cf

    try:
        model = load_model(cfg, config_dir)
    except Exception as exc:  # ModelError, ConfigError
        raise ReplayError(str(exc)) from None
    store = None
    if labels_dir is not None:
        store = LabelStore(dataclasses.replace(cfg.speed.label_store, enabled=True, directory=Path(labels_dir)))
    recorder = TrackRecorder(every_s=track_every_s) if track is not None else None
    core = ProcessingCore(cfg, model, labels=store, on_sample=recorder)
    if recorder is not None:
        recorder.leap_s = lambda: core.fixes.leap_s  # GPS - UTC as the receiver last said
    output: CanOutput | None = None
    if out is not None:
        output = CanOutput(CandumpLogBackend(out, channel or cfg.output.channel), health=core.health, max_age_s=1e9)
    elif interface is not None:
        output = CanOutput(PythonCanBackend(interface, channel or cfg.output.channel), health=core.health)
    if output is not None and not output.open():
        raise ReplayError(f"cannot open the output {output.backend.name}: {core.health.states.get('can.bus')}")

    def sink(o: Output) -> None:
        if isinstance(o, OutFrame):
            if output is not None:
                output.submit(o)
            if print_frames and o.name == "speed":
                f = cf.decode_speed(o.data)
                sp = "   n/a" if f.speed_mps is None else f"{f.speed_mps:6.2f}"
                print(f"{o.t_s:.3f} speed {sp} m/s sd {f.speed_sd_mps if f.speed_sd_mps is not None else float('nan'):.3f} "
                      f"valid={int(f.valid)} zv={int(f.zero_velocity)} gnss={int(f.gnss_aided)} deg={int(f.degraded)}")

    stats = ReplayStats()
    try:
        records = read_recording(log, stats.read)
        replay_records(core, records, sink, realtime=realtime, stats=stats)
    except FileNotFoundError as exc:
        raise ReplayError(str(exc)) from None
    finally:
        if output is not None:
            output.flush()
            output.close()
        if store is not None:
            store.flush()
    track_note = _write_track(track, recorder, Path(log).name)
    h = core.health
    labels = "" if store is None else (
        f"; labels: {store.counters.kept} of {store.counters.offered} samples kept in "
        f"{store.counters.chunks_written} chunks under {store.dir} (write errors {store.counters.write_errors})")
    return (
        f"replayed {stats.records} records ({stats.bytes} bytes, {stats.span_s:.1f} s of input) in {stats.wall_s:.1f} s: "
        f"{stats.frames} frames ({stats.speed_frames} speed, {h.get('out.speed_valid')} valid, "
        f"{h.get('out.speed_degraded')} degraded); torn {stats.read.torn_tail}, corrupt {stats.read.corrupt}; "
        f"input errors {core.input_errors()}; time {core.time.state}; nav restarts {core.nav_restarts}{labels}"
        f"{track_note}"
    )


def _write_track(path: Path | None, recorder: TrackRecorder | None, name: str) -> str:
    if path is None or recorder is None:
        return ""
    try:
        write_track(path, recorder.points, name)
    except OSError as exc:
        raise ReplayError(f"{path}: track not written: {exc.strerror}") from None
    return f"; track: {len(recorder.points)} points in {recorder.segments} segments written to {path}"
