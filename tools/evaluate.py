#!/usr/bin/env python3
"""Evaluate odonetd on recorded drives through the daemon's own processing core.

    python tools/evaluate.py speed DRIVE_DIR... [--model models/odonet.onnx] [--json] [--plots DIR]
    python tools/evaluate.py outages DRIVE_DIR... --outage-s 60 --period-s 180 --offsets-s 60,120,180
                                                  [--model ...] [--json] [--plots DIR]
    ... [--model-per-drive DIR [--model-prefix lodo-]]   (either command)

``speed``: the network's raw and filtered speed and the speed put on CAN (all GNSS used) against
the drive's reference speed: RMSE, MAE, the paper's speed bins, zero-velocity confusion.
``outages``: GNSS removed for ``--outage-s`` every ``--period-s`` from ``offset`` after the first
fix (one sequence per offset), three aiding modes (nhc, pseudo_odo, ref_odo); the maximum
horizontal error at the antenna per outage, its RMS over outages, the share of the distance, the
bus speed error in the outages and the reduction against NHC only.

``--model-per-drive DIR``: on a drive named NAME use ``DIR/<prefix>NAME/odonet.onnx`` (card beside
it) where that file exists, e.g. a leave-one-drive-out model that never saw the drive; the other
drives use ``--model`` (said on stderr and in the output: ``models`` in the JSON, one line in the
table). Every run starts as a new box from nothing (the default configuration, the mounting found
while driving) unless ``--installation calibrated`` (the mounting of a calibration drive on the same
drive, :func:`odonetlab.evaluation.runner.calibrated_installation`) or ``offline`` (the offline
estimator's) is asked for. ``speed`` also scores the bus speed after each drive's first minute and the
share of its valid frames flagged GNSS-aided, and gives the times the box was levelled, headed and
its mounting coarse and fine. ``outages
--box-state learned``: each run starts from what the core saved after a first run of the same mode
with the same fixes (a box that has driven the car before) instead of nothing. ``outages
--diagnose``: per outage, the network's speed error, the odometer scale/offset entering it and the
bus speed error (:mod:`odonetlab.evaluation.diagnosis`).

A DRIVE_DIR is a drive folder (imu.csv, gnss.csv, speed_ref.csv, meta.yaml) or a folder of them.
Progress goes to stderr; the result (a table, or one JSON object with --json) to stdout.
Exit codes: 0 done, 2 bad arguments, a folder that is not a drive or a model that is refused
(one line on stderr), 1 the evaluation failed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

from odonetd.data.drive import Drive, DriveError, find_drives, load_drive
from odonetlab.evaluation.tables import jsonable
from odonetlab.splits import SplitError, select_split

DEFAULT_MODEL = Path("models/odonet.onnx")
CLEAN_RTK = "clean-rtk"  # --pool: the drives with clean RTK (odonetlab/evaluation/gnss_quality.py)


def _one_line(exc: BaseException) -> str:
    return " ".join((str(exc).strip() or type(exc).__name__).split())


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _offsets(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of seconds") from None
    if not vals:
        raise argparse.ArgumentTypeError("need at least one offset")
    return vals


def _modes(text: str) -> tuple[str, ...]:
    from odonetlab.evaluation.runner import MODES

    vals = tuple(v.strip() for v in text.split(",") if v.strip())
    bad = [v for v in vals if v not in MODES]
    if bad or not vals:
        raise argparse.ArgumentTypeError(f"{text!r}: modes are {', '.join(MODES)}")
    return vals


def load_drives(paths: list[str]) -> list[Drive]:
    """Every DRIVE_DIR (or every drive inside a folder of drives), validated before anything runs."""
    drives: list[Drive] = []
    for p in paths:
        path = Path(p)
        if path.is_dir() and not (path / "imu.csv").exists():
            inner = find_drives(path)
            if inner:
                drives.extend(load_drive(d) for d in inner)
                continue
        drives.append(load_drive(path))
    names = [d.name for d in drives]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise DriveError(f"drive name(s) given twice: {', '.join(dup)}")
    return drives


def _overrides(args: argparse.Namespace) -> dict | None:
    """The --config file as a mapping, checked by the daemon's own config loader (ConfigError)."""
    if not args.config:
        return None
    from odonetd.config import config_from_mapping, parse_yaml
    from odonetd.params import ConfigError

    path = Path(args.config)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: config file cannot be read: {exc.strerror or exc}") from None
    data = parse_yaml(text, str(path)) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: is not a mapping of config sections")
    config_from_mapping(data, source=str(path))  # refuse unknown keys and bad values now
    return data


