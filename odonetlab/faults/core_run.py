"""Feeding records through the processing core synchronously, and judging what came out.

    run = run_core(cfg, records)               # every record through core.feed + core.tick
    run.speeds                                 # [(drive time, SpeedFrame)] decoded from the frames
    run.statuses                               # [(drive time, StatusFrame)]
    run.position_error_m(sim_result)           # horizontal error of the filter vs the truth

The frames are decoded with :mod:`firmware_protocol.can_frames` (E2E CRC and alive counter
checked), as a consumer on the bus would.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import can_frames as cf
from odonetd.core import CoreSample, ProcessingCore, load_model
from odonetd.io.can_output import OutFrame
from odonetd.nav.earth import llh_to_ned

from odonetlab.faults.inputs import GPS0_S


@dataclass
class CoreRun:
    core: ProcessingCore
    frames: list[OutFrame] = field(default_factory=list)
    nav_t: list[float] = field(default_factory=list)  # drive time of each IMU sample with a solution
    nav_llh: list[np.ndarray] = field(default_factory=list)
    nav_valid: list[bool] = field(default_factory=list)

    @property
    def speeds(self) -> list[tuple[float, cf.SpeedFrame]]:
        return [(f.t_s - GPS0_S, cf.decode_speed(f.data)) for f in self.frames if f.name == "speed"]

    @property
    def statuses(self) -> list[tuple[float, cf.StatusFrame]]:
        return [(f.t_s - GPS0_S, cf.decode_status(f.data)) for f in self.frames if f.name == "status"]

    def position_error_m(self, res) -> tuple[np.ndarray, np.ndarray]:
        """(drive times, horizontal error in m) of the filter's IMU position against the truth,
        for the samples where the filter was initialised."""
        t = np.array(self.nav_t)
        ok = np.array(self.nav_valid, dtype=bool)
        if not ok.any():
            return np.zeros(0), np.zeros(0)
        t = t[ok]
        llh = np.array(self.nav_llh)[ok]
        truth = np.column_stack([np.interp(t, res.t_s, res.truth.llh[:, i]) for i in range(3)])
        ref = truth[0]
        err = np.array([llh_to_ned(a, ref) - llh_to_ned(b, ref) for a, b in zip(llh, truth)])
        return t, np.hypot(err[:, 0], err[:, 1])


def fork_core(core: ProcessingCore) -> ProcessingCore:
    """An independent copy of ``core`` in its current state (sharing only the read-only model), to
    run several continuations of one drive. A ring window's row views are rebuilt on the copy's
    buffer (``deepcopy`` copies numpy views as separate arrays)."""
    from odonetd.speed.window import RingWindow

    memo = {id(core.model): core.model, id(core.health._log): core.health._log}
    new = copy.deepcopy(core, memo)
    for obj in vars(new.pseudo).values() if new.pseudo is not None else ():
        if isinstance(obj, RingWindow):
            obj._views = [obj._buf[k : k + obj.length][None] for k in range(obj.length)]
    return new


def run_core(cfg, records, *, model=None, core: ProcessingCore | None = None, until_s: float | None = None,
             from_s: float | None = None) -> CoreRun:
    """Every record (but notes) through ``core.feed`` then ``core.tick``, as ``odonetd replay``;
    only the records of drive time (``t_rx - 1000``) in ``(from_s, until_s]``."""
    if core is None:
        core = ProcessingCore(cfg, model if model is not None else load_model(cfg))
    run = CoreRun(core)

    def on_sample(s: CoreSample) -> None:
        sol = s.solution
        if sol is not None:
            run.nav_t.append(s.t_s - GPS0_S)
            run.nav_llh.append(np.asarray(sol.llh, dtype=float))
            run.nav_valid.append(bool(sol.initialised))

    core.on_sample = on_sample
    for r in records:
        if r.source == "note":
            continue
        if until_s is not None and r.t_rx - 1000.0 > until_s:
            break
        if from_s is not None and r.t_rx - 1000.0 <= from_s:
            continue
        for o in core.feed(r.source, r.data, r.t_rx) + core.tick(r.t_rx):
            if isinstance(o, OutFrame):
                run.frames.append(o)
    core.on_sample = None
    return run


def windows(speeds, t0: float, t1: float):
    return [s for t, s in speeds if t0 <= t < t1]


def good(s: cf.SpeedFrame) -> bool:
    """A speed frame a consumer would use without reservation."""
    return bool(s.valid and not s.degraded and s.speed_mps is not None)


def recovery_time(speeds, t_fault_end: float, hold_s: float = 1.0, horizon_s: float = 30.0,
                  ok=good) -> float | None:
    """Seconds after ``t_fault_end`` until the speed frames are ``ok`` and stay so for
    ``hold_s``; None if that does not happen within ``horizon_s``."""
    after = [(t, s) for t, s in speeds if t_fault_end <= t < t_fault_end + horizon_s + hold_s]
    start = None
    for t, s in after:
        if ok(s):
            if start is None:
                start = t
            if t - start >= hold_s:
                return max(start - t_fault_end, 0.0)
        else:
            start = None
    return None
