"""Health: counters for every error class, states logged once per change, a JSON metrics file.

Counters are plain monotonically increasing integers keyed by a dotted name
(``imu.bad_checksum``, ``gnss.gated``, ``can.send_failed``, ``timing.overrun``...). States are
short strings (``imu_port: open``, ``time: synced``); :meth:`Health.set_state` logs one line
when a state changes and never per sample. :func:`write_metrics` writes a snapshot atomically
(``odonetd status`` reads it back with :func:`read_metrics`).
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any, Mapping

from odonetd.persist import atomic_write_bytes

METRICS_FORMAT = "odonetd-metrics"

log = logging.getLogger("odonetd.health")


class Health:
    """Counters and states of one daemon (or one replay)."""

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self.counters: Counter[str] = Counter()
        self.states: dict[str, str] = {}
        self.state_changes = 0
        self._log = logger or log

    def count(self, name: str, n: int = 1) -> None:
        if n:
            self.counters[name] += n

    def add_counts(self, prefix: str, counts: Mapping[str, int]) -> None:
        """Set ``prefix.key`` to the values of an external counter set (e.g. a decoder's), which
        are themselves cumulative."""
        for key, value in counts.items():
            self.counters[f"{prefix}.{key}"] = int(value)

    def get(self, name: str) -> int:
        return self.counters.get(name, 0)

    def total(self, prefix: str) -> int:
        """Sum of the counters under ``prefix.``."""
        p = prefix + "."
        return sum(v for k, v in self.counters.items() if k.startswith(p))

    def set_state(self, name: str, value: str, detail: str = "", *, level: int = logging.INFO) -> bool:
        """Set a state; logs one line and returns True only when it changed."""
        old = self.states.get(name)
        if old == value:
            return False
        self.states[name] = value
        self.state_changes += 1
        suffix = f" ({detail})" if detail else ""
        self._log.log(level, "%s: %s -> %s%s", name, old or "start", value, suffix)
        return True

    def snapshot(self, **extra: Any) -> dict[str, Any]:
        return {
            "format": METRICS_FORMAT,
            "counters": dict(sorted(self.counters.items())),
            "states": dict(sorted(self.states.items())),
            **extra,
        }


def write_metrics(path: str | Path, snapshot: Mapping[str, Any]) -> None:
    """Atomically replace the metrics file (no fsync: it lives on /run, it is a live view)."""
    data = (json.dumps(snapshot, indent=1, sort_keys=True, default=str) + "\n").encode()
    atomic_write_bytes(path, data, fsync=False)


def read_metrics(path: str | Path) -> dict[str, Any]:
    """Read a metrics file back; raises ValueError with one line when it is not one."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no metrics file (is the daemon running? see health.metrics_file)") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: unreadable metrics file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != METRICS_FORMAT:
        raise ValueError(f"{path}: not an odonetd metrics file")
    return doc
