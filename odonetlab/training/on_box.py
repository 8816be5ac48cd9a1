"""A box learning its car through the daemon's own path: configuration, label store, fine-tune.

Shared by ``tools/adapt_on_box.py`` (one drive, a time split) and the adaptation study
(:mod:`odonetlab.studies.adaptation`, a vehicle's drives):

- :func:`box_config`: the box's configuration for a car, its installation (the mounting estimated
  offline from the driving before a given time only, status ``coarse``; the lever arms meta.yaml
  states), the model, optionally the label store;
- :func:`run_core`: records through :class:`odonetd.core.ProcessingCore` (the daemon's), with a
  label store where given: the samples the network sees, labelled with the filter's GNSS-aided
  forward speed, what ``odonetd run`` with ``speed.label_store.enabled`` keeps on the box;
- :func:`harvest` / :func:`harvest_drives`: drives (or their first part) through the core into one
  label store;
- :func:`finetune_copy`: :func:`odonetlab.training.finetune.finetune` (the code of
  ``tools/odonet_finetune.py``, with its safeguards) on a copy of a model.

No reference speed (``speed_ref.csv``) is read by any of these.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from odonetd.config import Config, config_from_mapping
from odonetd.core import CoreSample, ProcessingCore, load_model
from odonetd.data.drive import Drive
from odonetd.io.drive_stream import StreamTiming, drive_stream
from odonetd.io.replay import replay_records
from odonetd.recorder import Record
from odonetd.speed.labels import LabelStore
from odonetlab.evaluation.runner import lever_arms_from_meta
from odonetlab.nav.mounting import estimate_mounting, gnss_velocity

FILES = ("odonet.onnx", "odonet.json", "odonet.pt")  # a model folder: the network, its card, its torch weights
GAP_BETWEEN_DRIVES_S = 60.0  # GPS time between one drive's end and the next one's start in a harvest


def box_config(drive: Drive, model_dir: Path, before_s: float, labels_dir: Path | None = None, wheel_line: bool = True) -> Config:
    """The box's config for this car: its installation (mounting from the driving before ``before_s``)."""
    g, imu = drive.gnss, drive.imu
    gi, ii = g.t_s < before_s, imu.t_s < before_s
    v, _ = gnss_velocity(g.t_s[gi], g.llh_rad[gi], g.v_n[gi])
    est = estimate_mounting(imu.t_s[ii], imu.omega_ib_b[ii], imu.f_ib_b[ii], g.t_s[gi], v, llh_gnss=g.llh_rad[gi])
    nav: dict[str, Any] = {"imu": {"sample_convention": "average"},
                           "mounting": {"euler_deg": np.degrees(est.euler_bv).tolist(), "status": "coarse"}}  # fmt: skip
    antenna_v, wheel_v, _ = lever_arms_from_meta(drive.meta)  # what meta.yaml states, as the evaluation does
    lever = {k: v.tolist() for k, v in (("gnss_antenna_v_m", antenna_v), ("wheel_point_v_m", wheel_v)) if v is not None}
    if lever:
        nav["lever_arms"] = lever
    speed: dict[str, Any] = {"model": {"onnx_path": str(model_dir / "odonet.onnx"), "card_path": str(model_dir / "odonet.json")},
                             "wheel_line": {"enabled": wheel_line}}  # fmt: skip
    if labels_dir is not None:
        speed["label_store"] = {"enabled": True, "directory": str(labels_dir), "dtype": "float32"}
    return config_from_mapping({"nav": nav, "speed": speed, "output": {"interface": "virtual"}})


def run_core(cfg: Config, records: Iterable[Record], labels: LabelStore | None = None,
             keep_samples: bool = True) -> tuple[list[CoreSample], ProcessingCore]:  # fmt: skip
    """Feed ``records`` through a new processing core; its samples (empty unless ``keep_samples``) and the core."""
    samples: list[CoreSample] = []
    core = ProcessingCore(cfg, load_model(cfg), labels=labels, on_sample=samples.append if keep_samples else None)
    replay_records(core, (Record(r.source, r.t_rx, r.data) for r in records), lambda o: None)
    return samples, core


def records_before(records: Sequence[Record], until_s: float) -> list[Record]:
    """The records received in the first ``until_s`` seconds of the recording (and its notes)."""
    rx0 = json.loads(records[0].data)["rx0_s"]
    return [r for r in records if r.source == "note" or r.t_rx - rx0 < until_s]


