"""Learning the car, measured across cars: a leave-one-vehicle-out model adapted on the left-out car's first minutes.

    python tools/odonet_adapt_study.py --lovo /work/lo_runs/out --out /tmp/adapt            # 3 vehicles x seeds 0 1 2
    python tools/odonet_adapt_study.py --lovo LO --out /tmp/a --vehicles wid --seeds 0 --minutes 1 --epochs 2   # smoke

For each vehicle V and seed S:

1. the base model is the leave-one-vehicle-out model of fold ``V/all``, seed S
   (``tools/odonet_leave_out.py --protocol lovo``: ``LO/lovo/seedS/V/odonet.onnx``, ``.json``, ``.pt``);
   its card must list no drive of V among its training drives;
2. the car's own driving, in a fixed order: V's ``train`` entries of ``odonetlab/splits.yaml``, then
   its ``validation`` entries, each in the file's order (by name); a part of a drive (gnssimu's time
   split) from the drive's start to the end of the part. The drives go, one after another, through
   the daemon's processing core with the label store on
   (:func:`odonetlab.training.on_box.harvest_drives`: each a power cycle of the box, the mounting
   estimated from that drive's adaptation part only, status coarse, as ``tools/adapt_on_box.py``
   does) until the store holds the largest M asked;
3. M minutes of GNSS-aided driving = the store's first M chunk files. The store writes a chunk
   every ``speed.label_store.chunk_s`` (60 s, its default) of samples it KEPT, a kept sample being
   one the core offered as good (the filter's speed GNSS-aided, time synchronised, mounting known,
   no fault) with a label std within ``max_label_sd_mps``: chunk k holds the minute k of labelled
   driving (standstills with GNSS included). M is not available where the store holds fewer than M
   full chunks; the label is the filter's forward speed, never ``speed_ref.csv``;
4. a copy of the base model is tuned on those chunks by
   :func:`odonetlab.training.finetune.finetune` (``tools/odonet_finetune.py``'s code, its
   ``FINETUNE`` hyperparameters and safeguards as they are; the seed is S, ``--epochs`` only for a
   smoke run): a model the held-back check refuses stays the base model;
5. the scored set is V's ``test`` entries of splits.yaml, the same for every M (M = 0 is the base
   model): the evaluator of ``tools/evaluate.py speed --model-per-drive``
   (:func:`odonetlab.evaluation.experiments.speed_experiment`, a new box per drive, all GNSS, a
   part of a drive replayed whole and scored within the part); raw network, filtered and bus RMSE
   against ``speed_ref.csv``.

Outputs under ``--out``::

    seedS/V/labels/, harvest.json               the car's label store and what each drive gave
    seedS/V/mM/store/                           its first M chunks (M > 0)
    seedS/V/mM/model/odonet.*, finetune.json    the tuned copy and what finetune did
    seedS/V/mM/score.json, speed.txt, series.npz  the scores (m0: the base model)
    adaptation.json, .md, .png                  all figures, the tables, the plot

A rerun skips a harvest made with the same base model and plan, a fine-tune of the same chunks
with the same configuration, and a score of the same model on the same scored set (a harvest made
otherwise is refused, naming its file and field); a fine-tune refused by its held-back check leaves
the base model, whose M = 0 score is then the score.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from odonetd.speed.cleaning import SAMPLE_RATE_HZ
from odonetlab.evaluation.tables import jsonable
from odonetlab.splits import Splits, load_splits
from odonetlab.studies.cli import ProgressFn
from odonetlab.studies.leave_out import _fmt, bins_of_runs, save_series, sha256_of, speed_summary, spread
from odonetlab.training import pipeline

VEHICLES = ("wid", "gnssimu", "kitti")
MINUTES = (1, 2, 5, 10)
# issue 19 "Must show": LOVO raw RMSE before adaptation, and after 5 minutes of the car's own driving (m/s)
GOAL_BEFORE_MPS = 1.0
GOAL_AFTER_MPS = 0.4
GOAL_AFTER_MINUTES = 5
FORMAT = "odonet-adapt-study/1"


class AdaptStudyError(ValueError):
    """The study cannot run as asked; the message names the file, option, field or drive."""


@dataclass(frozen=True)
class Span:
    """A drive, or the part of it in [t0_s, t1_s] of the drive's own time."""

    drive: str
    t0_s: float
    t1_s: float

    def overlaps(self, other: Span) -> bool:
        return self.drive == other.drive and self.t0_s < other.t1_s and other.t0_s < self.t1_s


