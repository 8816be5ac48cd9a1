"""The command line shared by the studies' launchers: the output folder's check, progress, errors."""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from odonetlab.training import pipeline

ProgressFn = Callable[[str], None]


def study_parser(prog: str, description: str, out_help: str) -> argparse.ArgumentParser:
    """A study's parser with the options every study takes: --out, --drives, --seeds, --threads, --quiet."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--out", type=Path, required=True, help=out_help)
    ap.add_argument("--drives", type=Path, default=pipeline.DEFAULT_DRIVES, help="folder of drive folders")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return ap


def output_dir(ap: argparse.ArgumentParser, out: Path) -> Path:
    """``--out`` resolved; an error of ``ap`` under ``models/`` (that folder holds the shipped model)."""
    resolved = out.resolve()
    models = pipeline.REPO / "models"
    if resolved == models or models in resolved.parents:
        ap.error(f"--out {out}: not under {models} (that folder holds the shipped model)")
    return resolved


def run_main(tool: str, argv: list[str] | None, quiet: bool, run: Callable[[str, ProgressFn], Mapping[str, Any]],
             table: Callable[[Mapping[str, Any]], str], errors: tuple[type[Exception], ...]) -> int:  # fmt: skip
    """``run(command, log)`` with progress on stderr (none when ``quiet``), then ``table`` of its
    report on stdout: 0; one of ``errors`` (or a splits or drive error) printed: 2."""
    from odonetd.data.drive import DriveError
    from odonetlab.splits import SplitError

    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)  # the core's state-change lines only with errors
    log: ProgressFn = (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    command = f"python tools/{tool} " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    try:
        report = run(command.strip(), log)
    except (*errors, SplitError, DriveError) as exc:
        print(f"{tool}: {exc}", file=sys.stderr)
        return 2
    print(table(report), end="")
    return 0
