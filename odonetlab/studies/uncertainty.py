"""Can the network's own speed say how wrong it is on drives it never saw? A sigma law fitted on the
validation drives, scored on the test drives.

    python tools/odonet_uncertainty.py [--model models/odonet.onnx] [--drives DIR] [--json]

The daemon's own path (:func:`odonetlab.evaluation.experiments.speed_experiment`, a new box)
gives the filtered network speed ``v`` (the pseudo-odometer's measurement). It is paired with the
reference at the time it refers to, on every drive of the ``validation`` and ``test`` roles of
odonetlab/splits.yaml (a part of a drive: within its span), from the drive's ``mounting_coarse``
milestone on (before it the network reads body axes, and the navigator does not use its speed).
Two laws are fitted on validation only:

- ``constant``: ``sigma = RMS`` of the error;
- ``linear``: ``sigma = a + b v``. It is the least-squares line of ``|e|`` on ``v`` scaled by
  ``sqrt(pi / 2)`` (for a Gaussian error, ``E|e| = sigma sqrt(2 / pi)``), with ``a >= 0.05``
  m/s and ``b >= 0``.

The law with the lower Gaussian negative log-likelihood on validation is chosen. Both are scored
on test: the share of ``|e|`` within one and two sigma (68 / 95 % for a calibrated Gaussian sigma;
the issue asks 60-75 % within one), the NLL, and the share by speed bin. The model must not have
trained on a scored drive: the card's drives and spans are checked first.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

Array = np.ndarray
A_MIN_MPS = 0.05
BINS_MPS = (0.0, 5.0, 10.0, 15.0, 25.0)


class UncertaintyError(ValueError):
    """The study cannot run as asked; the message names the file or drive."""


@dataclass(frozen=True)
class SigmaLaw:
    """``sigma = a + b v`` (m/s; b = 0 for the constant law)."""

    name: str
    a_mps: float
    b: float

    def sigma(self, v: Array) -> Array:
        return self.a_mps + self.b * np.maximum(np.asarray(v, dtype=float), 0.0)


def fit_constant(v: Array, e: Array) -> SigmaLaw:
    return SigmaLaw("constant", float(np.sqrt(np.mean(e * e))), 0.0)


def fit_linear(v: Array, e: Array) -> SigmaLaw:
    """The least-squares line of |e| on v, times sqrt(pi/2); a floored at A_MIN_MPS, b at 0."""
    b, a = np.polyfit(np.maximum(v, 0.0), np.abs(e), 1)
    k = math.sqrt(math.pi / 2.0)
    return SigmaLaw("linear", max(float(a) * k, A_MIN_MPS), max(float(b) * k, 0.0))


def coverage(law: SigmaLaw, v: Array, e: Array) -> dict[str, Any]:
    s = law.sigma(v)
    r = np.abs(e) / s
    nll = float(np.mean(0.5 * (e / s) ** 2 + np.log(s) + 0.5 * math.log(2.0 * math.pi)))
    bins = []
    for lo, hi in zip(BINS_MPS, BINS_MPS[1:]):
        m = (v >= lo) & (v < hi)
        bins.append({"lo": lo, "hi": hi, "n": int(m.sum()), "within_1": float(np.mean(r[m] <= 1.0)) if m.any() else None,
                     "median_sigma_mps": float(np.median(s[m])) if m.any() else None})  # fmt: skip
    return {"samples": int(v.size), "within_1": float(np.mean(r <= 1.0)), "within_2": float(np.mean(r <= 2.0)),
            "nll": nll, "rmse_mps": float(np.sqrt(np.mean(e * e))), "median_sigma_mps": float(np.median(s)), "bins": bins}  # fmt: skip


def check_unseen(card: Mapping[str, Any], spans: Mapping[str, tuple[float, float] | None], card_path: Path) -> None:
    """Refuse a model whose card says it trained on a scored drive (or on a scored part of one)."""
    from odonetlab.training.pipeline import span_from_card

    for d in card.get("training", {}).get("drives", []):
        if d["name"] not in spans:
            continue
        trained, scored = span_from_card(d.get("span_s")), spans[d["name"]]
        if trained is None or scored is None or (trained[0] < scored[1] and scored[0] < trained[1]):
            raise UncertaintyError(f"{card_path}: the model trained on {d['name']} (span {d.get('span_s')}), a scored drive")


def pairs(res, spans: Mapping[str, tuple[float, float] | None]) -> tuple[Array, Array, list[str]]:
    """(v, e) over the drives of a speed_experiment result, from each drive's mounting_coarse on."""
    vs, es, notes = [], [], []
    for s, d in zip(res.series, res.doc["drives"]):
        coarse = (d.get("milestones_s") or {}).get("mounting_coarse")
        if coarse is None:
            notes.append(f"{s.name}: the mounting was never found: left out")
            continue
        keep = (s.t_net_s - s.t_start_s >= coarse) & np.isfinite(s.filtered) & np.isfinite(s.truth_filtered)
        vs.append(s.filtered[keep])
        es.append(s.filtered[keep] - s.truth_filtered[keep])
    if not vs:
        raise UncertaintyError("no drive with a mounting found: nothing to fit or score")
    return np.concatenate(vs), np.concatenate(es), notes


