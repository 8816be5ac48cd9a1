"""Glue shared by the OdoNet tools: cleaning drives, training on them, scoring, writing a model."""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from odonetd.data.drive import Drive, find_drives, load_drive
from odonetlab.speed import metrics
from odonetd.speed.config import SpeedConfig
from odonetd.speed.cleaning import SAMPLE_RATE_HZ, WINDOW_SAMPLES
from odonetlab.speed.dataset import CleanedDrive, clean_drive, windows_at
from odonetd.speed.postfilter import filter_series

from . import export

if TYPE_CHECKING:
    from odonetlab.splits import Splits
from .postfilters import FILTERS, make_study_postfilter, zero_velocity_from
from .train import Segment, TrainConfig, TrainResult, _Pool, predict_pool, save_loss_curve, train

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DRIVES = REPO.parent / "shared" / "data" / "drives"

# The committed model's training recipe (tools/odonet_train.py defaults to it).
DEFAULT_TRAIN = TrainConfig()


def clean_drives(drives: Iterable[tuple[str, Drive]], bias_source: str = "auto", log=print,
                 refused: dict[str, str] | None = None) -> dict[str, CleanedDrive]:
    """The (name, drive) pairs cleaned for training (:func:`clean_drive`). With ``refused`` a dict,
    a drive the offline cleaning cannot use (no mounting without 20 s of moving GNSS, say) is
    recorded there with the reason and left out; otherwise its error stops the run."""
    out = {}
    for name, drive in drives:
        try:
            out[name] = clean_drive(drive, bias_source=bias_source)
        except ValueError as exc:
            if refused is None:
                raise
            refused[name] = " ".join(str(exc).split())
            log(f"{name}: not used for training: {refused[name]}")
            continue
        log(f"cleaned {name}: {len(out[name])} samples at 50 Hz, {out[name].compensation.describe()}")
    return out


def clean_all(root: Path = DEFAULT_DRIVES, names: list[str] | None = None, bias_source: str = "auto", log=print,
              refused: dict[str, str] | None = None) -> dict[str, CleanedDrive]:
    """The named drives (all under ``root`` for None) loaded and cleaned (:func:`clean_drives`),
    one at a time."""
    paths = [p for p in find_drives(root) if names is None or p.name in names]
    out = clean_drives(((p.name, load_drive(p)) for p in paths), bias_source=bias_source, log=log, refused=refused)
    if not out:
        raise SystemExit(f"no drive folders under {root}")
    return out


def split_training_set(root: Path, role: str = "train") -> tuple[list[str], dict[str, tuple[float, float]], Splits]:
    """The drives of ``role`` in odonetlab/splits.yaml found under ``root``, the span (the drive's own
    time) of each that is only partly in the role (gnssimu's time split), and the splits read.

    A drive of the role that is not under ``root`` is refused: a model trained without it would
    carry a card that names the split as if it had seen all of it."""
    from odonetlab.splits import load_splits

    splits = load_splits()
    present = {p.name: p for p in find_drives(root)}
    entries = splits.role(role)
    missing = sorted(e.drive for e in entries if e.drive not in present)
    if missing:
        raise SystemExit(f"{root}: {role} drives of {splits.path} not found: {', '.join(missing)}")
    names = list(dict.fromkeys(e.drive for e in entries))
    spans = {e.drive: e.time_range(float(load_drive(present[e.drive]).imu.t_s[-1])) for e in entries if not e.whole}
    return names, spans, splits


def tail_range(cd: CleanedDrive, tail_s: float, window: int = WINDOW_SAMPLES) -> tuple[tuple[float, float], tuple[float, float]]:
    """(train range, test range) of a drive's end split: its last ``tail_s`` seconds for the test,
    the rest up to one ``window`` (samples) before them for training (no window spans both)."""
    cut = float(cd.t_s[-1]) - tail_s
    return (-np.inf, cut - window / SAMPLE_RATE_HZ), (cut, np.inf)


