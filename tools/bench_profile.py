#!/usr/bin/env python3
"""Where the processing core's time goes: a per-stage breakdown and a cProfile of the bench replay.

    python tools/bench_profile.py                  # stage table (wall time, no profiler overhead)
    python tools/bench_profile.py --cprofile 25    # the cProfile top 25 by own time instead
    python tools/bench_profile.py --cprofile 40 --slowest 97 --sort cumtime   # only the samples above the p97
    python tools/bench_profile.py --classes        # thread CPU per kind of sample, and which make the p99
    python tools/bench_profile.py --replay-cpu 3   # thread CPU per sample of 3 replays, no timers

The replay is that of ``tools/bench.py`` (the demo drive's recording through
``ProcessingCore.feed``). Stages are timed by wrapping the functions that implement them with
``time.perf_counter``, each stage's own time (a stage called inside another, such as the
covariance propagation that an update's first use of P runs, is timed as itself and not as its
caller), so the rows add up to the total. A stage whose function does not exist in the tree being measured is
left out. Figures are microseconds per IMU sample (total over the replay / IMU samples).

``--replay-cpu N``: N replays, each through a fresh core and without the stage timers; the thread
CPU per IMU sample of each and their minimum (on a machine whose speed drifts, alternate the trees
compared and take the minimum of each round).

``--classes``: the IMU samples sorted by the heavy work each carried (a GNSS update, a wheel-line
spectrum, k evidence or search block, the 1 Hz status frames; "plain" none of it), their thread CPU
per class and which classes make the slowest 1 % (the p99).

``--slowest P``: what the slowest samples (those that make the p99) do. A first replay times every
IMU sample's ``feed`` (thread CPU); a second one, a fresh core on the same records (the replay is
deterministic), runs the profiler only around the samples that were above the P-th percentile.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import io
import json
import pstats
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

import bench  # noqa: E402
from odonetd.config import config_from_mapping  # noqa: E402
from odonetd.core import ProcessingCore, load_model  # noqa: E402
from odonetd.io.demo import ensure_demo_drive  # noqa: E402
from odonetd.recorder import read_recording  # noqa: E402

# (stage, module, attribute path): the function whose calls are the stage (its own time: the
# stages it calls, wherever they are called from, are timed as theirs)
STAGES = (
    ("decode (IMU link)", "firmware_protocol.imu_link", "FrameDecoder.feed"),
    ("decode (UBX + fix)", "odonetd.core", "ProcessingCore._feed_ubx_frame"),
    ("time map", "odonetd.timesync", "TimeSync.on_imu"),
    ("navigator", "odonetd.nav.navigator", "Navigator.add_imu"),
    ("strapdown", "odonetd.nav.navigator", "mechanise"),
    ("covariance propagation", "odonetd.nav.ekf", "Ekf._propagate"),
    ("covariance conditioning", "odonetd.nav.ekf", "Ekf.condition"),
    ("updates (GNSS)", "odonetd.nav.navigator", "Navigator._gnss"),
    ("updates (speed)", "odonetd.nav.navigator", "Navigator._speed"),
    ("updates (NHC/ZUPT per sample)", "odonetd.nav.navigator", "Navigator._sample_updates"),
    ("navigator solution", "odonetd.nav.navigator", "Navigator.solution.fget"),
    ("navigator speed solution", "odonetd.nav.navigator", "Navigator.speed_solution.fget"),
    ("cleaning", "odonetd.core", "compensate"),
    ("cleaning", "odonetd.core", "compensate_sample"),  # the per-sample form, where the tree has it
    ("pseudo-odometer (window+network+post-filter)", "odonetd.speed.pseudo_odometer", "PseudoOdometer.push"),
    ("network (onnxruntime)", "odonetd.speed.model", "OdoNetModel.predict"),
    ("wheel line", "odonetd.speed.wheel_line", "WheelLine.push"),
    ("CAN encoding", "odonetd.core", "ProcessingCore._emit_speed"),
    ("status frames", "odonetd.core", "ProcessingCore._status_frames"),
)


def _resolve(modname: str, path: str):
    mod = importlib.import_module(modname)
    parts = path.split(".")
    owner = mod
    for p in parts[:-1]:
        owner = getattr(owner, p, None)
        if owner is None:
            return None, None, None
    return mod, owner, parts[-1]


CLOCK = time.perf_counter


def _wrap(acc: dict, name: str, inner: list):
    """``fn`` timed into ``acc[name]``, less the time of the timed stages it called (``inner``
    holds, per timed call in progress, the time of the stages called inside it)."""
    def deco(fn):
        def timed(*a, **kw):
            inner.append(0.0)
            t0 = CLOCK()
            try:
                return fn(*a, **kw)
            finally:
                spent = CLOCK() - t0
                acc[name] = acc.get(name, 0.0) + spent - inner.pop()
                if inner:
                    inner[-1] += spent
        return timed
    return deco


def install(acc: dict) -> None:
    inner: list[float] = []
    for name, modname, path in STAGES:
        parts = path.split(".")
        if parts[-1] == "fget":  # a property
            mod, owner, attr = _resolve(modname, ".".join(parts[:-1]))
            prop = getattr(owner, attr, None) if owner is not None else None
            if not isinstance(prop, property):
                continue
            setattr(owner, attr, property(_wrap(acc, name, inner)(prop.fget)))
        else:
            mod, owner, attr = _resolve(modname, path)
            fn = getattr(owner, attr, None) if owner is not None else None
            if fn is None:
                continue
            setattr(owner, attr, _wrap(acc, name, inner)(fn))


def new_core(onnx: Path, card: Path) -> ProcessingCore:
    """A fresh processing core configured as ``tools/bench.py`` configures it."""
    cfg = config_from_mapping(bench.cfg_mapping(onnx, card))
    return ProcessingCore(cfg, load_model(cfg))


def is_imu_sample(r) -> bool:
    return r.source == "imu" and r.payload[3] == 0x01  # an IMU_SAMPLE frame


def replay(records, core, around=None) -> tuple[float, int]:
    """The records through ``core`` (``feed`` + ``tick``, as the bench); (seconds, IMU samples).
    ``around(i, record, feed)``, if given, makes each record's ``feed`` call (to time or profile it)."""
    n_imu = 0
    t0 = CLOCK()
    for i, r in enumerate(records):
        if r.source == "note":
            continue
        if around is None:
            core.feed(r.source, r.payload, r.t_rx)
        else:
            around(i, r, core.feed)
        core.tick(r.t_rx)
        n_imu += is_imu_sample(r)
    return CLOCK() - t0, n_imu