def _model_path(args: argparse.Namespace) -> Path:
    p = Path(args.model)
    if not p.is_absolute() and not p.exists() and (REPO / p).exists():
        p = REPO / p
    return p


def _per_drive(args: argparse.Namespace, drives: list[Drive], load: bool = True) -> tuple[dict | None, dict | None]:
    """(drive name -> model path, the ``models`` block of the output) for --model-per-drive; (None,
    None) without it. Every model that will be used is loaded now (refused before minutes of work)."""
    from odonetlab.evaluation.runner import load_model_for, per_drive_models

    overrides = _overrides(args) if load else None  # the model contract of --config (speed.model)
    if not args.model_per_drive:
        if load:
            load_model_for(_model_path(args), overrides)
        return None, None
    chosen = per_drive_models([d.name for d in drives], Path(args.model_per_drive), _model_path(args), args.model_prefix)
    block = {}
    for name, (path, source) in chosen.items():
        if load:
            load_model_for(path, overrides)
        block[name] = {"path": str(path), "source": source}
        _progress(f"{name}: model {path} ({'per-drive' if source == 'per-drive' else 'default: no ' + args.model_prefix + name + ' in ' + args.model_per_drive})")
    return {n: p for n, (p, _) in chosen.items()}, {"per_drive_dir": args.model_per_drive, "prefix": args.model_prefix,
                                                    "default": str(_model_path(args)), "drives": block}  # fmt: skip


def _models_line(models: dict) -> str:
    per = sorted(n for n, m in models["drives"].items() if m["source"] == "per-drive")
    dflt = sorted(n for n, m in models["drives"].items() if m["source"] != "per-drive")
    return (f"models: per-drive ({models['per_drive_dir']}/{models['prefix']}NAME) on {', '.join(per) or 'none'}; "
            f"default {models['default']} on {', '.join(dflt) or 'none'}")  # fmt: skip


def cmd_speed(args: argparse.Namespace, drives: list[Drive]) -> int:
    from odonetlab.evaluation.experiments import speed_experiment

    t0 = time.perf_counter()
    model_for, models = _per_drive(args, drives)  # refuse a bad model before minutes of work
    pool = args.pool_drives
    res = speed_experiment(drives, model_path=_model_path(args), progress=_progress, overrides=_overrides(args),
                           model_for=model_for, installation=args.installation, score_within=args.score_within)  # fmt: skip
    res.doc["command"] = " ".join(["tools/evaluate.py", *sys.argv[1:]])
    if pool:
        from odonetlab.evaluation.experiments import speed_block

        res.doc["pooled"] = {"patterns": list(args.pool), "drives": pool,
                             **speed_block([s for s in res.series if s.name in pool])}  # fmt: skip
    if args.split:
        from odonetlab.splits import load_splits

        res.doc["split"] = {"role": args.split, "splits_sha256": load_splits().sha256}
    if models is not None:
        res.doc["models"] = models
    if args.plots:
        from odonetlab.evaluation.plots import speed_figures

        for p in speed_figures(res.series, Path(args.plots), res.doc):
            _progress(f"wrote {p}")
    if args.json:
        print(json.dumps(jsonable(res.doc), indent=1, allow_nan=False))
    else:
        from odonetlab.evaluation.tables import speed_table

        print(speed_table(res.doc))
        if models is not None:
            print(_models_line(models))
    _progress(f"speed evaluation of {len(drives)} drive(s) took {time.perf_counter() - t0:.1f} s")
    return 0