def segments(
    cds: dict[str, CleanedDrive], names, t_range: dict[str, tuple[float, float]] | None = None, length: int = WINDOW_SAMPLES
) -> list[Segment]:
    """The windows of ``length`` samples (the network's window) of each named drive, within its ``t_range``."""
    return [Segment(cds[n], cds[n].window_ends(length=length, t_range=(t_range or {}).get(n))) for n in names]


@dataclasses.dataclass
class Scored:
    name: str
    t_s: np.ndarray
    raw: np.ndarray
    filtered: dict[str, np.ndarray]
    zero: dict[str, np.ndarray]
    truth: np.ndarray  # speed_ref.csv at the output times
    truth_clean: np.ndarray  # the cleaned reference (training label)
    f_forward: np.ndarray | None = None  # forward specific force at the output times (kalman_imu input)

    def save(self, path: Path) -> None:
        np.savez(path, t_s=self.t_s, raw=self.raw, truth=self.truth, truth_clean=self.truth_clean,
                 f_forward=self.f_forward if self.f_forward is not None else np.zeros(0))


def predict_drive(predict, cd: CleanedDrive, t_range: tuple[float, float] | None = None, speed_cfg: SpeedConfig = SpeedConfig()) -> Scored:
    """Raw, filtered (every filter) speeds and zero-velocity flags of one drive.

    ``predict`` maps (M, WINDOW_SAMPLES, 6) windows to speeds (an onnxruntime model's ``predict_batch`` or a
    torch model). Filters run causally from the first window of the scored span.
    """
    ends = cd.window_ends(t_range=t_range)
    raw = predict(windows_at(cd.x, ends))
    fx = cd.x[ends, 3].astype(float)
    filt, zero = {}, {}
    for k in FILTERS:
        filt[k] = filter_series(make_study_postfilter(k, speed_cfg), raw, fx)
        zero[k] = zero_velocity_from(raw, filt[k], "filtered", speed_cfg.zero_velocity_mps)
    return Scored(cd.name, cd.t_s[ends], raw, filt, zero, cd.speed_ref_raw[ends], cd.speed_label[ends], fx)


def torch_predictor(model):
    import torch

    def f(w: np.ndarray) -> np.ndarray:
        model.eval()
        with torch.no_grad():
            out = []
            for i in range(0, len(w), 8192):
                out.append(model(torch.from_numpy(w[i : i + 8192])).reshape(-1).numpy())
        return np.maximum(np.concatenate(out), 0.0) * 30.0

    return f


def zero_flags(s: Scored, filt: str, zv_from: str, speed_cfg: SpeedConfig = SpeedConfig()) -> np.ndarray:
    """The standstill flag with the ``filt`` output as the filtered speed and ``zv_from`` as the source
    (``filtered`` is the daemon's, :func:`odonetd.speed.postfilter.zero_velocity_flag`)."""
    return zero_velocity_from(s.raw, s.filtered[filt], zv_from, speed_cfg.zero_velocity_mps)


def report(s: Scored, filt: str, zv_from: str, truth: str = "ref") -> dict:
    t = s.truth if truth == "ref" else s.truth_clean
    zflag = zero_flags(s, filt, zv_from)
    return metrics.speed_report(s.raw, s.filtered[filt], zflag, t)


def pool_scored(items: list[Scored], name: str = "overall") -> Scored:
    cat = np.concatenate
    return Scored(
        name,
        cat([s.t_s for s in items]),
        cat([s.raw for s in items]),
        {k: cat([s.filtered[k] for s in items]) for k in FILTERS},
        {k: cat([s.zero[k] for s in items]) for k in FILTERS},
        cat([s.truth for s in items]),
        cat([s.truth_clean for s in items]),
        cat([s.f_forward for s in items]) if all(s.f_forward is not None for s in items) else None,
    )


def span_to_card(span: tuple[float, float] | None) -> list[float | None] | None:
    """A drive's trained span for the card (JSON): None for the whole drive, an open end as None."""
    return None if span is None else [float(x) if np.isfinite(x) else None for x in span]