# (tag, module, attribute path, when): a sample whose feed called it (with arguments for which
# ``when(kwargs)`` holds) carried that work
HEAVY = (
    ("gnss", "odonetd.nav.navigator", "Navigator._gnss", None),
    ("status", "odonetd.core", "ProcessingCore._status_frames", None),
    ("spectrum", "odonetd.speed.wheel_line", "whitened_log_power", None),
    ("k evidence", "odonetd.speed.wheel_line", "WheelLine._learn_k", None),
    ("search block", "odonetd.speed.wheel_line", "line_score", lambda kw: not kw.get("per_row")),  # not the k evidence's
)


def sample_costs(records, onnx: Path, card: Path, classes: bool = False) -> list[tuple[int, str, float]]:
    """(record index, class, thread CPU us) of every IMU sample's ``feed`` in a fresh core's replay.
    With ``classes`` the class names the heavy work of :data:`HEAVY` the call did, joined by "+"
    ("plain": none of it); else it is empty."""
    tags: set[str] = set()

    def tagged(tag: str, when, fn):
        def call(*a, **kw):
            if when is None or when(kw):
                tags.add(tag)
            return fn(*a, **kw)
        return call

    for tag, modname, path, when in HEAVY if classes else ():
        mod, owner, attr = _resolve(modname, path)
        if owner is not None and getattr(owner, attr, None) is not None:
            setattr(owner, attr, tagged(tag, when, getattr(owner, attr)))
    out: list[tuple[int, str, float]] = []

    def timed(i, r, feed) -> None:
        tags.clear()
        a = time.thread_time()
        feed(r.source, r.payload, r.t_rx)
        if is_imu_sample(r):
            out.append((i, "+".join(sorted(tags)) or ("plain" if classes else ""), (time.thread_time() - a) * 1e6))

    replay(records, new_core(onnx, card), timed)
    return out


def slowest_records(records, onnx: Path, card: Path, percentile: float) -> set[int]:
    """Indices of the IMU sample records whose ``feed`` took more thread CPU than the
    ``percentile``-th percentile of all of them (printed with the p50 and p99)."""
    costs = sample_costs(records, onnx, card)
    v = np.array([c for _, _, c in costs])
    thr = float(np.percentile(v, percentile))
    only = {i for i, _, c in costs if c >= thr}
    print(f"{v.size} IMU samples, thread CPU p50 {np.percentile(v, 50):.0f} p99 {np.percentile(v, 99):.0f} us; "
          f"profiling the {len(only)} at or above the p{percentile:g} ({thr:.0f} us)")
    return only


