#!/usr/bin/env python3
"""Per-sample cost of the pseudo-odometer as the daemon runs it (window push + onnxruntime + filter).

    .venv/bin/python tools/odonet_bench.py [--model models/odonet.onnx] [--samples 5000] [--json]

Prints median and p99 microseconds per 50 Hz sample for each post-filter with the network on every
sample, for the shipped configuration (the network on every ``speed.network_stride``-th), and the
bare onnxruntime call on one window, on this machine with one thread.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from odonetlab.training.postfilters import make_study_postfilter
from odonetd.speed.config import ModelConfig, SpeedConfig
from odonetd.speed.model import OdoNetModel
from odonetd.speed.pseudo_odometer import PseudoOdometer

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=REPO / "models" / "odonet.onnx")
    ap.add_argument("--card", type=Path, default=None)
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    card = args.card or args.model.with_suffix(".json")
    model = OdoNetModel.load(args.model, card, ModelConfig())
    rng = np.random.default_rng(0)
    w = rng.normal(0, 0.05, (args.samples, 3))
    f = rng.normal(0, 0.5, (args.samples, 3)) + [0, 0, -9.8]
    out: dict = {"samples": args.samples}
    x = np.ascontiguousarray(np.concatenate([w[:50], f[:50]], axis=1)[None], dtype=np.float32)
    ts = np.empty(args.samples)
    for i in range(args.samples):
        t0 = time.perf_counter()
        model.predict(x)
        ts[i] = time.perf_counter() - t0
    out["predict_us"] = {"p50": float(np.median(ts) * 1e6), "p99": float(np.percentile(ts, 99) * 1e6)}
    every_sample = dataclasses.replace(SpeedConfig(), network_stride=1)
    for kind in ("none", "fir64", "kalman", "kalman_imu", "shipped"):
        if kind == "shipped":  # kalman_imu with the network on every network_stride-th sample
            po = PseudoOdometer(model, SpeedConfig())
        else:  # the network on every sample
            po = PseudoOdometer(model, every_sample, postfilter=make_study_postfilter(kind))
        for i in range(60):
            po.push(i * 0.02, w[i], f[i])
        ts = np.empty(args.samples)
        for i in range(args.samples):
            t = (60 + i) * 0.02
            t0 = time.perf_counter()
            po.push(t, w[i], f[i])
            ts[i] = time.perf_counter() - t0
        out[f"push_us_{kind}"] = {"p50": float(np.median(ts) * 1e6), "p99": float(np.percentile(ts, 99) * 1e6)}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            if isinstance(v, dict):
                print(f"{k:<22} median {v['p50']:7.1f} us   p99 {v['p99']:7.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