@dataclass(frozen=True)
class VehiclePlan:
    """What the car drives while learning (in order) and what is scored (the same for every M)."""

    vehicle: str
    adapt: tuple[Span, ...]
    scored: tuple[Span, ...]
    whole: frozenset[str]  # scored drives scored whole (the others within their span)
    missing: tuple[str, ...]  # drives of the vehicle's entries not among the folders given

    def to_dict(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle, "adapt": [dataclasses.asdict(s) for s in self.adapt],
                "scored": [dataclasses.asdict(s) for s in self.scored], "missing": list(self.missing)}  # fmt: skip


def plan_vehicle(splits: Splits, vehicle: str, spans: Mapping[str, tuple[float, float]]) -> VehiclePlan:
    """The plan of ``vehicle`` from splits.yaml (module docstring, steps 2 and 5); ``spans``: drive
    name -> (first, last IMU time) of the drive folders given. Refuses a plan whose adaptation and
    scored parts overlap, or an adaptation part that does not start at its drive's start."""
    adapt: dict[str, Span] = {}
    missing: list[str] = []
    for e in splits.role("train", vehicle) + splits.role("validation", vehicle):
        if e.drive not in spans:
            missing.append(e.drive)
            continue
        t_first, t_last = spans[e.drive]
        t0, t1 = (t_first, t_last) if e.whole else e.time_range(t_last)
        t0 = max(t0, t_first)
        if e.drive in adapt:  # the parts of one drive (train, then validation) make one stretch of its driving
            prev = adapt[e.drive]
            t0, t1 = min(prev.t0_s, t0), max(prev.t1_s, t1)
        adapt[e.drive] = Span(e.drive, t0, t1)
    scored: list[Span] = []
    whole: set[str] = set()
    for e in splits.role("test", vehicle):
        if e.drive not in spans:
            missing.append(e.drive)
            continue
        t_first, t_last = spans[e.drive]
        if e.whole:
            whole.add(e.drive)
            scored.append(Span(e.drive, t_first, t_last))
        else:
            t0, t1 = e.time_range(t_last)
            scored.append(Span(e.drive, max(t0, t_first), t1))
    for a in adapt.values():
        if a.t0_s > spans[a.drive][0]:
            late = a.t0_s - spans[a.drive][0]
            raise AdaptStudyError(f"{splits.path}: vehicles.{vehicle}: the adaptation part of {a.drive} starts {late:.1f} s "
                                  "after the drive's start; the box drives it from its start")
        for s in scored:
            if a.overlaps(s):
                raise AdaptStudyError(f"{splits.path}: vehicles.{vehicle}: {a.drive} [{a.t0_s:.1f}, {a.t1_s:.1f}] s is both "
                                      f"adapted on and scored ([{s.t0_s:.1f}, {s.t1_s:.1f}] s)")  # fmt: skip
    return VehiclePlan(vehicle, tuple(adapt.values()), tuple(scored), frozenset(whole), tuple(missing))


@dataclass(frozen=True)
class StudyConfig:
    lovo: Path  # the leave-out study's --out (LO/lovo/seedS/VEHICLE)
    out: Path
    drives_dir: Path = pipeline.DEFAULT_DRIVES
    vehicles: tuple[str, ...] = VEHICLES
    seeds: tuple[int, ...] = (0, 1, 2)
    minutes: tuple[int, ...] = MINUTES
    epochs: int | None = None  # None: finetune's FINETUNE.epochs (anything else is a smoke run)
    threads: int = 1

    def __post_init__(self) -> None:
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise AdaptStudyError(f"--seeds {list(self.seeds)}: need at least one seed, none twice")
        if not self.minutes or any(m < 1 for m in self.minutes) or list(self.minutes) != sorted(set(self.minutes)):
            raise AdaptStudyError(f"--minutes {list(self.minutes)}: whole minutes >= 1, increasing, none twice")
        if not self.vehicles or len(set(self.vehicles)) != len(self.vehicles):
            raise AdaptStudyError(f"--vehicles {list(self.vehicles)}: need at least one vehicle, none twice")
        if (self.epochs is not None and self.epochs < 1) or self.threads < 1:
            raise AdaptStudyError(f"--epochs {self.epochs} / --threads {self.threads}: must be >= 1")

    def finetune_config(self, seed: int):
        """finetune's FINETUNE with the seed and threads (and a smoke run's epochs) passed through."""
        from odonetlab.training.finetune import FINETUNE

        cfg = dataclasses.replace(FINETUNE, seed=seed, threads=self.threads)
        return cfg if self.epochs is None else dataclasses.replace(cfg, epochs=self.epochs)


