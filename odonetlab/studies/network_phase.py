"""The outage figures with the network run on other samples: how far a figure moves when nothing of
the method changes.

    .venv/bin/python tools/network_phase_study.py --phases 0 1 2 3 4 [--installation calibrated] DRIVE_DIR...

The network runs on every ``speed.network_stride``-th sample; which ones depends only on where its
window filled. Each phase ``p`` runs the 60 s outages of :func:`odonetlab.evaluation.experiments.outage_experiment`
(the learned speed only, as ``tools/evaluate.py outages --modes pseudo_odo``) with the network's
runs ``p`` samples later after every (re)start of its window, nothing else changed, and prints the
RMS of the per-outage maximum errors and each outage's. The spread over the phases is the scale
against which a change of the code is read (docs/performance.md, "Eleventh session").
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from pathlib import Path

from odonetd.data.drive import load_drive
from odonetd.speed import pseudo_odometer
from odonetlab.evaluation.experiments import INSTALLATIONS, outage_experiment

REPO = Path(__file__).resolve().parents[2]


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


def phase_outages(drive_dirs: list[Path], phase: int, installation: str = "new") -> list[float]:
    """The per-outage maximum horizontal errors (m) of the learned speed at ``phase``."""
    drives = [load_drive(p) for p in drive_dirs]
    with network_phase(phase):
        res = outage_experiment(drives, 60.0, 180.0, [60.0, 120.0, 180.0], model_path=REPO / "models" / "odonet.onnx",
                                modes=["pseudo_odo"], installation=installation)  # fmt: skip
    return [o["max_h_err_m"] for o in res.doc["modes"]["pseudo_odo"]["outages"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("drives", nargs="+", type=Path, metavar="DRIVE_DIR")
    ap.add_argument("--phases", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--installation", default="new", choices=INSTALLATIONS)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if any(p < 0 for p in args.phases):
        ap.error(f"--phases: {args.phases} holds a negative phase")
    out = {}
    for p in args.phases:
        errs = phase_outages(args.drives, p, args.installation)
        out[p] = {"rms_m": math.sqrt(sum(e * e for e in errs) / len(errs)), "max_h_err_m": errs}
        if not args.json:
            print(f"phase {p}: RMS {out[p]['rms_m']:.2f} m   " + " ".join(f"{e:.1f}" for e in errs), flush=True)
    if args.json:
        print(json.dumps({"installation": args.installation, "phases": out}))
    return 0