def span_from_card(raw: list[float | None] | None) -> tuple[float, float] | None:
    """The inverse of :func:`span_to_card`."""
    if raw is None:
        return None
    lo, hi = raw
    return (-np.inf if lo is None else float(lo), np.inf if hi is None else float(hi))


def write_model(result: TrainResult, cds: dict[str, CleanedDrive], out_dir: Path, command: str, extra: dict | None = None,
                stem: str = "odonet", spans: dict[str, tuple[float, float]] | None = None, splits=None, role: str | None = None,
                not_trainable: dict[str, str] | None = None) -> dict:
    """Export ``result.model`` as ``stem.onnx`` + ``stem.pt`` + ``stem.json`` (+ loss curve) in ``out_dir``.

    With ``splits`` (odonetlab.splits.Splits) the card names the split file by its sha256 and the
    ``role`` trained on, lists each drive's vehicle and the role's drives the cleaning refused
    (``not_trainable``, name -> reason); ``spans`` the part of a drive trained on."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    onnx_path, pt_path, card_path = out_dir / f"{stem}.onnx", out_dir / f"{stem}.pt", out_dir / f"{stem}.json"
    export.export_onnx(result.model, onnx_path)
    export.save_state(result.model, pt_path)
    L = result.model.spec.window
    some = np.concatenate([windows_at(cd.x, cd.window_ends(length=L, stride=97), L) for cd in cds.values()])
    diff = export.check_against_torch(result.model, onnx_path, some)
    if diff > 1e-4:
        raise SystemExit(f"{onnx_path}: onnxruntime and torch differ by {diff:.2e} (> 1e-4)")
    curve = out_dir / f"{stem}_loss.png"
    save_loss_curve(result.history, curve)
    card = export.base_card(result.model, onnx_path, pt_path)
    card["cost_per_window"] = export.measure_cost(onnx_path)
    card["torch_onnx_max_abs_diff"] = diff
    card["training"] = {
        "command": command,
        "seed": result.config.seed,
        "config": result.config.to_dict(),
        "drives": [
            {"name": n, **({"vehicle": splits.vehicle_of(n)} if splits is not None else {}), "files_sha256": cd.file_sha256,
             "samples_50hz": len(cd), "span_s": span_to_card((spans or {}).get(n)), "compensation": cd.compensation.describe()}
            for n, cd in cds.items()
        ],
        "windows_train": result.n_train,
        "windows_val": result.n_val,
        "epochs_run": len(result.history),
        "best_epoch": result.best_epoch,
        "seconds": round(result.seconds, 1),
        "loss_curve": curve.name,
        "label": "odonetlab.speed.dataset.label_speed: 3D GNSS speed robust to position jumps (receiver velocity "
        "where published, else a line fit to the positions after dropping fixes implying > 8 m/s^2), Hampel "
        "3 sigma over +-1 s, accelerations > 4 m/s^2 rejected; interpolated to the window end; none within 0.6 s "
        "of no valid velocity",
    }
    card["validation"] = {
        "split": f"time blocks of {result.config.val_block_s:g} s, every {result.config.val_every}th block of each drive "
        "(windows overlapping them dropped from training)",
        "rmse_mps": round(result.best_val_rmse, 4),
        "repro_tolerance_mps": 0.02,
    }
    if splits is not None:
        by_vehicle: dict[str, list[str]] = {}
        for n in cds:
            by_vehicle.setdefault(splits.vehicle_of(n), []).append(n)
        card["training"]["splits"] = {"file": splits.path.name, "sha256": splits.sha256, "role": role,
                                      "drives_by_vehicle": by_vehicle, "not_trainable": dict(not_trainable or {})}  # fmt: skip
    card["tuned_on"] = None
    if extra:
        card.update(extra)
    export.write_card(card, card_path)
    return card


def dump(obj, path: Path | None) -> None:
    text = json.dumps(obj, indent=2)
    if path is None:
        sys.stdout.write(text + "\n")
    else:
        Path(path).write_text(text + "\n")
