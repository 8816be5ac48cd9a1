#!/usr/bin/env python3
"""The outage figures with the network run on other samples: how much of a change is the sampling.

    .venv/bin/python tools/network_phase_study.py --phases 0 1 2 3 4 [--installation calibrated] DRIVE_DIR...

The network runs on every ``speed.network_stride``-th sample; which ones depends only on where its
window filled. Each phase ``p`` runs ``tools/evaluate.py outages`` (learned speed only) with the
network's runs shifted by ``p`` samples (the first full window skipped ``p`` times), nothing else
changed, and prints the RMS of the per-outage maximum errors and each outage's: the spread over the
phases is what the figure moves by when nothing of the method changes, the scale against which a
change of the code is read (docs/performance.md, "Eleventh session").
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import evaluate  # noqa: E402
from odonetd.speed import pseudo_odometer  # noqa: E402


@contextlib.contextmanager
def network_phase(phase: int):
    """``PseudoOdometer`` runs the network ``phase`` samples later after every (re)start of its window."""
    cls = pseudo_odometer.PseudoOdometer
    init, reset = cls.__init__, cls.reset

    def shifted_init(self, *a, **kw):
        init(self, *a, **kw)
        self._skipped = self.stride - 1 - phase

    def shifted_reset(self):
        reset(self)
        self._skipped = self.stride - 1 - phase

    cls.__init__, cls.reset = shifted_init, shifted_reset
    try:
        yield
    finally:
        cls.__init__, cls.reset = init, reset


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("drives", nargs="+", metavar="DRIVE_DIR")
    ap.add_argument("--phases", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--installation", default="new", choices=("new", "calibrated", "offline"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = {}
    for p in args.phases:
        if p < 0:
            ap.error(f"--phases: {p} is negative")
        buf = io.StringIO()
        with network_phase(p), contextlib.redirect_stdout(buf):
            rc = evaluate.main(["outages", *args.drives, "--json", "--installation", args.installation, "--modes", "pseudo_odo"])
        if rc != 0:
            return rc
        outages = json.loads(buf.getvalue())["modes"]["pseudo_odo"]["outages"]
        errs = [o["max_h_err_m"] for o in outages]
        out[p] = {"rms_m": math.sqrt(sum(e * e for e in errs) / len(errs)), "max_h_err_m": errs}
        if not args.json:
            print(f"phase {p}: RMS {out[p]['rms_m']:.2f} m   " + " ".join(f"{e:.1f}" for e in errs), flush=True)
    if args.json:
        print(json.dumps({"installation": args.installation, "phases": out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
