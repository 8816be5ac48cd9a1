"""The ``odonetd`` command.

    odonetd demo                          # replay a built-in simulated drive to a virtual CAN bus
    odonetd run --config FILE             # the daemon (systemd: Type=notify)
    odonetd replay LOG [--realtime] [--config FILE] [--out FILE.log | --interface virtual ...] [--labels DIR]
                       [--track FILE.gpx|FILE.csv]
    odonetd check-config FILE             # prints OK, or the one-line error and exits 1
    odonetd status [--metrics FILE]       # the running daemon's health (its metrics file)
    odonetd --version                     # version and the sha256 of the model it would load

Exit codes: 0 success, 1 refused input (config, model, recording), 2 usage, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from odonetd.config import DEFAULT_CONFIG_PATH, Config, default_config, load_config
from odonetd.params import ConfigError


def _setup_logging(level: str) -> None:
    from odonetd.io.journal import make_formatter

    handler = logging.StreamHandler(sys.stderr)
    # under systemd every line carries its priority (<N> prefix) for the journal
    handler.setFormatter(make_formatter("%(levelname)s %(name)s: %(message)s", sys.stderr))
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO), handlers=[handler])


def _load(path: str | None) -> Config:
    return default_config() if path is None else load_config(path)


def cmd_check_config(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file)
        if args.model:
            from odonetd.core import load_model

            load_model(cfg, config_dir=Path(args.file).resolve().parent)
    except Exception as exc:  # ConfigError, ModelError: one line
        print(_one_line(exc), file=sys.stderr)
        return 1
    print(f"OK {args.file}")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from odonetd.health import read_metrics

    path = args.metrics
    if path is None:
        try:
            path = _load(args.config).health.metrics_file if args.config else Config().health.metrics_file
        except ConfigError as exc:
            print(_one_line(exc), file=sys.stderr)
            return 1
    try:
        doc = read_metrics(path)
    except ValueError as exc:
        print(_one_line(exc), file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(doc, indent=1, sort_keys=True))
        return 0
    from odonetd.daemon import format_status

    print(format_status(doc))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(_one_line(exc), file=sys.stderr)
        return 1
    _setup_logging(args.log_level or cfg.logging.level)
    from odonetd.daemon import run_daemon

    return run_daemon(cfg, config_path=Path(args.config))


def cmd_replay(args: argparse.Namespace) -> int:
    try:
        cfg = _load(args.config)
    except ConfigError as exc:
        print(_one_line(exc), file=sys.stderr)
        return 1
    _setup_logging(args.log_level or "warning")
    from odonetd.io.replay import ReplayError, replay_to_output

    try:
        summary = replay_to_output(
            cfg,
            args.log,
            realtime=args.realtime,
            out=args.out,
            interface=args.interface,
            channel=args.channel,
            print_frames=args.print,
            config_dir=Path(args.config).resolve().parent if args.config else None,
            labels_dir=Path(args.labels) if args.labels else None,
            track=Path(args.track) if args.track else None,
            track_every_s=args.track_every,
        )
    except (ReplayError, ConfigError, FileNotFoundError) as exc:
        print(_one_line(exc), file=sys.stderr)
        return 1
    print(summary)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level or "warning")
    from odonetd.io.demo import run_demo

    try:
        return run_demo(scenario=args.scenario, every_s=args.every, realtime=args.realtime)
    except Exception as exc:
        print(f"odonetd demo: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.split())


class _VersionAction(argparse.Action):
    """``--version``: the package version and the sha256 of the model it would load, exit 0."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, default: object = argparse.SUPPRESS,
                 help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        from odonetd.about import version_text

        print(version_text())
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="odonetd", description="Virtual wheel speed from IMU + GNSS onto CAN.")
    ap.add_argument("--version", action=_VersionAction, help="print the version and the model's sha256, and exit")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="replay a simulated drive through the real pipeline onto a virtual CAN bus")
    p.add_argument("--scenario", default="demo", help="built-in drive to use (default: demo)")
    p.add_argument("--every", type=float, default=2.0, metavar="S", help="print one line every S seconds of drive")
    p.add_argument("--realtime", action="store_true", help="replay at real time instead of as fast as possible")
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("run", help="run the daemon")
    p.add_argument("--config", default=str(DEFAULT_CONFIG_PATH), help=f"config file (default {DEFAULT_CONFIG_PATH})")
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"], help="override logging.level")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("replay", help="feed a recording through the processing core")
    p.add_argument("log", help="a recording file (.orec) or a folder of them")
    p.add_argument("--config", help="config file (default: built-in defaults)")
    p.add_argument("--realtime", action="store_true", help="pace the replay at the recorded receive times")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--out", help="write the frames to this candump .log file")
    g.add_argument("--interface", choices=["socketcan", "virtual"], help="send the frames on this python-can bus")
    p.add_argument("--channel", default=None, help="CAN channel for --interface (default: output.channel)")
    p.add_argument("--print", action="store_true", help="print every decoded speed frame")
    p.add_argument("--labels", metavar="DIR",
                   help="also store the labelled samples (GNSS-aided filter speed) in a label store in DIR, "
                   "for tools/odonet_finetune.py --store DIR")
    p.add_argument("--track", metavar="FILE", help="write the fused trajectory (position, time, speed) as GPX 1.1, "
                   "or as CSV when FILE ends in .csv")
    p.add_argument("--track-every", type=float, default=0.2, metavar="S",
                   help="one track point every S seconds of drive (default 0.2; 0: every IMU sample)")
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("check-config", help="validate a config file: prints OK or the error (exit 1)")
    p.add_argument("file")
    p.add_argument("--model", action="store_true", help="also load and check the model files it names")
    p.set_defaults(func=cmd_check_config)

    p = sub.add_parser("status", help="show the running daemon's health")
    p.add_argument("--metrics", help="metrics file (default: health.metrics_file of --config or the default)")
    p.add_argument("--config", help="config file naming the metrics file")
    p.add_argument("--json", action="store_true", help="print the raw JSON")
    p.set_defaults(func=cmd_status)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
