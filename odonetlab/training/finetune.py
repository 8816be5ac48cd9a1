"""Fine-tune the shipped OdoNet on a box's own label store (no reference odometer needed).

    .venv/bin/python tools/odonet_finetune.py --store /var/lib/odonetd/labels --models models

Safeguards:
- the store is split in time: the last ``--holdout`` (20 %) is held back (never trained on, not
  used for early stopping); early stopping uses time blocks of the first part;
- the new model is written only if its RMSE on the held-back part (against the store's labels,
  through onnxruntime: the file that would ship) is below the old model's by ``--min-gain``;
- the old files are kept for rollback as ``odonet.prev.onnx/.pt/.json`` (and, once, under
  their sha256 prefix: ``odonet.<sha8>.onnx``); ``--rollback`` restores them;
- the new card records what it was tuned on (chunks and their sha256, samples, time span), the
  base model's sha256 and the held-back figures of both models.
Exit status: 0 written, 3 refused (not better), 2 bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np


from odonetlab.training import export
from odonetlab.training.train import AugSpec, Segment, TrainConfig, train

from odonetd.speed.config import ModelConfig
from odonetd.speed.cleaning import WINDOW_SAMPLES
from odonetlab.speed.dataset import CleanedDrive, Compensation, windows_at
from odonetd.speed.labels import StoreData, load_store
from odonetd.speed.model import ModelError, OdoNetModel, sha256_file

EXIT_WRITTEN, EXIT_BAD_INPUT, EXIT_REFUSED = 0, 2, 3
FINETUNE = TrainConfig(epochs=30, batch=256, lr=3e-4, patience=8, val_block_s=10.0, val_every=5, aug=AugSpec(roll_deg=5.0))


@dataclasses.dataclass
class FinetuneResult:
    written: bool
    old_rmse: float
    new_rmse: float
    n_train: int
    n_holdout: int
    message: str
    card: dict | None = None


def _as_drive(data: StoreData, sel: np.ndarray, name: str) -> CleanedDrive:
    comp = Compensation(np.eye(3), np.zeros(3), np.zeros(3), "label store (compensated on the box)", "label store")
    return CleanedDrive(name, data.t_s[sel], data.x[sel], data.label_mps[sel], data.label_mps[sel], comp)


def split_store(data: StoreData, holdout: float, length: int = WINDOW_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Sample index ranges (train, held-back): the held-back part is the last ``holdout`` of the
    time-ordered samples, one window length apart from the training part."""
    n = len(data)
    cut = int(round(n * (1.0 - holdout)))
    return np.arange(0, max(cut - length, 0)), np.arange(cut, n)