def harvest(drive: Drive, base: Path, until_s: float, mount_before_s: float, store_dir: Path) -> dict:
    """The first ``until_s`` seconds of the drive through the core with the label store; its counters."""
    cfg = box_config(drive, base, mount_before_s, store_dir)
    store = LabelStore(cfg.speed.label_store)
    run_core(cfg, records_before(drive_stream(drive), until_s), store, keep_samples=False)
    store.flush()
    return dataclasses.asdict(store.counters)


@dataclass(frozen=True)
class HarvestPart:
    """A drive, or its start up to ``until_s`` (the drive's own time), that the box drives while learning."""

    drive: Drive
    until_s: float = math.inf


def harvest_drives(parts: Sequence[HarvestPart], base: Path, store_dir: Path, stop_after_kept: int | None = None,
                   log: Callable[[str], None] = lambda m: None) -> list[dict[str, Any]]:  # fmt: skip
    """The parts, one after another, through the core (a new core each: a power cycle) into ONE
    label store in ``store_dir``; before the next part once the store has kept ``stop_after_kept``
    samples. Each part's box has the mounting estimated from that part alone (:func:`box_config`);
    a part where that estimate fails gives no labels (its entry says why). The drives follow one
    another in GPS time (each starts ``GAP_BETWEEN_DRIVES_S`` after the previous one ended), as
    successive drives of one box: the store only takes samples later than the last it kept.
    Returns per part: drive, span, the store's counters for it (kept, ...), or ``error``."""
    cfg_store = None
    store: LabelStore | None = None
    out: list[dict[str, Any]] = []
    next_gps_s: float | None = None
    for part in parts:
        d = part.drive
        t_first, t_last = float(d.imu.t_s[0]), float(d.imu.t_s[-1])
        until = min(part.until_s, t_last + 1.0)
        entry: dict[str, Any] = {"drive": d.name, "span_s": [t_first, until]}
        if store is not None and stop_after_kept is not None and store.counters.kept >= stop_after_kept:
            out.append({**entry, "skipped": f"the store already holds {store.counters.kept} samples"})
            continue
        try:
            cfg = box_config(d, base, until, store_dir)
        except ValueError as exc:
            entry["error"] = f"no installation estimate: {' '.join(str(exc).split())}"
            log(f"  {d.name}: {entry['error']}")
            out.append(entry)
            continue
        if store is None:
            cfg_store = cfg.speed.label_store
            store = LabelStore(cfg_store)
        timing = StreamTiming()
        if next_gps_s is not None:
            timing = dataclasses.replace(timing, gps0_s=next_gps_s - t_first)
        records = drive_stream(d, timing)
        gps0 = json.loads(records[0].data)["gps0_s"]
        before = dataclasses.asdict(store.counters)
        run_core(cfg, records_before(records, until - math.floor(t_first)), store, keep_samples=False)
        after = dataclasses.asdict(store.counters)
        entry["gps_span_s"] = [gps0 + t_first, gps0 + until]
        entry["counters"] = {k: after[k] - before[k] for k in ("offered", "kept", "skipped_fix", "skipped_bad")}
        log(f"  {d.name}: {entry['counters']['kept']} labelled samples of {entry['counters']['offered']} offered")
        out.append(entry)
        next_gps_s = gps0 + until + GAP_BETWEEN_DRIVES_S
    if store is not None:
        store.flush()
    return out


def copy_model(src: Path, dst: Path) -> None:
    """The model folder's files (:data:`FILES`) copied into ``dst`` (made)."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in FILES:
        shutil.copy2(src / f, dst / f)


def finetune_copy(base: Path, model_dir: Path, store_dir: Path, command: str, cfg=None) -> dict[str, Any]:
    """A copy of the model in ``base`` into ``model_dir``, tuned there on the label store
    ``store_dir`` by :func:`odonetlab.training.finetune.finetune` (``cfg`` default its
    ``FINETUNE``); what it did: ``written`` and the held-back RMSE of the old and new model, or
    ``error`` (too few labels: the copy is left unchanged)."""
    from odonetlab.training import finetune as ft

    copy_model(base, model_dir)
    row: dict[str, Any] = {}
    try:
        r = ft.finetune(store_dir, model_dir, log=lambda *a: None, command=command, cfg=ft.FINETUNE if cfg is None else cfg)
        row.update(written=r.written, holdout_old=round(r.old_rmse, 3), holdout_new=round(r.new_rmse, 3),
                   windows_train=r.n_train, windows_holdout=r.n_holdout)  # fmt: skip
    except ValueError as exc:
        row.update(written=False, error=str(exc))
    return row