def print_classes(costs: list[tuple[int, str, float]]) -> None:
    cost = np.array([c for _, _, c in costs])
    names = np.array([n for _, n, _ in costs])
    p99 = float(np.percentile(cost, 99))
    print(f"{cost.size} IMU samples, thread CPU p50 {np.percentile(cost, 50):.0f} p99 {p99:.0f} max {cost.max():.0f} "
          f"mean {cost.mean():.0f} us")
    print(f"  {'class':32s} {'samples':>7s} {'p50':>6s} {'p99':>6s} {'max':>6s} {'above the p99':>13s}")
    for name in sorted(set(names), key=lambda n: -np.count_nonzero(names == n)):
        c = cost[names == name]
        print(f"  {name:32s} {c.size:7d} {np.percentile(c, 50):6.0f} {np.percentile(c, 99):6.0f} {c.max():6.0f} "
              f"{np.count_nonzero(c > p99):13d}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cprofile", type=int, default=0, metavar="N", help="the cProfile top N (by --sort) instead of the stage table")
    ap.add_argument("--slowest", type=float, default=0.0, metavar="P",
                    help="with --cprofile: profile only the samples above the P-th percentile (e.g. 97)")
    ap.add_argument("--sort", default="tottime", choices=("tottime", "cumtime"), help="cProfile order")
    ap.add_argument("--classes", action="store_true",
                    help="thread CPU per kind of IMU sample (and which kinds make the p99) instead of the stage table")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cpu", action="store_true", help="this thread's CPU time instead of wall time (a loaded machine)")
    ap.add_argument("--replay-cpu", type=int, default=0, metavar="N",
                    help="N replays without the stage timers (a fresh core each): their thread CPU per IMU sample")
    args = ap.parse_args(argv)
    global CLOCK
    if args.cpu:
        CLOCK = time.thread_time
    import logging

    logging.basicConfig(level=logging.ERROR)
    onnx, card = REPO / "models" / "odonet.onnx", REPO / "models" / "odonet.json"
    _, rec = ensure_demo_drive()
    records = list(read_recording(rec))
    if args.classes:
        print_classes(sample_costs(records, onnx, card, classes=True))
        return 0
    if args.replay_cpu:
        CLOCK = time.thread_time
        per = [1e6 * t / n for t, n in (replay(records, new_core(onnx, card)) for _ in range(args.replay_cpu))]
        print(json.dumps({"replay_cpu_us_per_sample": [round(x, 1) for x in per], "min": round(min(per), 1)}) if args.json
              else f"replay CPU per IMU sample, {len(per)} replays: {', '.join(f'{x:.1f}' for x in per)} us (min {min(per):.1f})")
        return 0
    if args.cprofile:
        only = slowest_records(records, onnx, card, args.slowest) if args.slowest else None
        pr = cProfile.Profile()

        def profiled(i, r, feed) -> None:  # the slowest samples' feed calls only
            if i in only:
                pr.enable()
            feed(r.source, r.payload, r.t_rx)
            if i in only:
                pr.disable()

        if only is None:  # the whole replay
            pr.enable()
            replay(records, new_core(onnx, card))
            pr.disable()
        else:
            replay(records, new_core(onnx, card), profiled)
        s = io.StringIO()
        pstats.Stats(pr, stream=s).sort_stats(args.sort).print_stats(args.cprofile)
        text = s.getvalue()
        print(text[text.find("   ncalls"):] if "ncalls" in text else text)
        return 0
    acc: dict[str, float] = {}
    install(acc)
    wall, n = replay(records, new_core(onnx, card))
    names = dict.fromkeys(name for name, *_ in STAGES)  # in order, a stage timed by two functions once
    rows = [(name, acc[name] / n * 1e6) for name in names if name in acc]
    rows.append(("other (core glue, outputs, replay loop)", (wall - sum(acc.values())) / n * 1e6))
    out = {"samples": n, "total_us_per_sample": round(wall / n * 1e6, 1),
           "stages_us_per_sample": {k: round(v, 1) for k, v in rows}}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{n} IMU samples, {wall / n * 1e6:.1f} us per sample in all (stage timers included)")
        for k, v in rows:
            print(f"  {k:48s} {v:8.1f} us  {100 * v / (wall / n * 1e6):5.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
