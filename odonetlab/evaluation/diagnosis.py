"""Why an aiding mode does (not) help in the outages: per-outage speed errors and odometer states.

    rows = outage_diagnosis(result, drives, mode="pseudo_odo")

For each outage of ``mode`` (an :class:`odonetlab.evaluation.experiments.OutageResult` run with its
traces), against the drive's reference speed, over the outage ``[start, end)``:

- ``net_bias_mps`` / ``net_rmse_mps`` / ``net_int_m``: the network's filtered speed error (at the
  instant it refers to, output time less the filter delay): its mean, RMS and integral (metres of
  along-track distance it would add, if used as is);
- ``corr_bias_mps`` / ``corr_int_m``: the same for the speed the filter effectively takes from the
  network with its own calibration held through the outage, ``(v_net - o) / (1 + s)`` with the
  scale ``s`` and offset ``o`` entering the outage (the pseudo-odometer model
  ``v_net = (1 + s) v + o``, :func:`odonetd.nav.updates.pseudo_odometer`);
- ``scale_in`` / ``offset_in_mps``: those states at the outage start;
- ``bus_bias_mps`` / ``bus_int_m``: the error of the speed on CAN (the filter's speed);
- ``zv_on_s`` / ``zv_false_s``: seconds of standstill switched on (the ZUPT switch in use), and of
  those the ones where the reference speed is above 0.3 m/s (false standstills while moving);
- ``max_h_err_m`` and, when the result has it, ``nhc_max_h_err_m`` (the same outage in ``nhc``).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from odonetd.data.drive import Drive

Array = np.ndarray


def _mean_int(t: Array, err: Array, t0: float, t1: float) -> tuple[float, float, float]:
    """(mean, rms, integral over [t0, t1)) of ``err`` sampled at ``t`` (nan samples left out)."""
    sel = (t >= t0) & (t < t1) & np.isfinite(err)
    if sel.sum() < 2:
        return math.nan, math.nan, math.nan
    e = err[sel]
    mean = float(np.mean(e))
    return mean, float(np.sqrt(np.mean(e * e))), mean * (t1 - t0)


def _value_before(t: Array, x: Array, t0: float) -> float:
    j = int(np.searchsorted(t, t0)) - 1
    while j >= 0 and not math.isfinite(x[j]):
        j -= 1
    return float(x[j]) if j >= 0 else math.nan


def outage_diagnosis(result, drives: Sequence[Drive], mode: str = "pseudo_odo") -> list[dict[str, Any]]:
    """One row per outage of ``mode`` (module docstring), in the result's order."""
    by_name = {d.name: d for d in drives}
    nhc_max: dict[tuple[str, int, int], float | None] = {}
    for r in result.doc["modes"].get("nhc", {}).get("outages", []):
        nhc_max[(r["drive"], r["sequence"], r["index"])] = r["max_h_err_m"]
    rows_of = {(r["drive"], r["sequence"], r["index"]): r for r in result.doc["modes"][mode]["outages"]}
    out: list[dict[str, Any]] = []
    for run in result.runs:
        if run.mode != mode:
            continue
        drive = by_name[run.drive]
        ref = drive.speed_ref
        tr = run.trace
        t_ref_net = tr.t_net_s - tr.filter_delay_s
        net_err = tr.speed_filtered_mps - ref.at(t_ref_net) if tr.t_net_s.size else np.zeros(0)
        bus_err = tr.bus_speed_mps - ref.at(tr.t_bus_s)
        v_ref_imu = ref.at(tr.t_s)
        for o in run.outages:
            s_in = _value_before(tr.t_s, tr.odo_scale, o.start_s) if tr.odo_scale.size else math.nan
            o_in = _value_before(tr.t_s, tr.odo_offset_mps, o.start_s) if tr.odo_offset_mps.size else math.nan
            row: dict[str, Any] = {"drive": run.drive, "sequence": o.sequence, "index": o.index, "start_s": o.start_s}
            base = rows_of.get((run.drive, o.sequence, o.index), {})
            row["distance_m"] = base.get("distance_m")
            row["max_h_err_m"] = base.get("max_h_err_m")
            row["nhc_max_h_err_m"] = nhc_max.get((run.drive, o.sequence, o.index))
            m, r, i = _mean_int(t_ref_net, net_err, o.start_s, o.end_s)
            row.update(net_bias_mps=m, net_rmse_mps=r, net_int_m=i)
            if tr.t_net_s.size and math.isfinite(s_in) and math.isfinite(o_in):
                corr = (tr.speed_filtered_mps - o_in) / (1.0 + s_in) - ref.at(t_ref_net)
                m, _, i = _mean_int(t_ref_net, corr, o.start_s, o.end_s)
            else:
                m = i = math.nan
            row.update(corr_bias_mps=m, corr_int_m=i, scale_in=s_in, offset_in_mps=o_in)
            m, _, i = _mean_int(tr.t_bus_s, bus_err, o.start_s, o.end_s)
            row.update(bus_bias_mps=m, bus_int_m=i)
            inside = o.contains(tr.t_s)
            dt = float(np.median(np.diff(tr.t_s))) if tr.t_s.size > 1 else 0.0
            if tr.stationary.size:
                zv = tr.stationary & inside
                row["zv_on_s"] = float(zv.sum() * dt)
                row["zv_false_s"] = float((zv & (v_ref_imu > 0.3)).sum() * dt)
            out.append(row)
    return out


def diagnosis_table(rows: Sequence[dict[str, Any]]) -> str:
    cols = [("drive", "{:<18}"), ("sequence", "{:>3}"), ("start_s", "{:>8.0f}"), ("distance_m", "{:>6.0f}"),
            ("nhc_max_h_err_m", "{:>7.1f}"), ("max_h_err_m", "{:>7.1f}"), ("net_bias_mps", "{:>7.2f}"),
            ("net_int_m", "{:>7.1f}"), ("scale_in", "{:>7.3f}"), ("offset_in_mps", "{:>7.2f}"),
            ("corr_bias_mps", "{:>7.2f}"), ("corr_int_m", "{:>7.1f}"), ("bus_bias_mps", "{:>7.2f}"),
            ("bus_int_m", "{:>7.1f}"), ("zv_on_s", "{:>6.1f}"), ("zv_false_s", "{:>6.1f}")]  # fmt: skip
    heads = ["drive", "seq", "start", "dist", "nhc", "max", "netb", "net_m", "scale", "offs", "corrb", "corr_m",
             "busb", "bus_m", "zv_s", "zvF_s"]  # fmt: skip
    widths = [len(f.format(0) if "s}" not in f else f.format("x")) for _, f in cols]
    lines = [" ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(zip(heads, widths)))]
    for r in rows:
        cells = []
        for (k, f), w in zip(cols, widths):
            v = r.get(k)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                cells.append("-".rjust(w))
            else:
                cells.append(f.format(v))
        lines.append(" ".join(cells))
    return "\n".join(lines)
