#!/usr/bin/env python3
"""What one IMU sample costs when the process sleeps between inputs, as the daemon does at real time.

Replays the demo drive's recording through ``ProcessingCore.feed`` (as ``tools/bench.py`` does) and
measures the thread CPU time of each IMU frame's ``feed`` call, first back to back, then with the
process sleeping between inputs: after every record (20 ms, the 50 Hz IMU's period), and after
every k-th record (k records arriving together, as a reader woken every k x 20 ms would take them).
It prints one line per schedule: the median and mean CPU microseconds per IMU frame. Compared with
the back-to-back figure, the difference is what a wake-up costs on this machine (caches, branch
predictors and, in a virtual machine, the host's scheduling), which the hot replay loop of
``tools/bench.py`` does not see. The daemon's CPU at real time (``bench.py``'s
``realtime_cpu_pct``) is set by it.

    python tools/bench_wakeup.py [--records 2500] [--batches 1 2 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench import cfg_mapping  # noqa: E402

from odonetd.config import config_from_mapping  # noqa: E402
from odonetd.core import ProcessingCore, load_model  # noqa: E402
from odonetd.io.demo import ensure_demo_drive  # noqa: E402
from odonetd.recorder import read_recording  # noqa: E402

PERIOD_S = 0.02  # the IMU's sample period at 50 Hz
WARM_RECORDS = 500  # left out of the figures: alignment and the network's first window


def feed_cpu_us(records: list, onnx: Path, card: Path, batch: int) -> np.ndarray:
    """Thread CPU microseconds of each IMU frame's feed; ``batch`` 0: no sleep, else a sleep of
    ``batch`` periods after every ``batch``-th record."""
    cfg = config_from_mapping(cfg_mapping(onnx, card))
    core = ProcessingCore(cfg, load_model(cfg))
    cpu: list[float] = []
    for i, r in enumerate(records):
        a = time.thread_time()
        core.feed(r.source, r.payload, r.t_rx)
        b = time.thread_time()
        core.tick(r.t_rx)
        if r.source == "imu" and i >= WARM_RECORDS:
            cpu.append((b - a) * 1e6)
        if batch and i % batch == batch - 1:
            time.sleep(batch * PERIOD_S)
    return np.array(cpu)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--records", type=int, default=2500, help="records of the demo recording replayed per schedule")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 2, 5], help="records per wake-up to measure")
    ap.add_argument("--model", type=Path, default=Path("models/odonet.onnx"))
    args = ap.parse_args(argv)
    _, rec = ensure_demo_drive()
    records = [r for r in read_recording(rec) if r.source != "note"][: args.records]
    card = args.model.with_suffix(".json")
    for batch in (0, *args.batches, 0):
        c = feed_cpu_us(records, args.model, card, batch)
        what = "back to back" if batch == 0 else f"{batch} record(s) per wake-up, asleep {batch * PERIOD_S * 1e3:.0f} ms"
        print(f"{what:40s} IMU feed CPU p50 {np.percentile(c, 50):7.1f} us, mean {c.mean():7.1f} us ({c.size} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