def run_study(model: Path, drives_dir: Path, log=lambda m: None) -> dict[str, Any]:
    from odonetd.data.drive import find_drives, load_drive
    from odonetlab.evaluation.experiments import speed_experiment
    from odonetlab.splits import load_splits, select_split

    card_path = model.with_suffix(".json")
    card = json.loads(card_path.read_text())
    drives = [load_drive(p) for p in find_drives(drives_dir)]
    out: dict[str, Any] = {"format": "odonet-uncertainty/1", "model": str(model), "onnx_sha256": card.get("onnx_sha256"),
                           "splits_sha256": load_splits().sha256, "sets": {}}  # fmt: skip
    data = {}
    for role in ("validation", "test"):
        chosen, spans, notes = select_split(drives, role, "speed")
        check_unseen(card, {d.name: spans.get(d.name) for d in chosen}, card_path)
        log(f"{role}: {len(chosen)} drives")
        res = speed_experiment(chosen, model_path=model, progress=log, score_within=spans)
        v, e, more = pairs(res, spans)
        data[role] = (v, e)
        out["sets"][role] = {"drives": [d.name for d in chosen], "notes": notes + more}
    v, e = data["validation"]
    laws = [fit_constant(v, e), fit_linear(v, e)]
    scored = {law.name: {role: coverage(law, *data[role]) for role in data} for law in laws}
    chosen_law = min(laws, key=lambda law: scored[law.name]["validation"]["nll"])
    out["laws"] = [asdict(law) for law in laws]
    out["chosen"] = chosen_law.name
    out["scores"] = scored
    return out


def markdown(report: Mapping[str, Any]) -> str:
    lines = ["| law (fitted on validation) | set | samples | RMSE m/s | median sigma m/s | within 1 sigma | within 2 | NLL |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for law in report["laws"]:
        name = f"{law['name']}: {law['a_mps']:.2f} + {law['b']:.3f} v" + (" (chosen)" if law["name"] == report["chosen"] else "")
        for role, c in report["scores"][law["name"]].items():
            lines.append(f"| {name} | {role} | {c['samples']} | {c['rmse_mps']:.2f} | {c['median_sigma_mps']:.2f} "
                         f"| {100 * c['within_1']:.1f} % | {100 * c['within_2']:.1f} % | {c['nll']:.2f} |")  # fmt: skip
    best = report["scores"][report["chosen"]]["test"]
    lines += ["", "Test, the chosen law, within 1 sigma by network speed: " + "; ".join(
        f"{b['lo']:g}-{b['hi']:g} m/s {100 * b['within_1']:.0f} % ({b['n']})" for b in best["bins"] if b["n"])]  # fmt: skip
    for role, s in report["sets"].items():
        lines += [f"- {role}: {len(s['drives'])} drives" + ("; " + "; ".join(s["notes"]) if s["notes"] else "")]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    from odonetlab.training import pipeline

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=pipeline.REPO / "models" / "odonet.onnx", help="ONNX file, its card beside it")
    ap.add_argument("--drives", type=Path, default=pipeline.DEFAULT_DRIVES, help="folder of drive folders")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    try:
        report = run_study(args.model, args.drives, log)
    except (UncertaintyError, FileNotFoundError) as exc:
        print(f"odonet_uncertainty: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else markdown(report), end="" if not args.json else "\n")
    return 0