def pool_drives(patterns: list[str], drives: list[Drive]) -> list[str]:
    """``--pool``: ``clean-rtk`` names the drives whose GNSS is clean RTK
    (:mod:`odonetlab.evaluation.gnss_quality`), the other patterns match names (:func:`pool_names`)."""
    from odonetlab.evaluation.gnss_quality import clean_rtk_drives

    names = [d.name for d in drives]
    picked = set(clean_rtk_drives(drives)) if CLEAN_RTK in patterns else set()
    rest = [p for p in patterns if p != CLEAN_RTK]
    if CLEAN_RTK in patterns and not picked:
        raise ValueError(f"--pool {CLEAN_RTK}: none of the {len(names)} drive(s) to score has clean RTK")
    picked |= set(pool_names(rest, names)) if rest else set()
    return [n for n in names if n in picked]


def pool_names(patterns: list[str], names: list[str]) -> list[str]:
    """The drives of ``--pool``: those whose names match one of ``patterns`` (shell wildcards);
    a pattern that matches none of the drives to score is refused before the work starts."""
    import fnmatch

    for p in patterns:
        if not any(fnmatch.fnmatchcase(n, p) for n in names):
            raise ValueError(f"--pool {p!r} matches none of the {len(names)} drive(s) to score")
    return [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in patterns)]


