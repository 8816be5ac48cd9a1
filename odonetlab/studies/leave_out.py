"""Leave-one-vehicle-out (LOVO) and leave-one-drive-out (LODO) OdoNet, trained and scored end to end.

    python tools/odonet_leave_out.py --protocol lovo --out /tmp/lo            # 3 vehicles x seeds 0 1 2
    python tools/odonet_leave_out.py --protocol lodo --out /tmp/lo --only kitti/0926 --seeds 0
    python tools/odonet_leave_out.py --protocol lodo --out /tmp/lo --only wid --epochs 1   # a smoke run

A fold leaves drives out; its model is trained by the committed recipe
(:data:`odonetlab.training.pipeline.DEFAULT_TRAIN`, only the seed, and ``--epochs`` for a smoke
run, changed) on every other drive that the offline cleaning accepts, and scored on the left-out
drives by the evaluator of ``tools/evaluate.py speed`` (and ``outages``) with
``--model-per-drive``: :func:`odonetlab.evaluation.runner.per_drive_models` and
:func:`odonetlab.evaluation.experiments.speed_experiment` / ``outage_experiment``, each run a new
box with the default configuration.

Folds (the vehicle of a drive from ``odonetlab/splits.yaml``):

- ``lovo``: one fold per vehicle, ``VEHICLE/all``: every drive of the vehicle scored, the model
  trained on the drives of the other vehicles only.
- ``lodo``: within each vehicle, KITTI by recording day (``kitti_MMDD_NNNN``: ``kitti/MMDD``), WID
  one fold per drive (``wid/wid_trialNN``); the model is trained on every other drive of every
  vehicle. gnssimu has one drive: it cannot be left out by drive (its time split in splits.yaml is
  the train/validation/test protocol, not a left-out drive), so it has no LODO fold.

Outputs under ``--out`` (never ``models/``)::

    PROTOCOL/seedS/FOLD_DIR/odonet.onnx, .json (card: training drives), .pt, _loss.png   the fold's model
    PROTOCOL/seedS/FOLD_DIR/score.json, speed.txt, series.npz                      its scores
    PROTOCOL/seedS/per_drive/PROTOCOL-DRIVE -> ../FOLD_DIR                          --model-per-drive layout
    PROTOCOL/leave_out_PROTOCOL.json, .md, .png                                    all figures, table, plot

so ``tools/evaluate.py speed DRIVE --model-per-drive OUT/lodo/seed0/per_drive --model-prefix lodo-``
re-scores a drive with the model that never saw it. A rerun skips a model that exists (its card must
name the same seed, epochs and training drives) and a score made with that model.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from odonetlab.evaluation.tables import jsonable
from odonetlab.splits import Splits, load_splits
from odonetlab.training import pipeline

PROTOCOLS = ("lovo", "lodo")
# issue 19 "Must show": LODO filtered / raw RMSE, LOVO raw before adaptation (m/s)
TARGETS_MPS = {"lodo": {"filtered": 0.30, "raw": 0.45}, "lovo": {"raw": 1.0}}
# KITTI's gnss.csv is the OXTS unit's blended GNSS/INS solution (../shared/data/README.md: "a
# GNSS-aided figure on them says little"): outages are run on the other vehicles only by default.
OUTAGE_VEHICLES = ("wid", "gnssimu")
SCORE_FORMAT = "odonet-leave-out-score/1"
ProgressFn = Callable[[str], None]


class LeaveOutError(ValueError):
    """The study cannot run as asked; the message names the file, option or drive."""


@dataclass(frozen=True)
class Fold:
    """Drives left out together; the fold's model never sees any of them."""

    protocol: str
    vehicle: str
    name: str  # "all" (lovo), a recording day (kitti lodo) or a drive name (wid lodo)
    scored: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"{self.vehicle}/{self.name}"

    @property
    def slug(self) -> str:
        return self.vehicle if self.name == "all" else f"{self.vehicle}-{self.name}"