# ------------------------------------------------------------------------------------ steps


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise AdaptStudyError(f"{path}: unreadable: {exc}") from None


def _write_json(path: Path, doc: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(doc), indent=1, allow_nan=False) + "\n")


def base_model(cfg: StudyConfig, vehicle: str, seed: int, splits: Splits) -> Path:
    """The LOVO model folder of ``vehicle``, seed ``seed``; refused if a file is missing or its card
    lists a drive of the vehicle among its training drives, or another seed."""
    d = cfg.lovo / "lovo" / f"seed{seed}" / vehicle
    missing = [str(d / f) for f in ("odonet.onnx", "odonet.json", "odonet.pt") if not (d / f).is_file()]
    if missing:
        raise AdaptStudyError(f"--lovo {cfg.lovo}: {', '.join(missing)} missing (tools/odonet_leave_out.py --protocol lovo "
                              f"--only {vehicle} --seeds {seed} makes it)")  # fmt: skip
    card = _read_json(d / "odonet.json") or {}
    tr = card.get("training") or {}
    names = [x.get("name") for x in tr.get("drives") or []]
    if not names:
        raise AdaptStudyError(f"{d / 'odonet.json'}: field 'training.drives' is empty: cannot check the model never saw {vehicle}")
    seen = sorted(n for n in names if n in splits.drives() and splits.vehicle_of(n) == vehicle)
    if seen:
        raise AdaptStudyError(f"{d / 'odonet.json'}: field 'training.drives' lists {', '.join(seen)} of {vehicle}: "
                              f"not a leave-{vehicle}-out model")
    cseed = (tr.get("config") or {}).get("seed")
    if cseed is not None and cseed != seed:
        raise AdaptStudyError(f"{d / 'odonet.json'}: field 'training.config.seed' is {cseed!r}, this run needs {seed}")
    return d


def full_chunks(store_dir: Path) -> list[Path]:
    """The store's leading chunk files that hold a whole ``chunk_s`` of kept samples (minute 1, 2, ...)."""
    from odonetd.speed.config import LabelStoreConfig
    from odonetd.speed.labels import chunk_files

    per = int(round(LabelStoreConfig().chunk_s * SAMPLE_RATE_HZ))
    out = []
    for p in chunk_files(store_dir):
        with np.load(p, allow_pickle=False) as z:
            if len(z["t_s"]) != per:
                break
        out.append(p)
    return out


def minutes_per_chunk() -> float:
    from odonetd.speed.config import LabelStoreConfig

    return LabelStoreConfig().chunk_s / 60.0