def finetune(
    store: Path,
    models: Path,
    stem: str = "odonet",
    holdout: float = 0.2,
    min_gain: float = 0.0,
    cfg: TrainConfig = FINETUNE,
    freeze_features: bool = False,
    log=print,
    command: str = "",
    data: StoreData | None = None,
) -> FinetuneResult:
    models = Path(models)
    onnx_path, card_path, pt_path = models / f"{stem}.onnx", models / f"{stem}.json", models / f"{stem}.pt"
    old = OdoNetModel.load(onnx_path, card_path, ModelConfig())  # refuses a model that does not match its card
    card = old.info.card
    window = int(card["window"])  # the network's window (samples), checked against ModelConfig by load
    ts = card.get("torch_state") or {}
    if not pt_path.is_file() or sha256_file(pt_path) != ts.get("sha256"):
        raise ModelError(f"{pt_path}: torch weights missing or their sha256 differs from field 'torch_state.sha256' of {card_path}")
    data = data if data is not None else load_store(Path(store))
    for s in data.skipped_files:
        log(f"skipped {s}")
    tr_idx, ho_idx = split_store(data, holdout, window)
    train_cd = _as_drive(data, tr_idx, "store-train")
    ho_cd = _as_drive(data, ho_idx, "store-holdout")
    tr_ends = train_cd.window_ends(length=window)
    ho_ends = ho_cd.window_ends(length=window)
    if len(tr_ends) < 500 or len(ho_ends) < 100:
        raise ValueError(f"{store}: too few windows with labels (train {len(tr_ends)}, held-back {len(ho_ends)}); need 500 and 100")
    ho_w = windows_at(ho_cd.x, ho_ends, window)
    ho_y = ho_cd.speed_label[ho_ends]
    old_rmse = float(np.sqrt(np.mean((old.predict_batch(ho_w) - ho_y) ** 2)))
    log(f"old model on the held-back {len(ho_ends)} windows: RMSE {old_rmse:.3f} m/s")
    base = export.load_state(pt_path)
    cfg = dataclasses.replace(cfg, arch=base.spec)
    res = train([Segment(train_cd, tr_ends)], None, cfg, log=log, init_state=base.state_dict(), freeze_features=freeze_features)
    tmp_dir = models / f".{stem}.new"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    tmp_dir.mkdir()
    new_onnx, new_pt = tmp_dir / f"{stem}.onnx", tmp_dir / f"{stem}.pt"
    export.export_onnx(res.model, new_onnx)
    export.save_state(res.model, new_pt)
    diff = export.check_against_torch(res.model, new_onnx, ho_w[:: max(1, len(ho_w) // 200)])
    new_card = dict(card)
    new_card.update(export.base_card(res.model, new_onnx, new_pt))
    new_card["torch_onnx_max_abs_diff"] = diff
    new_card.pop("history", None)
    new_card["base_model"] = {"onnx_sha256": card["onnx_sha256"], "created_utc": card.get("created_utc")}
    new_card["history"] = list(card.get("history", [])) + [{"onnx_sha256": card["onnx_sha256"], "tuned_on": card.get("tuned_on")}]
    new_card["tuned_on"] = {
        "command": command,
        "store": str(store),
        "chunks": [{"file": p.name, "sha256": sha256_file(p)} for p in data.files],
        "samples": int(len(data)),
        "t_span_s": [float(data.t_s[0]), float(data.t_s[-1])] if len(data) else None,
        "label": "navigation filter forward speed (GNSS-aided) from the store",
        "windows_train": res.n_train,
        "windows_val": res.n_val,
        "windows_holdout": int(len(ho_ends)),
        "holdout": f"last {holdout:.0%} of the store's samples (time-contiguous)",
        "freeze_features": freeze_features,
        "config": cfg.to_dict(),
    }
    tmp_card = tmp_dir / f"{stem}.json"
    export.write_card(new_card, tmp_card)
    new = OdoNetModel.load(new_onnx, tmp_card, ModelConfig())
    new_rmse = float(np.sqrt(np.mean((new.predict_batch(ho_w) - ho_y) ** 2)))
    new_card["tuned_on"]["holdout_rmse_mps"] = {"old": round(old_rmse, 4), "new": round(new_rmse, 4)}
    export.write_card(new_card, tmp_card)
    log(f"new model on the held-back windows: RMSE {new_rmse:.3f} m/s (old {old_rmse:.3f})")
    if not new_rmse < old_rmse - min_gain:
        shutil.rmtree(tmp_dir)
        msg = f"refused: the new model is not better on the held-back part ({new_rmse:.3f} vs {old_rmse:.3f} m/s, min gain {min_gain})"
        log(msg)
        return FinetuneResult(False, old_rmse, new_rmse, res.n_train, len(ho_ends), msg)
    # keep the old model for rollback, then move the new one in place
    sha8 = card["onnx_sha256"][:8]
    for suffix, src in ((".onnx", onnx_path), (".pt", pt_path), (".json", card_path)):
        shutil.copy2(src, models / f"{stem}.prev{suffix}")
        versioned = models / f"{stem}.{sha8}{suffix}"
        if not versioned.exists():
            shutil.copy2(src, versioned)
    for suffix in (".onnx", ".pt", ".json"):
        (tmp_dir / f"{stem}{suffix}").replace(models / f"{stem}{suffix}")
    tmp_dir.rmdir()
    msg = f"written {onnx_path} (held-back RMSE {new_rmse:.3f} < {old_rmse:.3f} m/s); old model kept as {stem}.prev.*"
    log(msg)
    return FinetuneResult(True, old_rmse, new_rmse, res.n_train, len(ho_ends), msg, new_card)


def rollback(models: Path, stem: str = "odonet") -> str:
    models = Path(models)
    prev = [models / f"{stem}.prev{s}" for s in (".onnx", ".pt", ".json")]
    missing = [str(p) for p in prev if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"nothing to roll back to: {', '.join(missing)} missing")
    OdoNetModel.load(prev[0], prev[2], ModelConfig())  # the previous model must itself be valid
    for s, p in zip((".onnx", ".pt", ".json"), prev):
        shutil.copy2(p, models / f"{stem}{s}")
    return f"restored {stem}.prev.* as {stem}.*"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", type=Path, help="label store folder (LabelStoreConfig.directory)")
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[2] / "models")
    ap.add_argument("--holdout", type=float, default=0.2)
    ap.add_argument("--min-gain", type=float, default=0.0, help="required RMSE improvement on the held-back part, m/s")
    ap.add_argument("--epochs", type=int, default=FINETUNE.epochs)
    ap.add_argument("--lr", type=float, default=FINETUNE.lr)
    ap.add_argument("--seed", type=int, default=FINETUNE.seed)
    ap.add_argument("--freeze-features", action="store_true", help="tune the fully connected layers only")
    ap.add_argument("--rollback", action="store_true", help="restore the previous model and exit")
    args = ap.parse_args(argv)
    try:
        if args.rollback:
            print(rollback(args.models))
            return 0
        if args.store is None:
            ap.error("--store is required")
        cfg = dataclasses.replace(FINETUNE, epochs=args.epochs, lr=args.lr, seed=args.seed)
        cmd = "python tools/odonet_finetune.py " + " ".join(argv if argv is not None else sys.argv[1:])
        r = finetune(args.store, args.models, holdout=args.holdout, min_gain=args.min_gain, cfg=cfg,
                     freeze_features=args.freeze_features, command=cmd, log=lambda *a: print(*a, flush=True))
    except (ModelError, ValueError, FileNotFoundError) as exc:
        print(f"odonet_finetune: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(json.dumps({"written": r.written, "old_holdout_rmse": r.old_rmse, "new_holdout_rmse": r.new_rmse,
                      "windows_train": r.n_train, "windows_holdout": r.n_holdout}))
    return EXIT_WRITTEN if r.written else EXIT_REFUSED


if __name__ == "__main__":
    raise SystemExit(main())
