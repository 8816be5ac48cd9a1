"""Train OdoNet on the recorded drives and write models/odonet.onnx, odonet.pt, odonet.json, odonet_loss.png.

    .venv/bin/python tools/odonet_train.py                      # the committed model: the train split, seed 0
    .venv/bin/python tools/odonet_train.py --split all --out /tmp/m   # every drive (none left to score)
    .venv/bin/python tools/odonet_train.py --exclude wid_trial02 --out /tmp/m
    .venv/bin/python tools/odonet_train.py --window 100 --out /tmp/m2s   # a 2 s model (speed.model.window: 100 to run it)
    .venv/bin/python tools/odonet_train.py --dropout 0.2 --ema 0.995 --aug vib_gain=0 --out /tmp/m3   # recipe studies

Without ``--only`` the drives are those of ``--split`` in odonetlab/splits.yaml (default
``train``: the validation and test drives, and gnssimu's last 120 s, are never trained on), the
part of a drive the split gives it included; the card names the split file's sha256 and each
drive's vehicle. The card records the drives (with the sha256 of their files), the compensation used for each,
the training configuration, the validation RMSE, the ONNX sha256, parameter count and the
measured per-window cost. Training again with the same seed and the same files reproduces the
validation RMSE within the card's ``validation.repro_tolerance_mps`` (tests/speed/test_training_repro.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path


from odonetlab.training import pipeline
from odonetlab.training.train import AugSpec, TrainConfig, train


def _aug_overrides(items: list[str]) -> AugSpec:
    """``FIELD=VALUE`` pairs applied to the default augmentations (values of the field's type)."""
    base = pipeline.DEFAULT_TRAIN.aug
    types = {f.name: type(getattr(base, f.name)) for f in dataclasses.fields(AugSpec)}
    changes: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in types:
            raise ValueError(f"{item!r}: expected FIELD=VALUE with FIELD one of {', '.join(types)}")
        if types[key] is bool:
            if text not in ("true", "false"):
                raise ValueError(f"{item!r}: {key} is true or false")
            changes[key] = text == "true"
        else:
            try:
                changes[key] = types[key](text)
            except ValueError:
                raise ValueError(f"{item!r}: {key} takes a number") from None
    return dataclasses.replace(base, **changes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=Path, default=pipeline.DEFAULT_DRIVES, help="folder of drive folders")
    ap.add_argument("--out", type=Path, default=pipeline.REPO / "models", help="output folder")
    ap.add_argument("--split", default="train", choices=("train", "validation", "test", "all"),
                    help="the drives of this role in odonetlab/splits.yaml (all: every drive folder, whole)")
    ap.add_argument("--only", nargs="*", default=None, help="train on these drives only, whole (instead of --split)")
    ap.add_argument("--exclude", nargs="*", default=[], help="leave these drives out")
    ap.add_argument("--seed", type=int, default=pipeline.DEFAULT_TRAIN.seed)
    ap.add_argument("--epochs", type=int, default=pipeline.DEFAULT_TRAIN.epochs)
    ap.add_argument("--threads", type=int, default=pipeline.DEFAULT_TRAIN.threads)
    ap.add_argument("--window", type=int, default=pipeline.DEFAULT_TRAIN.arch.window, help="window length in 50 Hz samples")
    ap.add_argument("--dropout", type=float, default=pipeline.DEFAULT_TRAIN.arch.dropout,
                    help="dropout before the first two fully connected layers")
    ap.add_argument("--ema", type=float, default=pipeline.DEFAULT_TRAIN.ema_decay,
                    help="keep a moving average of the weights with this decay per step (0 = off)")
    ap.add_argument("--aug", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="override augmentations of odonetlab.training.train.AugSpec, e.g. --aug vib_gain=0 noise_accel=0.02")
    ap.add_argument("--bias-source", default="auto", choices=("auto", "stationary", "navigator"))
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        arch = dataclasses.replace(pipeline.DEFAULT_TRAIN.arch, window=args.window, dropout=args.dropout)
    except ValueError as exc:
        ap.error(f"--window/--dropout: {exc}")
    try:
        aug = _aug_overrides(args.aug)
    except ValueError as exc:
        ap.error(f"--aug: {exc}")
    try:
        cfg: TrainConfig = dataclasses.replace(pipeline.DEFAULT_TRAIN, seed=args.seed, epochs=args.epochs, threads=args.threads,
                                               arch=arch, ema_decay=args.ema, aug=aug)
    except ValueError as exc:
        ap.error(str(exc))
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    names, spans, splits, role = args.only, {}, None, None
    if args.only is None and args.split != "all":
        names, spans, splits = pipeline.split_training_set(args.drives, args.split)
        role = args.split
    refused: dict[str, str] = {}
    cds = pipeline.clean_all(args.drives, names, bias_source=args.bias_source, log=log, refused=refused if splits else None)
    for n in args.exclude:
        cds.pop(n, None)
    result = train(pipeline.segments(cds, list(cds), spans, length=cfg.arch.window), None, cfg, log=log)
    command = "python tools/odonet_train.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    card = pipeline.write_model(result, cds, args.out, command.strip(), spans=spans, splits=splits, role=role,
                                not_trainable=refused)
    print(
        f"wrote {args.out / 'odonet.onnx'} ({card['param_count']} parameters, {card['cost_per_window']['median_us']} us/window "
        f"median, torch-onnx max diff {card['torch_onnx_max_abs_diff']:.1e}); validation RMSE {card['validation']['rmse_mps']:.3f} m/s "
        f"at epoch {result.best_epoch}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