def do_harvest(plan: VehiclePlan, drives: Mapping, base: Path, vdir: Path, max_minutes: int, log: ProgressFn) -> dict[str, Any]:
    """Step 2 (unless done with this base model and plan): the car's driving into ``vdir/labels``."""
    from odonetlab.training.on_box import HarvestPart, harvest_drives

    key = {"format": FORMAT, "base_onnx_sha256": sha256_of(base / "odonet.onnx"), "adapt": plan.to_dict()["adapt"],
           "minutes": max_minutes, "minutes_per_chunk": minutes_per_chunk()}  # fmt: skip
    path = vdir / "harvest.json"
    done = _read_json(path)
    store = vdir / "labels"
    if done is not None:
        for field in key:
            if field != "minutes" and done.get("key", {}).get(field) != key[field]:
                raise AdaptStudyError(f"{path}: field 'key.{field}' is {done.get('key', {}).get(field)!r}, this run needs "
                                      f"{key[field]!r}: remove {vdir} to redo it")  # fmt: skip
        if done["key"]["minutes"] >= max_minutes:  # its first chunks are those of a shorter harvest
            log(f"{plan.vehicle}: labels exist for this base model, harvest skipped")
            return done
    if store.exists():
        shutil.rmtree(store)  # a harvest cut short: its store is incomplete
    t0 = time.perf_counter()
    need = int(round(max_minutes * 60.0 * SAMPLE_RATE_HZ))
    parts = [HarvestPart(drives[s.drive], s.t1_s) for s in plan.adapt]
    log(f"{plan.vehicle}: the car's own driving through the core with the label store ({len(parts)} drive(s), "
        f"until {max_minutes} min of labels)")  # fmt: skip
    per_drive = harvest_drives(parts, base, store, stop_after_kept=need, log=log)
    chunks = full_chunks(store) if store.is_dir() else []
    doc = {"key": key, "drives": per_drive, "kept": sum(d.get("counters", {}).get("kept", 0) for d in per_drive),
           "full_chunks": [p.name for p in chunks], "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip
    doc["minutes_available"] = len(chunks) * minutes_per_chunk()
    _write_json(path, doc)
    return doc


def drives_of_chunks(harvest: Mapping[str, Any], chunks: Sequence[Path]) -> list[str]:
    """The drives whose GPS span the chunks' samples fall in (what the model was tuned on)."""
    names = []
    for p in chunks:
        with np.load(p, allow_pickle=False) as z:
            t = z["t_s"]
        for d in harvest["drives"]:
            lo, hi = d.get("gps_span_s") or (np.inf, -np.inf)
            if np.any((t >= lo - 1.0) & (t <= hi + 1.0)) and d["drive"] not in names:
                names.append(d["drive"])
    return names


def do_finetune(cfg: StudyConfig, seed: int, minutes: int, base: Path, vdir: Path, harvest: Mapping[str, Any],
                command: str, log: ProgressFn) -> dict[str, Any]:  # fmt: skip
    """Step 4 (unless done with the same chunks and configuration): ``vdir/mM/model`` and its finetune.json."""
    from odonetlab.training.on_box import finetune_copy

    mdir = vdir / f"m{minutes}"
    chunks = (full_chunks(vdir / "labels") if (vdir / "labels").is_dir() else [])[: round(minutes / minutes_per_chunk())]
    if len(chunks) * minutes_per_chunk() < minutes:
        kept_min = harvest.get("kept", 0) / (60.0 * SAMPLE_RATE_HZ)
        return {"available": False, "reason": f"the car's driving gave {kept_min:.1f} min of labels "
                f"({harvest.get('minutes_available', 0):g} whole)"}  # fmt: skip
    ft_cfg = cfg.finetune_config(seed)
    key = {"format": FORMAT, "base_onnx_sha256": sha256_of(base / "odonet.onnx"),
           "chunks": [{"file": p.name, "sha256": sha256_of(p)} for p in chunks], "config": ft_cfg.to_dict()}  # fmt: skip
    path = mdir / "finetune.json"
    done = _read_json(path)
    if done is not None and done.get("key") == key and (mdir / "model" / "odonet.onnx").is_file():
        log(f"{vdir.name} seed {seed} {minutes} min: model exists for these labels, fine-tune skipped")
        return done
    store = mdir / "store"
    if store.exists():
        shutil.rmtree(store)
    store.mkdir(parents=True)
    for p in chunks:
        shutil.copy2(p, store / p.name)
    t0 = time.perf_counter()
    row = finetune_copy(base, mdir / "model", store, command=f"{command} (seed {seed}, {minutes} min)", cfg=ft_cfg)
    from odonetd.speed.labels import load_store

    data = load_store(store)
    doc = {"key": key, "available": True, **row, "labels": {"samples": len(data), "drives": drives_of_chunks(harvest, chunks),
           "label_mps": {"mean": float(np.mean(data.label_mps)), "max": float(np.max(data.label_mps))}},
           "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip
    _write_json(path, doc)
    log(f"{vdir.name} seed {seed} {minutes} min: {len(data)} labelled samples; "
        + (f"written (held-back {row['holdout_old']:.3f} -> {row['holdout_new']:.3f} m/s)" if row.get("written")
           else "unchanged: " + row.get("error", f"refused by the held-back check ({row.get('holdout_old')} -> "
                                                 f"{row.get('holdout_new')} m/s)"))
        + f" ({doc['seconds']:.0f} s)")  # fmt: skip
    return doc


def do_score(plan: VehiclePlan, drives: Mapping, onnx: Path, sdir: Path, log: ProgressFn,
             reuse: Mapping[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """Step 5 (unless done with this model): the scored set through the evaluator into ``sdir``.
    ``reuse``: the score of the same ONNX file made elsewhere (the base model's, when a fine-tune
    was refused), copied rather than replayed again."""
    from odonetlab.evaluation.experiments import speed_experiment
    from odonetlab.evaluation.tables import speed_table

    key = {"format": FORMAT, "onnx_sha256": sha256_of(onnx), "scored": plan.to_dict()["scored"]}
    path = sdir / "score.json"
    done = _read_json(path)
    if done is not None and done.get("key") == key:
        log(f"{sdir.parent.name}/{sdir.name}: scores exist for this model, scoring skipped")
        return done
    if reuse is not None and reuse.get("key") == key:
        doc = {**reuse, "model": str(onnx), "reused_from": reuse.get("model")}
        _write_json(path, doc)
        return doc
    t0 = time.perf_counter()
    scored = [drives[s.drive] for s in plan.scored]
    within = {s.drive: (s.t0_s, s.t1_s) for s in plan.scored if s.drive not in plan.whole}
    res = speed_experiment(scored, model_path=None, progress=log, model_for={s.drive: onnx for s in plan.scored}, score_within=within)
    sdir.mkdir(parents=True, exist_ok=True)
    (sdir / "speed.txt").write_text(speed_table(res.doc) + "\n")
    save_series(sdir / "series.npz", res.series)
    doc = {"key": key, "model": str(onnx), "speed": speed_summary(res.doc["overall"]),
           "per_drive": {d["name"]: {**speed_summary(d), "model": d["model"]} for d in res.doc["drives"]},
           "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip
    _write_json(path, doc)
    return doc


def run_vehicle_seed(cfg: StudyConfig, plan: VehiclePlan, seed: int, drives: Mapping, splits: Splits,
                     command: str, log: ProgressFn) -> dict[str, Any]:  # fmt: skip
    """Steps 1-5 for one vehicle and seed; the run's document (also the report's entry)."""
    base = base_model(cfg, plan.vehicle, seed, splits)
    vdir = cfg.out / f"seed{seed}" / plan.vehicle
    harvest = do_harvest(plan, drives, base, vdir, max(cfg.minutes), log)
    before = do_score(plan, drives, base / "odonet.onnx", vdir / "m0", log)
    log(f"{plan.vehicle} seed {seed} before adaptation: raw {before['speed']['raw_rmse']:.3f} m/s")
    points = [{"minutes": 0, "available": True, "score": before, "series_dir": str(vdir / "m0")}]
    for m in cfg.minutes:
        ft = do_finetune(cfg, seed, m, base, vdir, harvest, command, log)
        point: dict[str, Any] = {"minutes": m, **{k: v for k, v in ft.items() if k != "key"}}
        if ft.get("available"):
            onnx = vdir / f"m{m}" / "model" / "odonet.onnx"
            point["score"] = do_score(plan, drives, onnx, vdir / f"m{m}", log, reuse=before)
            reused = not (vdir / f"m{m}" / "series.npz").is_file()  # the base model's score: its series
            point["series_dir"] = str(vdir / ("m0" if reused else f"m{m}"))
            log(f"{plan.vehicle} seed {seed} after {m} min: raw {point['score']['speed']['raw_rmse']:.3f} m/s")
        else:
            log(f"{plan.vehicle} seed {seed} {m} min: not available ({ft['reason']})")
        points.append(point)
    return {"vehicle": plan.vehicle, "seed": seed, "base": str(base), "harvest": {k: v for k, v in harvest.items() if k != "key"},
            "points": points}  # fmt: skip


# ------------------------------------------------------------------------------------ report

FIELDS = ("raw_rmse", "filtered_rmse", "bus_rmse")


def aggregate(runs: Sequence[Mapping[str, Any]], minutes: Sequence[int]) -> list[dict[str, Any]]:
    """Per M (0 first): the seeds it was available for and the spread over them of each figure."""
    out = []
    for m in (0, *minutes):
        pts = [p for r in runs for p in r["points"] if p["minutes"] == m]
        ok = [p for p in pts if p.get("available") and p.get("score")]
        row: dict[str, Any] = {"minutes": m, "seeds": len(ok), "of": len(pts),
                               "written": sum(bool(p.get("written")) for p in ok) if m else None,
                               "reasons": sorted({p["reason"] for p in pts if not p.get("available")})}  # fmt: skip
        for f in FIELDS:
            row[f] = spread(p["score"]["speed"][f] for p in ok)
        row["bins_raw"] = bins_of_runs([{"model_dir": p["series_dir"]} for p in ok if p.get("series_dir")])
        if m:
            row["holdout_old"] = spread(p.get("holdout_old") for p in ok)
            row["holdout_new"] = spread(p.get("holdout_new") for p in ok)
        out.append(row)
    return out


def build_report(cfg: StudyConfig, plans: Mapping[str, VehiclePlan], runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    vehicles = []
    for v, plan in plans.items():
        mine = sorted((r for r in runs if r["vehicle"] == v), key=lambda r: r["seed"])
        driven = [[d for d in r["harvest"]["drives"] if "counters" in d] for r in mine]
        vehicles.append({"vehicle": v, "plan": plan.to_dict(),
                         "driven_drives": spread(len(ds) for ds in driven),
                         "driven_recorded_min": spread(sum(d["span_s"][1] - d["span_s"][0] for d in ds) / 60.0 for ds in driven),
                         "labelled_min": spread(r["harvest"]["kept"] / (60.0 * SAMPLE_RATE_HZ) for r in mine),
                         "adapt_recorded_min": sum(s.t1_s - s.t0_s for s in plan.adapt) / 60.0,
                         "scored_min": sum(s.t1_s - s.t0_s for s in plan.scored) / 60.0,
                         "runs": mine, "aggregate": aggregate(mine, cfg.minutes) if mine else None})  # fmt: skip
    return jsonable({
        "format": FORMAT, "seeds": list(cfg.seeds), "minutes": list(cfg.minutes), "lovo": str(cfg.lovo),
        "finetune_epochs": cfg.finetune_config(0).epochs, "smoke": cfg.epochs is not None,
        "goals_mps": {"before": GOAL_BEFORE_MPS, "after": GOAL_AFTER_MPS, "after_minutes": GOAL_AFTER_MINUTES},
        "drives_dir": str(cfg.drives_dir), "vehicles": vehicles,
    })  # fmt: skip


def _fmt1(s: Mapping[str, Any], digits: int) -> str:
    """A spread as one number where every seed gave the same (at the digits shown), else mean [min-max]."""
    same = s.get("n") and f"{s['min']:.{digits}f}" == f"{s['max']:.{digits}f}"
    return f"{s['mean']:.{digits}f}" if same else _fmt(s, digits=digits)


def markdown_table(report: Mapping[str, Any]) -> str:
    """The raw RMSE per vehicle per M (mean [min-max] over seeds), then every figure per vehicle and M."""
    ms = [0, *report["minutes"]]
    head = "| vehicle | driven while learning: drives of the pool, recorded min, labelled min | scored | " + " | ".join("before" if m == 0 else f"{m} min" for m in ms) + " |"
    lines = ["Raw network speed RMSE on the scored set (m/s), mean [min-max] over seeds; n/a: the car's "
             "driving gave fewer labelled minutes", "", head, "|" + " --- |" * (len(ms) + 3)]  # fmt: skip
    for v in report["vehicles"]:
        if not v["aggregate"]:
            continue
        cells = []
        for a in v["aggregate"]:
            if a["seeds"] == 0:
                cells.append("n/a")
            else:
                cells.append(_fmt(a["raw_rmse"]) + ("" if a["seeds"] == a["of"] else f" ({a['seeds']} of {a['of']} seeds)"))
        lines.append(f"| {v['vehicle']} | {_fmt1(v['driven_drives'], 0)} of {len(v['plan']['adapt'])}, "
                     f"{_fmt1(v['driven_recorded_min'], 1)} of {v['adapt_recorded_min']:.1f}, {_fmt1(v['labelled_min'], 1)} "
                     f"| {len(v['plan']['scored'])} drive(s), {v['scored_min']:.1f} min | " + " | ".join(cells) + " |")  # fmt: skip
    lines += ["", "| vehicle | minutes | seeds | fine-tunes written | held-back RMSE old -> new m/s | raw RMSE m/s "
              "| filtered RMSE m/s | bus RMSE m/s |", "|" + " --- |" * 8]  # fmt: skip
    notes = []
    for v in report["vehicles"]:
        for a in v["aggregate"] or []:
            if a["seeds"] == 0:
                notes += [f"- {v['vehicle']}, {a['minutes']} min: not available: {r}" for r in a["reasons"]]
                continue
            ho = "-" if not a["minutes"] else f"{_fmt(a['holdout_old'])} -> {_fmt(a['holdout_new'])}"
            wr = "-" if not a["minutes"] else f"{a['written']} of {a['seeds']}"
            lines.append(f"| {v['vehicle']} | {a['minutes']} | {a['seeds']} | {wr} | {ho} | {_fmt(a['raw_rmse'])} "
                         f"| {_fmt(a['filtered_rmse'])} | {_fmt(a['bus_rmse'])} |")  # fmt: skip
    binned = [(v, a) for v in report["vehicles"] for a in v["aggregate"] or [] if a["seeds"] and a.get("bins_raw")]
    if binned:
        bins = binned[0][1]["bins_raw"]
        head = "| vehicle | minutes | " + " | ".join(f"{b['lo']:g}-{b['hi']:g} m/s" for b in bins) + " |"
        lines += ["", "Raw network by reference speed on the scored set (m/s): signed mean error (bias) mean [min-max] over "
                  "seeds; RMSE mean; samples", "", head, "|" + " --- |" * (len(bins) + 2)]  # fmt: skip
        for v, a in binned:
            cells = [f"{_fmt(b['bias'])}; {_fmt({**b['rmse'], 'n': 1})}; {b['n']}" if b["n"] else "-" for b in a["bins_raw"]]
            lines.append(f"| {v['vehicle']} | {a['minutes']} | " + " | ".join(cells) + " |")
    if report["smoke"]:
        notes.append(f"- SMOKE RUN: fine-tunes of {report['finetune_epochs']} epochs, not FINETUNE's")
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"


def plot(report: Mapping[str, Any], path: Path) -> None:
    """Raw RMSE against the minutes of the car's own driving, per vehicle: mean, min-max, each seed; the goals dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    for i, v in enumerate(report["vehicles"]):
        pts = [a for a in v["aggregate"] or [] if a["seeds"]]
        if not pts:
            continue
        x = np.array([a["minutes"] for a in pts], dtype=float) + (i - 1) * 0.08
        mean = np.array([a["raw_rmse"]["mean"] for a in pts])
        err = [mean - [a["raw_rmse"]["min"] for a in pts], [a["raw_rmse"]["max"] for a in pts] - mean]
        ax.errorbar(x, mean, yerr=err, marker="o", capsize=3, color=f"C{i}", label=f"{v['vehicle']} (mean, min-max over seeds)")
        for run in v["runs"]:
            xs = [p["minutes"] + (i - 1) * 0.08 for p in run["points"] if p.get("score")]
            ys = [p["score"]["speed"]["raw_rmse"] for p in run["points"] if p.get("score")]
            ax.plot(xs, ys, ".", color="k", ms=3)
    g = report["goals_mps"]
    ax.hlines(g["before"], -0.3, 0.3, colors="0.3", linestyles="--", label=f"goal before adaptation <= {g['before']} m/s")
    ax.hlines(g["after"], g["after_minutes"], max(report["minutes"]) + 0.3, colors="0.3", linestyles=":",
              label=f"goal after {g['after_minutes']} min <= {g['after']} m/s")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xticks([0, *report["minutes"]])
    ax.set_xlabel("minutes of the car's own GNSS-aided driving (label store) tuned on")
    ax.set_ylabel("raw network speed RMSE on the scored set (m/s)")
    ax.set_title("OdoNet LOVO model adapted on the left-out car" + (" (SMOKE RUN)" if report["smoke"] else ""))
    ax.grid(True, which="both", axis="y", alpha=0.5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(report: Mapping[str, Any], out: Path) -> tuple[Path, Path, Path]:
    paths = out / "adaptation.json", out / "adaptation.md", out / "adaptation.png"
    _write_json(paths[0], report)
    paths[1].write_text(markdown_table(report))
    if any(v["runs"] for v in report["vehicles"]):
        plot(report, paths[2])
    return paths


def collect_runs(cfg: StudyConfig) -> list[dict[str, Any]]:
    """Every run of the asked vehicles and seeds found done under ``--out`` (this invocation's and earlier ones)."""
    runs = []
    for v in cfg.vehicles:
        for seed in cfg.seeds:
            p = cfg.out / f"seed{seed}" / v / "run.json"
            if p.is_file():
                doc = _read_json(p)
                if doc is not None and [q["minutes"] for q in doc["points"]] == [0, *cfg.minutes]:
                    runs.append(doc)
    return runs


# -------------------------------------------------------------------------------------- main


def run_study(cfg: StudyConfig, command: str, log: ProgressFn = lambda m: print(m, file=sys.stderr, flush=True)) -> dict[str, Any]:
    from odonetd.data.drive import find_drives, load_drive

    splits = load_splits()
    unknown = [v for v in cfg.vehicles if v not in splits.vehicles]
    if unknown:
        raise AdaptStudyError(f"--vehicles {' '.join(unknown)}: not in {splits.path} (vehicles {', '.join(splits.vehicles)})")
    paths = {p.name: p for p in find_drives(cfg.drives_dir)}
    if not paths:
        raise AdaptStudyError(f"--drives {cfg.drives_dir}: no drive folders (folders holding imu.csv)")
    wanted = {n for n in paths if n in splits.drives() and splits.vehicle_of(n) in cfg.vehicles}
    drives = {n: load_drive(paths[n]) for n in sorted(wanted)}
    spans = {n: (float(d.imu.t_s[0]), float(d.imu.t_s[-1])) for n, d in drives.items()}
    plans = {v: plan_vehicle(splits, v, spans) for v in cfg.vehicles}
    for v, plan in plans.items():
        if not plan.adapt or not plan.scored:
            raise AdaptStudyError(f"--drives {cfg.drives_dir}: {v} has {len(plan.adapt)} drive(s) to adapt on and "
                                  f"{len(plan.scored)} to score among the folders given; need one of each")  # fmt: skip
    for v in cfg.vehicles:
        for seed in cfg.seeds:
            t0 = time.perf_counter()
            doc = run_vehicle_seed(cfg, plans[v], seed, drives, splits, command, log)
            _write_json(cfg.out / f"seed{seed}" / v / "run.json", doc)
            log(f"{v} seed {seed}: done ({time.perf_counter() - t0:.0f} s)")
    report = build_report(cfg, plans, collect_runs(cfg))
    for p in write_report(report, cfg.out):
        if p.exists():
            log(f"wrote {p}")
    return report


def build_parser() -> argparse.ArgumentParser:
    from odonetlab.studies.cli import study_parser

    ap = study_parser("odonet_adapt_study.py", __doc__.split("\n")[0], "output folder (not models/)")
    ap.add_argument("--lovo", type=Path, required=True, help="the leave-out study's --out (holding lovo/seedS/VEHICLE)")
    ap.add_argument("--vehicles", nargs="+", default=list(VEHICLES))
    ap.add_argument("--minutes", type=int, nargs="+", default=list(MINUTES), help="minutes of labelled driving to adapt on")
    ap.add_argument("--epochs", type=int, default=None, help="fine-tune epochs: finetune's FINETUNE unless a smoke run")
    return ap


def main(argv: list[str] | None = None) -> int:
    from odonetlab.studies.cli import output_dir, run_main

    ap = build_parser()
    args = ap.parse_args(argv)
    out = output_dir(ap, args.out)
    try:
        cfg = StudyConfig(args.lovo.resolve(), out, args.drives, tuple(args.vehicles), tuple(args.seeds), tuple(args.minutes),
                          args.epochs, args.threads)  # fmt: skip
    except AdaptStudyError as exc:
        ap.error(str(exc))
    return run_main("odonet_adapt_study.py", argv, args.quiet, lambda command, log: run_study(cfg, command, log), markdown_table,
                    (AdaptStudyError,))  # fmt: skip