@dataclass(frozen=True)
class OutageSpec:
    """The schedule of tools/evaluate.py outages' defaults (60 s every 180 s, three offsets)."""

    outage_s: float = 60.0
    period_s: float = 180.0
    offsets_s: tuple[float, ...] = (60.0, 120.0, 180.0)
    modes: tuple[str, ...] = ("nhc", "pseudo_odo")
    vehicles: tuple[str, ...] = OUTAGE_VEHICLES


@dataclass(frozen=True)
class StudyConfig:
    protocol: str
    out: Path
    drives_dir: Path = pipeline.DEFAULT_DRIVES
    seeds: tuple[int, ...] = (0, 1, 2)
    epochs: int = pipeline.DEFAULT_TRAIN.epochs
    threads: int = 1
    only: tuple[str, ...] = ()
    outages: OutageSpec | None = OutageSpec()

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise LeaveOutError(f"--protocol {self.protocol!r}: one of {', '.join(PROTOCOLS)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise LeaveOutError(f"--seeds {list(self.seeds)}: need at least one seed, none twice")
        if self.epochs < 1 or self.threads < 1:
            raise LeaveOutError(f"--epochs {self.epochs} / --threads {self.threads}: must be >= 1")


# ------------------------------------------------------------------------------------ folds


def vehicles_of(splits: Splits, names: Iterable[str]) -> dict[str, str]:
    """Drive name -> vehicle (a drive that splits.yaml does not list is refused: its vehicle is unknown)."""
    return {n: splits.vehicle_of(n) for n in names}


def recording_day(name: str) -> str:
    """``kitti_MMDD_NNNN`` -> ``MMDD`` (KITTI's drives of one day share the car's state and roads)."""
    parts = name.split("_")
    if len(parts) != 3 or parts[0] != "kitti" or not (parts[1].isdigit() and len(parts[1]) == 4):
        raise LeaveOutError(f"drive {name!r}: not a KITTI name kitti_MMDD_NNNN")
    return parts[1]


def lovo_folds(vehicle_of: Mapping[str, str]) -> list[Fold]:
    """One fold per vehicle: all its drives."""
    out: dict[str, list[str]] = {}
    for name, v in sorted(vehicle_of.items()):
        out.setdefault(v, []).append(name)
    return [Fold("lovo", v, "all", tuple(ns)) for v, ns in out.items()]


def lodo_folds(vehicle_of: Mapping[str, str]) -> tuple[list[Fold], list[dict[str, str]]]:
    """(folds, vehicles without a fold and why): KITTI by recording day, every other vehicle one
    fold per drive; a vehicle of one drive has none."""
    by_vehicle: dict[str, list[str]] = {}
    for name, v in sorted(vehicle_of.items()):
        by_vehicle.setdefault(v, []).append(name)
    folds: list[Fold] = []
    skipped: list[dict[str, str]] = []
    for v, names in by_vehicle.items():
        if len(names) < 2:
            skipped.append({"vehicle": v, "drives": ", ".join(names), "reason": "one drive: it cannot be left out by drive "
                            "(its time split in splits.yaml is the train/validation/test protocol, not a left-out drive)"})  # fmt: skip
        elif v == "kitti":
            days: dict[str, list[str]] = {}
            for n in names:
                days.setdefault(recording_day(n), []).append(n)
            folds.extend(Fold("lodo", v, d, tuple(ns)) for d, ns in sorted(days.items()))
        else:
            folds.extend(Fold("lodo", v, n, (n,)) for n in names)
    return folds, skipped


def select_folds(folds: Sequence[Fold], only: Sequence[str]) -> list[Fold]:
    """The folds named by ``--only VEHICLE`` or ``VEHICLE/FOLD`` (all without ``--only``)."""
    if not only:
        return list(folds)
    chosen = [f for f in folds if f.key in only or f.vehicle in only]
    unknown = [o for o in only if not any(f.key == o or f.vehicle == o for f in folds)]
    if unknown:
        raise LeaveOutError(f"--only {' '.join(unknown)}: no such fold; folds are {', '.join(f.key for f in folds)}")
    return chosen


def training_drives(fold: Fold, vehicle_of: Mapping[str, str], trainable: Iterable[str]) -> tuple[str, ...]:
    """The drives a fold's model trains on: every trainable drive not scored by the fold (lovo: and
    not of its vehicle)."""
    left = set(fold.scored)
    return tuple(
        n for n in sorted(trainable) if n not in left and not (fold.protocol == "lovo" and vehicle_of[n] == fold.vehicle)
    )


# ---------------------------------------------------------------------------------- training


def train_config(seed: int, epochs: int, threads: int):
    """The committed recipe with the seed (and, for a smoke run, the epochs) passed through."""
    return dataclasses.replace(pipeline.DEFAULT_TRAIN, seed=seed, epochs=epochs, threads=threads)


def _card(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise LeaveOutError(f"{path}: unreadable model card: {exc}") from None


def check_existing_model(card_path: Path, seed: int, epochs: int, train_names: Sequence[str]) -> None:
    """Refuse to reuse a model whose card does not match the run (another seed, epochs or drives)."""
    tr = _card(card_path).get("training") or {}
    cfg = tr.get("config") or {}
    names = [d.get("name") for d in tr.get("drives") or []]
    for field, have, want in (("training.config.seed", cfg.get("seed"), seed), ("training.config.epochs", cfg.get("epochs"), epochs),
                              ("training.drives", sorted(names), sorted(train_names))):  # fmt: skip
        if have != want:
            raise LeaveOutError(f"{card_path}: {field} is {have!r}, this run needs {want!r}: remove the folder to retrain")


def train_fold(cds: Mapping, fold: Fold, train_names: Sequence[str], seed: int, cfg: StudyConfig, run_dir: Path,
               command: str, log: ProgressFn) -> bool:  # fmt: skip
    """Train and write the fold's model in ``run_dir``; False (nothing done) when it exists."""
    card_path = run_dir / "odonet.json"
    if (run_dir / "odonet.onnx").is_file() and card_path.is_file():
        check_existing_model(card_path, seed, cfg.epochs, train_names)
        return False
    tcfg = train_config(seed, cfg.epochs, cfg.threads)
    sub = {n: cds[n] for n in train_names}
    result = pipeline.train(pipeline.segments(sub, list(sub), length=tcfg.arch.window), None, tcfg, log=log)
    extra = {"leave_out": {"protocol": fold.protocol, "fold": fold.key, "left_out": list(fold.scored)}}
    pipeline.write_model(result, sub, run_dir, command, extra=extra)
    return True


# ----------------------------------------------------------------------------------- scoring


def link_per_drive(fold: Fold, seed_dir: Path, run_dir: Path) -> Path:
    """``seed_dir/per_drive/PROTOCOL-DRIVE -> ../FOLD_DIR`` for every scored drive (the layout of
    tools/evaluate.py --model-per-drive); returns the per_drive folder."""
    per = seed_dir / "per_drive"
    per.mkdir(parents=True, exist_ok=True)
    target = Path("..") / run_dir.name
    for name in fold.scored:
        link = per / f"{fold.protocol}-{name}"
        if link.is_symlink() and Path(os.readlink(link)) == target:
            continue
        if link.exists() or link.is_symlink():
            link.unlink()
        link.symlink_to(target, target_is_directory=True)
    return per


def fold_models(fold: Fold, per_drive_dir: Path) -> dict[str, Path]:
    """Drive -> the fold model through the --model-per-drive lookup; refuses any drive that would
    fall back to a default model (a model that may have seen it)."""
    from odonetlab.evaluation.runner import load_model_for, per_drive_models

    missing_default = per_drive_dir / "no-default-model.onnx"
    chosen = per_drive_models(list(fold.scored), per_drive_dir, missing_default, prefix=f"{fold.protocol}-")
    fallback = sorted(n for n, (_, src) in chosen.items() if src != "per-drive")
    if fallback:
        raise LeaveOutError(f"{per_drive_dir}: no {fold.protocol}-NAME/odonet.onnx for {', '.join(fallback)}")
    for path, _ in chosen.values():
        load_model_for(path)  # refused now rather than after minutes of replay
    return {n: p for n, (p, _) in chosen.items()}


def sha256_of(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def outage_summary(doc: Mapping[str, Any]) -> dict[str, Any]:
    """RMS of the per-outage maximum error per mode, the reduction against NHC, and the worst
    outage of pseudo_odo against NHC on the same outage (percent worse; negative: better)."""
    modes = doc["modes"]
    worst = None
    if "nhc" in modes and "pseudo_odo" in modes:
        ratios = [p["max_h_err_m"] / n["max_h_err_m"] - 1.0 for n, p in zip(modes["nhc"]["outages"], modes["pseudo_odo"]["outages"])
                  if n.get("max_h_err_m") and p.get("max_h_err_m") is not None]  # fmt: skip
        worst = 100.0 * max(ratios) if ratios else None
    return {
        "rms_max_h_err_m": {m: modes[m]["rms_max_h_err_m"] for m in modes},
        "outages_used": {m: modes[m]["outages_used"] for m in modes},
        "reduction_vs_nhc_pct": doc.get("reduction_vs_nhc_pct", {}).get("pseudo_odo"),
        "worst_outage_vs_nhc_pct": worst,
        "drives_without_outages": [d["drive"] for d in doc.get("drives_without_outages", [])],
    }


def speed_summary(block: Mapping[str, Any]) -> dict[str, Any]:
    z = block["zero_velocity"]
    return {"samples": block["samples"], "raw_rmse": block["raw"]["rmse"], "filtered_rmse": block["filtered"]["rmse"],
            "bus_rmse": block["bus"]["rmse"], "zv_precision": z["precision"], "zv_recall": z["recall"]}  # fmt: skip


def save_series(path: Path, series: Sequence) -> None:
    """The speed series of a run (for pooling the drives of several folds with ``speed_block``)."""
    arrays = {}
    for s in series:
        for f in dataclasses.fields(s):
            if f.name != "name":
                arrays[f"{s.name}/{f.name}"] = np.asarray(getattr(s, f.name))
    np.savez_compressed(path, **arrays)


def load_series(path: Path) -> list:
    from odonetlab.evaluation.experiments import SpeedSeries

    with np.load(path) as z:
        names = dict.fromkeys(k.split("/")[0] for k in z.files)
        return [SpeedSeries(name=n, **{f.name: (float(z[f"{n}/{f.name}"]) if f.name == "t_start_s" else z[f"{n}/{f.name}"])
                                      for f in dataclasses.fields(SpeedSeries) if f.name != "name"}) for n in names]  # fmt: skip


def score_fold(fold: Fold, drives: Mapping, models: Mapping[str, Path], outages: OutageSpec | None,
               run_dir: Path, log: ProgressFn) -> dict[str, Any]:  # fmt: skip
    """Speed (and outages, for the vehicles of ``outages``) of the fold's drives with their models."""
    from odonetlab.evaluation.experiments import outage_experiment, speed_experiment
    from odonetlab.evaluation.tables import speed_table

    scored = [drives[n] for n in fold.scored]
    t0 = time.perf_counter()
    res = speed_experiment(scored, model_path=None, progress=log, model_for=models)
    (run_dir / "speed.txt").write_text(speed_table(res.doc) + "\n")
    save_series(run_dir / "series.npz", res.series)
    out: dict[str, Any] = {
        "speed": speed_summary(res.doc["overall"]),
        "per_drive": {d["name"]: {**speed_summary(d), "model": d["model"]} for d in res.doc["drives"]},
        "speed_seconds": round(time.perf_counter() - t0, 1),
        "outages": None,
    }
    if outages is not None and fold.vehicle in outages.vehicles:
        t0 = time.perf_counter()
        od = outage_experiment(scored, outages.outage_s, outages.period_s, outages.offsets_s, model_path=None,
                               modes=outages.modes, progress=log, model_for=models).doc  # fmt: skip
        out["outages"] = outage_summary(od)
        out["outage_seconds"] = round(time.perf_counter() - t0, 1)
    return out


def _score_key(onnx: Path, fold: Fold, outages: OutageSpec | None) -> dict[str, Any]:
    spec = None if outages is None or fold.vehicle not in outages.vehicles else dataclasses.asdict(outages)
    return {"format": SCORE_FORMAT, "onnx_sha256": sha256_of(onnx), "scored": list(fold.scored), "outages": jsonable(spec)}


def run_one(fold: Fold, seed: int, cfg: StudyConfig, cds: Mapping, drives: Mapping, vehicle_of: Mapping[str, str],
            command: str, log: ProgressFn) -> dict[str, Any]:  # fmt: skip
    """Train (unless done) and score (unless done with this model) one fold and seed."""
    seed_dir = cfg.out / cfg.protocol / f"seed{seed}"
    run_dir = seed_dir / fold.slug
    names = training_drives(fold, vehicle_of, cds)
    t0 = time.perf_counter()
    trained = train_fold(cds, fold, names, seed, cfg, run_dir, command, log)
    log(f"{fold.key} seed {seed}: model {'trained' if trained else 'exists, training skipped'} ({time.perf_counter() - t0:.0f} s)")
    card = _card(run_dir / "odonet.json")
    models = fold_models(fold, link_per_drive(fold, seed_dir, run_dir))
    key = _score_key(run_dir / "odonet.onnx", fold, cfg.outages)
    score_path = run_dir / "score.json"
    cached = json.loads(score_path.read_text()) if score_path.is_file() else None
    if cached is not None and cached.get("key") == key:
        log(f"{fold.key} seed {seed}: scores exist for this model, scoring skipped")
        return cached
    score = score_fold(fold, drives, models, cfg.outages, run_dir, log)
    tr = card["training"]
    doc = {
        "key": key, "protocol": fold.protocol, "fold": fold.key, "vehicle": fold.vehicle, "seed": seed,
        "scored": list(fold.scored), "model_dir": str(run_dir),
        "training": {"drives": [d["name"] for d in tr["drives"]], "windows": tr["windows_train"], "epochs": tr["config"]["epochs"],
                     "epochs_run": tr["epochs_run"], "best_epoch": tr["best_epoch"], "seconds": tr["seconds"],
                     "validation_rmse": card["validation"]["rmse_mps"]},
        **score,
    }  # fmt: skip
    score_path.write_text(json.dumps(jsonable(doc), indent=1, allow_nan=False) + "\n")
    return doc


# ------------------------------------------------------------------------------------ report


def spread(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """Mean, min, max and (population) std over seeds of the finite values; n of them."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": None, "min": None, "max": None, "std": None}
    return {"n": int(v.size), "mean": float(v.mean()), "min": float(v.min()), "max": float(v.max()), "std": float(v.std())}


SPEED_FIELDS = ("raw_rmse", "filtered_rmse", "bus_rmse", "zv_precision", "zv_recall")


def aggregate(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Each figure's spread over the runs (seeds) of one fold or one pooled vehicle."""
    agg = {f: spread(r["speed"][f] for r in runs) for f in SPEED_FIELDS}
    with_out = [r["outages"] for r in runs if r.get("outages")]
    if with_out:
        agg["outage_rms_nhc_m"] = spread(o["rms_max_h_err_m"].get("nhc") for o in with_out)
        agg["outage_rms_pseudo_odo_m"] = spread(o["rms_max_h_err_m"].get("pseudo_odo") for o in with_out)
        agg["outage_reduction_pct"] = spread(o["reduction_vs_nhc_pct"] for o in with_out)
        agg["outage_worst_vs_nhc_pct"] = spread(o["worst_outage_vs_nhc_pct"] for o in with_out)
        agg["outages_used"] = with_out[0]["outages_used"].get("pseudo_odo")
    return agg


def pooled_vehicle(runs: Sequence[Mapping[str, Any]], seeds: Sequence[int], folds: Sequence[Fold]) -> list[dict[str, Any]]:
    """Per seed: the speed figures of every drive of a vehicle's folds pooled (speed_block over the
    series of all its folds); only seeds for which every fold of the vehicle was scored."""
    from odonetlab.evaluation.experiments import speed_block

    out = []
    keys = {f.key for f in folds}
    for seed in seeds:
        mine = [r for r in runs if r["seed"] == seed and r["fold"] in keys]
        if {r["fold"] for r in mine} != keys:
            continue
        series = [s for r in mine for s in load_series(Path(r["model_dir"]) / "series.npz")]
        out.append({"seed": seed, "speed": speed_summary(speed_block(series))})
    return out


def bins_of_runs(runs: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The raw network's error by reference-speed bin (``speed_block``'s ``bins_raw`` of each run's
    saved series), each bin's samples and the spread over the runs of its signed mean error and RMSE:
    where the network reads low or high."""
    from odonetlab.evaluation.experiments import speed_block

    per_run = [speed_block(load_series(Path(r["model_dir"]) / "series.npz"))["bins_raw"] for r in runs]
    if not per_run:
        return []
    return [{"lo": b[0]["lo"], "hi": b[0]["hi"], "n": b[0]["n"], "bias": spread(x["bias"] for x in b),
             "rmse": spread(x["rmse"] for x in b)} for b in zip(*per_run)]  # fmt: skip


def _fmt(s: Mapping[str, Any], scale: float = 1.0, digits: int = 2) -> str:
    if not s or s.get("n", 0) == 0:
        return "-"
    m, lo, hi = (s[k] * scale for k in ("mean", "min", "max"))
    return f"{m:.{digits}f}" if s["n"] == 1 else f"{m:.{digits}f} [{lo:.{digits}f}-{hi:.{digits}f}]"


def markdown_table(report: Mapping[str, Any]) -> str:
    """Rows per fold (and per vehicle pooled over its folds): mean [min-max] over seeds."""
    head = ("| fold | drives | seeds | raw RMSE m/s | filtered RMSE m/s | bus RMSE m/s | ZV precision % | ZV recall % "
            "| outages | NHC RMS m | NHC+odo RMS m | reduction % | worst outage vs NHC % |")  # fmt: skip
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]

    def row(label: str, n_drives: int | str, agg: Mapping[str, Any]) -> str:
        o = [_fmt(agg.get(k, {}), digits=1 if "pct" in k else 2) for k in
             ("outage_rms_nhc_m", "outage_rms_pseudo_odo_m", "outage_reduction_pct", "outage_worst_vs_nhc_pct")]  # fmt: skip
        return (f"| {label} | {n_drives} | {agg['raw_rmse']['n']} | {_fmt(agg['raw_rmse'])} | {_fmt(agg['filtered_rmse'])} "
                f"| {_fmt(agg['bus_rmse'])} | {_fmt(agg['zv_precision'], 100, 1)} | {_fmt(agg['zv_recall'], 100, 1)} "
                f"| {agg.get('outages_used', '-')} | {' | '.join(o)} |")  # fmt: skip

    for f in report["folds"]:
        if f["runs"]:
            lines.append(row(f["key"], len(f["scored"]), f["aggregate"]))
    for v, p in report.get("pooled", {}).items():
        lines.append(row(f"**{v}, all folds pooled**", p["drives"], p["aggregate"]))
    done = [f for f in report["folds"] if f["runs"] and f.get("bins_raw")]
    if done:
        bins = done[0]["bins_raw"]
        lines += ["", "Raw network by reference speed (m/s): signed mean error (bias) mean over seeds, [min-max]; RMSE mean; samples",
                  "", "| fold | " + " | ".join(f"{b['lo']:g}-{b['hi']:g} m/s" for b in bins) + " |",
                  "|" + " --- |" * (len(bins) + 1)]  # fmt: skip
        for f in done:
            cells = [f"{_fmt(b['bias'])}; {_fmt({**b['rmse'], 'n': 1})}; {b['n']}" if b["n"] else "-" for b in f["bins_raw"]]
            lines.append(f"| {f['key']} | " + " | ".join(cells) + " |")
    notes = [f"- {f['key']}: not run (no scored seed)" for f in report["folds"] if not f["runs"]]
    notes += [f"- {s['vehicle']}: no fold: {s['reason']}" for s in report.get("skipped", [])]
    if report["epochs"] != pipeline.DEFAULT_TRAIN.epochs:
        notes.append(f"- SMOKE RUN: {report['epochs']} epochs, not the recipe's {pipeline.DEFAULT_TRAIN.epochs}")
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"


def plot(report: Mapping[str, Any], path: Path) -> None:
    """Raw and filtered RMSE per fold (and pooled vehicle): mean bar, min-max bar, each seed a dot; the targets dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(f["key"], f["runs"]) for f in report["folds"] if f["runs"]]
    rows += [(f"{v} pooled", p["runs"]) for v, p in report.get("pooled", {}).items()]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(rows) + 2), 4.5))
    x = np.arange(len(rows))
    for j, (field, label) in enumerate((("raw_rmse", "raw network"), ("filtered_rmse", "filtered"))):
        vals = [[r["speed"][field] for r in runs if r["speed"][field] is not None] for _, runs in rows]
        mean = [np.mean(v) if v else np.nan for v in vals]
        lo = [m - min(v) if v else 0 for m, v in zip(mean, vals)]
        hi = [max(v) - m if v else 0 for m, v in zip(mean, vals)]
        xs = x + (j - 0.5) * 0.38
        ax.bar(xs, mean, 0.36, yerr=[lo, hi], capsize=3, label=f"{label} (mean, min-max over seeds)")
        for xi, v in zip(xs, vals):
            ax.plot([xi] * len(v), v, "k.", ms=4)
    for name, t in TARGETS_MPS[report["protocol"]].items():
        ax.axhline(t, ls="--", lw=1, color="C0" if name == "raw" else "C1", label=f"target {name} <= {t} m/s")
    ax.set_xticks(x, [k for k, _ in rows], rotation=30, ha="right")
    ax.set_ylabel("speed RMSE on the left-out drives (m/s)")
    ax.set_title(f"OdoNet {report['protocol'].upper()}: models that never saw the scored drives")
    ax.grid(True, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def build_report(cfg: StudyConfig, folds: Sequence[Fold], skipped: Sequence[Mapping[str, str]],
                 not_trainable: Mapping[str, str], splits: Splits) -> dict[str, Any]:  # fmt: skip
    """Every scored run of the protocol's folds and seeds found under ``--out`` (earlier runs included)."""
    runs = []
    for f in folds:
        for seed in cfg.seeds:
            p = cfg.out / cfg.protocol / f"seed{seed}" / f.slug / "score.json"
            if p.is_file():
                runs.append(json.loads(p.read_text()))
    report: dict[str, Any] = {
        "format": "odonet-leave-out/1", "protocol": cfg.protocol, "seeds": list(cfg.seeds), "epochs": cfg.epochs,
        "recipe": "odonetlab.training.pipeline.DEFAULT_TRAIN, seed passed through" + ("" if cfg.epochs == pipeline.DEFAULT_TRAIN.epochs
                                                                                      else f", epochs {cfg.epochs} (smoke run)"),
        "splits_sha256": splits.sha256, "drives_dir": str(cfg.drives_dir), "targets_mps": TARGETS_MPS[cfg.protocol],
        "not_trainable": dict(not_trainable), "skipped": list(skipped),
        "outages": None if cfg.outages is None else dataclasses.asdict(cfg.outages),
        "folds": [], "pooled": {},
    }  # fmt: skip
    for f in folds:
        mine = sorted((r for r in runs if r["fold"] == f.key), key=lambda r: r["seed"])
        report["folds"].append({"key": f.key, "vehicle": f.vehicle, "scored": list(f.scored), "runs": mine,
                                "aggregate": aggregate(mine) if mine else None, "bins_raw": bins_of_runs(mine)})  # fmt: skip
    if cfg.protocol == "lodo":
        for v in dict.fromkeys(f.vehicle for f in folds):
            vf = [f for f in folds if f.vehicle == v]
            if len(vf) > 1:
                pooled = pooled_vehicle(runs, cfg.seeds, vf)
                if pooled:
                    report["pooled"][v] = {"drives": sum(len(f.scored) for f in vf), "runs": pooled, "aggregate": aggregate(pooled)}
    return jsonable(report)


def write_report(report: Mapping[str, Any], out_dir: Path) -> tuple[Path, Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / f"leave_out_{report['protocol']}"
    paths = stem.with_suffix(".json"), stem.with_suffix(".md"), stem.with_suffix(".png")
    paths[0].write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    paths[1].write_text(markdown_table(report))
    if any(f["runs"] for f in report["folds"]):
        plot(report, paths[2])
    return paths


# -------------------------------------------------------------------------------------- main


def run_study(cfg: StudyConfig, command: str, log: ProgressFn = lambda m: print(m, file=sys.stderr, flush=True)) -> dict[str, Any]:
    from odonetd.data.drive import find_drives, load_drive

    paths = find_drives(cfg.drives_dir)
    if not paths:
        raise LeaveOutError(f"--drives {cfg.drives_dir}: no drive folders (folders holding imu.csv)")
    splits = load_splits()
    drives = {p.name: load_drive(p) for p in paths}
    vehicle_of = vehicles_of(splits, drives)
    if cfg.protocol == "lovo":
        all_folds, skipped = lovo_folds(vehicle_of), []
    else:
        all_folds, skipped = lodo_folds(vehicle_of)
    folds = select_folds(all_folds, cfg.only)
    # a drive the offline cleaning refuses trains no model, and is still scored when left out:
    # the daemon needs no offline cleaning
    refused: dict[str, str] = {}
    cds = pipeline.clean_drives(drives.items(), log=log, refused=refused)
    t_all = time.perf_counter()
    for f in folds:
        for seed in cfg.seeds:
            t0 = time.perf_counter()
            doc = run_one(f, seed, cfg, cds, drives, vehicle_of, command, log)
            log(f"{f.key} seed {seed}: raw {doc['speed']['raw_rmse']:.3f} filtered {doc['speed']['filtered_rmse']:.3f} m/s "
                f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    report = build_report(cfg, all_folds, skipped, refused, splits)
    report["seconds_this_invocation"] = round(time.perf_counter() - t_all, 1)
    for p in write_report(report, cfg.out / cfg.protocol):
        if p.exists():
            log(f"wrote {p}")
    return report


def build_parser() -> argparse.ArgumentParser:
    from odonetlab.studies.cli import study_parser

    ap = study_parser("odonet_leave_out.py", __doc__.split("\n")[0], "output folder (models and figures; not models/)")
    ap.add_argument("--protocol", required=True, choices=PROTOCOLS)
    ap.add_argument("--only", nargs="+", default=[], metavar="VEHICLE[/FOLD]", help="run these folds only (e.g. wid, kitti/0926)")
    ap.add_argument("--epochs", type=int, default=pipeline.DEFAULT_TRAIN.epochs, help="the recipe's unless a smoke run")
    ap.add_argument("--outage-vehicles", nargs="*", default=list(OUTAGE_VEHICLES),
                    help=f"vehicles whose folds also run 60 s outages every 180 s (default {' '.join(OUTAGE_VEHICLES)})")
    ap.add_argument("--no-outages", action="store_true", help="speed only")
    return ap


def main(argv: list[str] | None = None) -> int:
    from odonetlab.studies.cli import output_dir, run_main

    ap = build_parser()
    args = ap.parse_args(argv)
    out = output_dir(ap, args.out)
    outages = None if args.no_outages else OutageSpec(vehicles=tuple(args.outage_vehicles))
    try:
        cfg = StudyConfig(args.protocol, out, args.drives, tuple(args.seeds), args.epochs, args.threads, tuple(args.only), outages)
    except LeaveOutError as exc:
        ap.error(str(exc))
    return run_main("odonet_leave_out.py", argv, args.quiet, lambda command, log: run_study(cfg, command, log), markdown_table,
                    (LeaveOutError,))  # fmt: skip
