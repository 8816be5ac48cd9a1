"""The metrics snapshot as a Prometheus textfile (node_exporter's textfile collector).

The daemon writes the same snapshot as its JSON metrics file (``odonetd status``) in the
Prometheus text exposition format when ``health.prometheus_textfile`` is set. The file is
replaced atomically (a temporary file beside it, renamed over it) and readable by other users
(node_exporter runs as its own user); the collector reads only ``*.prom`` names, so the
temporary file is never read half-written. Every sample carries the labels ``version`` (the
package's) and ``model_sha256`` (of the ONNX file the daemon loaded), so a fleet's dashboards can
tell which software and which model each figure comes from. No timestamps: the collector refuses them.

What goes in, from the snapshot:

- ``counters`` -> ``odonetd_counter_total{name="imu.bad_checksum"}`` (one metric, the counter's
  dotted name as a label: the names are those of ``odonetd status``);
- ``states`` -> ``odonetd_state{name="can.bus",state="up"} 1``;
- a top-level number or boolean -> ``odonetd_<key>`` (a gauge; booleans 0/1), a mapping of numbers
  (``timing_us``, ``recorder``, ``labels``) -> ``odonetd_<key>_<subkey>``;
- a top-level string (``time_state``, ``fusion_mode``, ``can_state``) -> ``odonetd_<key>{value="..."} 1``;
- ``odonetd_info`` 1, with the two labels alone.
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path
from typing import Any, Mapping

from odonetd import __version__
from odonetd.health import Health
from odonetd.persist import atomic_write_bytes

log = logging.getLogger("odonetd.metrics")

PREFIX = "odonetd"
_SKIP = {"format", "counters", "states", "pid"}  # pid: a label-less gauge would change at every restart


def metric_name(*parts: str) -> str:
    """``odonetd_`` + the parts, every character outside ``[a-zA-Z0-9_]`` replaced by ``_``."""
    return re.sub(r"[^a-zA-Z0-9_]", "_", "_".join((PREFIX, *parts)))


def _label_value(value: object) -> str:
    return str(value).replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(labels: Mapping[str, object]) -> str:
    return "{" + ",".join(f'{k}="{_label_value(v)}"' for k, v in labels.items()) + "}"


def _number(value: object) -> float | None:
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    if isinstance(value, (int, float)) and math.isfinite(float(value)):
        return float(value)
    return None


def _fmt(x: float) -> str:
    return str(int(x)) if x.is_integer() and abs(x) < 2**53 else repr(x)


def render(snapshot: Mapping[str, Any], model_sha256: str) -> str:
    """The snapshot in Prometheus text format (one ``# HELP``/``# TYPE`` per metric, sorted)."""
    base = {"version": __version__, "model_sha256": model_sha256}
    out: list[str] = []

    def metric(name: str, kind: str, helptext: str, samples: list[tuple[dict[str, object], float]]) -> None:
        if not samples:
            return
        out.append(f"# HELP {name} {helptext}")
        out.append(f"# TYPE {name} {kind}")
        for extra, value in samples:
            out.append(f"{name}{_labels({**extra, **base})} {_fmt(value)}")

    metric(metric_name("info"), "gauge", "The running odonetd: its version and the sha256 of its model.", [({}, 1.0)])
    counters = snapshot.get("counters") or {}
    metric(metric_name("counter", "total"), "counter", "Health counters of odonetd status, by name.",
           [({"name": k}, float(v)) for k, v in sorted(counters.items()) if _number(v) is not None])
    states = snapshot.get("states") or {}
    metric(metric_name("state"), "gauge", "Health states of odonetd status: 1 for the state each one is in.",
           [({"name": k, "state": v}, 1.0) for k, v in sorted(states.items())])
    for key in sorted(k for k in snapshot if k not in _SKIP):
        value = snapshot[key]
        if isinstance(value, Mapping):
            for sub in sorted(value):
                x = _number(value[sub])
                if x is not None:
                    metric(metric_name(key, str(sub)), "gauge", f"odonetd status field {key}.{sub}.", [({}, x)])
        elif isinstance(value, str):
            metric(metric_name(key), "gauge", f"odonetd status field {key}: 1 for its value.", [({"value": value}, 1.0)])
        else:
            x = _number(value)
            if x is not None:
                metric(metric_name(key), "gauge", f"odonetd status field {key}.", [({}, x)])
    return "\n".join(out) + "\n"


def write_textfile(path: str | Path, snapshot: Mapping[str, Any], model_sha256: str) -> None:
    """Replace ``path`` atomically by :func:`render` of the snapshot, mode 0644."""
    atomic_write_bytes(path, render(snapshot, model_sha256).encode(), fsync=False, mode=0o644)


def write_for_daemon(path: Path, snapshot: Mapping[str, Any], model: object, health: Health) -> None:
    """The daemon's call: the model's sha256 from its card check (``unknown`` for a stand-in model);
    a write that fails is counted (``metrics.prometheus_write_failed``) and logged the first time."""
    sha = getattr(getattr(model, "info", None), "sha256", None) or "unknown"
    try:
        write_textfile(path, snapshot, sha)
    except OSError as exc:
        health.count("metrics.prometheus_write_failed")
        if health.get("metrics.prometheus_write_failed") == 1:
            log.warning("Prometheus textfile %s not written: %s", path, exc.strerror)