def cmd_outages(args: argparse.Namespace, drives: list[Drive]) -> int:
    from odonetlab.evaluation.experiments import outage_experiment
    from odonetlab.evaluation.runner import MODES

    t0 = time.perf_counter()
    modes = args.modes or MODES
    model_for, models = _per_drive(args, drives, load="pseudo_odo" in modes)  # refuse a bad model now
    res = outage_experiment(
        drives, args.outage_s, args.period_s, args.offsets_s, model_path=_model_path(args), modes=modes, progress=_progress,
        overrides=_overrides(args), model_for=model_for, installation=args.installation, box_state=args.box_state,
    )
    res.doc["command"] = " ".join(["tools/evaluate.py", *sys.argv[1:]])
    if args.split:
        from odonetlab.splits import load_splits

        res.doc["split"] = {"role": args.split, "splits_sha256": load_splits().sha256}
    if models is not None:
        res.doc["models"] = models
    diag = None
    if args.diagnose and "pseudo_odo" in modes:
        from odonetlab.evaluation.diagnosis import outage_diagnosis

        diag = outage_diagnosis(res, drives, "pseudo_odo")
        res.doc["diagnosis"] = diag
    if args.plots:
        from odonetlab.evaluation.plots import outage_figures

        for p in outage_figures(res, Path(args.plots)):
            _progress(f"wrote {p}")
    if args.json:
        print(json.dumps(jsonable(res.doc), indent=1, allow_nan=False))
    else:
        from odonetlab.evaluation.tables import outage_table

        print(outage_table(res.doc))
        if models is not None:
            print(_models_line(models))
        if diag is not None:
            from odonetlab.evaluation.diagnosis import diagnosis_table

            print("\npseudo_odo per outage: network / calibrated-network / bus speed error (bias m/s, integral m), "
                  "odometer scale/offset entering, standstill s (false: reference > 0.3 m/s)")
            print(diagnosis_table(diag))
    _progress(f"outage evaluation of {len(drives)} drive(s) took {time.perf_counter() - t0:.1f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from odonetlab.evaluation.experiments import BOX_STATES, INSTALLATIONS

    ap = argparse.ArgumentParser(prog="evaluate.py", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("drives", nargs="+", metavar="DRIVE_DIR", help="drive folder(s), or a folder of drive folders")
        p.add_argument("--model", default=str(DEFAULT_MODEL), help=f"OdoNet ONNX file (default {DEFAULT_MODEL}; its card beside it)")
        p.add_argument("--model-per-drive", metavar="DIR", help="on drive NAME use DIR/<prefix>NAME/odonet.onnx where it "
                       "exists (e.g. leave-one-drive-out models), --model elsewhere")  # fmt: skip
        p.add_argument("--model-prefix", default="lodo-", help="folder name prefix for --model-per-drive (default lodo-)")
        p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
        p.add_argument("--plots", metavar="DIR", help="also write PNG figures into DIR")
        p.add_argument("--installation", choices=INSTALLATIONS, default="new",
                       help="what each run's box knows: 'new' (default), nothing: the default configuration, mounting "
                       "found while driving, lever arms zero, default IMU noise; 'calibrated' assumes an installer who "
                       "measured the lever arms and drove the car once: the navigator's mounting at the end of a first "
                       "nhc replay of the same drive with the run's fixes, and the IMU noise measured on that drive; "
                       "'offline' the same with the offline estimator's mounting from the whole drive")
        p.add_argument("--split", choices=("train", "validation", "test"), default=None,
                       help="score only the drives of this role in odonetlab/splits.yaml (a part of a drive: scored "
                       "within it, the drive replayed from its start); choose on validation, report on test")
        p.add_argument("--verbose", action="store_true", help="also show the core's log lines (state changes)")
        p.add_argument("--config", metavar="YAML", help="daemon config (partial) applied over the defaults and each "
                       "drive's installation (mounting, lever arms), e.g. to evaluate other nav settings")  # fmt: skip

    p = sub.add_parser("speed", help="speed errors against the reference speed (all GNSS used)")
    common(p)
    p.add_argument("--pool", nargs="+", metavar="NAME", default=None,
                   help="also the figures pooled over the drives matching these names or shell wildcards; "
                   f"{CLEAN_RTK!r}: the drives whose fixes are all RTK fixed and do not jump "
                   "(odonetlab/evaluation/gnss_quality.py)")  # fmt: skip
    p.set_defaults(func=cmd_speed)
    p = sub.add_parser("outages", help="position error in mimic GNSS outages, three aiding modes")
    common(p)
    p.add_argument("--outage-s", type=float, default=60.0, help="outage duration (default 60 s)")
    p.add_argument("--period-s", type=float, default=180.0, help="time from one outage start to the next (default 180 s)")
    p.add_argument("--offsets-s", type=_offsets, default=[60.0, 120.0, 180.0],
                   help="first outage start after the first fix, one sequence per offset (default 60,120,180)")  # fmt: skip
    p.add_argument("--modes", type=_modes, default=None, help="aiding modes to run (default nhc,pseudo_odo,ref_odo)")
    p.add_argument("--box-state", choices=BOX_STATES, default="fresh",
                   help="'fresh' (default): every run starts with nothing saved (a new box); 'learned': from what the core "
                   "saved after a first run of the same mode with the same fixes (a box that has driven the car before)")
    p.add_argument("--diagnose", action="store_true", help="also the pseudo_odo per-outage speed errors and odometer "
                   "states (odonetlab.evaluation.diagnosis; JSON key diagnosis)")  # fmt: skip
    p.set_defaults(func=cmd_outages)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR, format="  %(name)s: %(message)s", stream=sys.stderr)
    if args.command == "outages":
        from odonetlab.evaluation.schedule import check_schedule_args

        try:
            check_schedule_args(args.outage_s, args.period_s, args.offsets_s)
        except ValueError as exc:
            ap.exit(2, f"evaluate.py outages: {_one_line(exc)}\n")
    try:
        drives, args.score_within, notes = select_split(load_drives(args.drives), args.split, args.command)
    except (DriveError, SplitError) as exc:
        print(f"evaluate.py: {_one_line(exc)}", file=sys.stderr)
        return 2
    for note in notes:
        _progress(f"split: {note}")
    try:
        args.pool_drives = pool_drives(args.pool, drives) if getattr(args, "pool", None) else None
    except ValueError as exc:
        print(f"evaluate.py: {_one_line(exc)}", file=sys.stderr)
        return 2
    from odonetlab.evaluation.runner import EvaluationError
    from odonetd.params import ConfigError

    try:
        _overrides(args)
    except ConfigError as exc:
        print(f"evaluate.py: {_one_line(exc)}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args, drives))
    except DriveError as exc:
        print(f"evaluate.py: {_one_line(exc)}", file=sys.stderr)
        return 2
    except EvaluationError as exc:
        print(f"evaluate.py: {_one_line(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
