"""Readable tables of the evaluation documents (``tools/evaluate.py`` without ``--json``), and their strict JSON (:func:`jsonable`)."""

from __future__ import annotations

import math
from typing import Any, Mapping

# The OdoNet paper's figures on its own data (field notes), printed beside ours.
PAPER_SPEED = {"raw_rmse": 0.49, "raw_mae": 0.32, "filtered_rmse": "0.24-0.49", "zv_precision": 95.3, "zv_recall": 99.1}
PAPER_OUTAGES = {"nhc": 12.31, "pseudo_odo": 3.95, "ref_odo": 3.14}
PAPER_REDUCTION = {"pseudo_odo": 68.0, "ref_odo": 74.0}
MODE_TITLES = {"nhc": "NHC only", "pseudo_odo": "pseudo-odometer", "ref_odo": "wheel odometer (ref speed)"}


def jsonable(x):
    """NaN and infinities become null (strict JSON); numpy scalars become Python numbers; tuples lists."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _f(x: Any, fmt: str = "{:.2f}", none: str = "-") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return fmt.format(x)


def _pct(x: Any) -> str:
    return _f(None if x is None else 100.0 * x, "{:.1f}")


def _checked(block: Mapping[str, Any]) -> str:
    """The bus RMSE against the checked reference (``-`` in documents written before it existed)."""
    return _f((block.get("bus_after_first_min_checked") or {}).get("rmse"))


def speed_table(doc: Mapping[str, Any]) -> str:
    lines = [
        "Speed against the reference (m/s); zero velocity = reference below 0.1 m/s",
        f"{'drive':<22}{'samples':>8}  {'raw rmse':>8} {'mae':>5}  {'filt rmse':>9} {'mae':>5}  {'bus rmse':>8} {'mae':>5}"
        f"  {'zv prec%':>8} {'recall%':>7}",
    ]
    rows = list(doc["drives"]) + [{"name": "overall", **doc["overall"]}]
    for i, d in enumerate(rows):
        if i == len(rows) - 1:
            lines.append("-" * len(lines[1]))
        z = d["zero_velocity"]
        lines.append(
            f"{d['name']:<22}{d['samples']:>8}  {_f(d['raw']['rmse']):>8} {_f(d['raw']['mae']):>5}"
            f"  {_f(d['filtered']['rmse']):>9} {_f(d['filtered']['mae']):>5}"
            f"  {_f(d['bus']['rmse']):>8} {_f(d['bus']['mae']):>5}  {_pct(z['precision']):>8} {_pct(z['recall']):>7}"
        )
    p = PAPER_SPEED
    lines.append(
        f"{'paper (own data)':<22}{'':>8}  {p['raw_rmse']:>8.2f} {p['raw_mae']:>5.2f}  {p['filtered_rmse']:>9} {'':>5}"
        f"  {'':>8} {'':>5}  {p['zv_precision']:>8.1f} {p['zv_recall']:>7.1f}"
    )
    lines.append("")
    lines.append("Filtered speed by reference speed, all drives pooled (paper Tables I-III bins)")
    lines.append(f"{'bin m/s':<10}{'n':>8}  {'rmse':>6} {'mae':>6} {'bias':>6}   {'raw rmse':>8} {'mae':>6} {'bias':>6}")
    for b, r in zip(doc["overall"]["bins"], doc["overall"].get("bins_raw", doc["overall"]["bins"])):
        lines.append(
            f"{b['lo']:>4.0f}-{b['hi']:<5.0f}{b['n']:>8}  {_f(b['rmse']):>6} {_f(b['mae']):>6} {_f(b['bias']):>6}"
            f"   {_f(r['rmse']):>8} {_f(r['mae']):>6} {_f(r['bias']):>6}"
        )
    z = doc["overall"]["zero_velocity"]
    lines.append("")
    lines.append(f"zero velocity, pooled: tp {z['tp']}  fp {z['fp']}  tn {z['tn']}  fn {z['fn']}")
    lines.append("")
    lines.append(f"The box from its start (installation {doc.get('installation', '?')}): bus speed after the first minute "
                 "(also against the reference with its GNSS jumps left out, and the share of frames that keeps), "
                 "share of its valid frames GNSS-aided, fixes used; s from the drive's start to the first valid "
                 "speed frame, levelled, heading, mounting coarse, fine")
    lines.append(f"{'drive':<22}{'bus rmse':>9} {'checked':>8} {'kept%':>6} {'aided%':>7} {'fixes%':>7}  {'valid':>5} {'level':>6} {'heading':>7} {'coarse':>6} {'fine':>6}")
    for d in rows:
        ms = d.get("milestones_s", {})
        t = lambda k: "-" if ms.get(k) is None else f"{ms[k]:.0f}"  # noqa: E731
        lines.append(
            f"{d['name']:<22}{_f(d['bus_after_first_min']['rmse']):>9} {_checked(d):>8} {_pct(d.get('bus_checked_share')):>6} "
            f"{_pct(d.get('gnss_aided_share')):>7} "
            f"{_pct(d.get('fixes_used')):>7}  {_f(d.get('first_valid_frame_s'), '{:.0f}'):>5} {t('level'):>6} {t('heading'):>7} {t('mounting_coarse'):>6} {t('mounting_fine'):>6}"
        )
    pooled = doc.get("pooled")
    if pooled:
        lines.append(f"{'pooled':<22}{_f(pooled['bus_after_first_min']['rmse']):>9} {_checked(pooled):>8} "
                     f"{_pct(pooled.get('bus_checked_share')):>6} {_pct(pooled.get('gnss_aided_share')):>7}"
                     f"  ({len(pooled['drives'])} drives matching {' '.join(pooled['patterns'])})")  # fmt: skip
    return "\n".join(lines)


def outage_table(doc: Mapping[str, Any]) -> str:
    modes = list(doc["modes"])
    sch = doc.get("schedule", {})
    lines = [
        f"GNSS outages of {sch.get('outage_s', '?')} s every {sch.get('period_s', '?')} s, offsets "
        f"{','.join(str(o) for o in sch.get('offsets_s', []))} s; max horizontal error at the antenna (m) per outage",
    ]
    head = f"{'drive':<22}{'seq':>4}{'start s':>9}{'dist m':>8}" + "".join(f"{m:>12}" for m in modes)
    lines.append("(start: seconds after the drive's first fix)")
    lines.append(head)
    first = doc["modes"][modes[0]]["outages"] if modes else []
    for i, r in enumerate(first):
        cells = "".join(f"{_f(doc['modes'][m]['outages'][i]['max_h_err_m']):>12}" for m in modes)
        start = r.get("since_first_fix_s", r["start_s"])
        lines.append(f"{r['drive']:<22}{r['sequence']:>4}{start:>9.1f}{r['distance_m']:>8.0f}{cells}")
    if not first:
        lines.append("(no outage fits into these drives with this schedule)")
    lines.append("-" * len(head))
    lines.append("")
    lines.append(f"{'aiding mode':<30}{'RMS of max (m)':>15}{'% of dist':>11}{'bus rmse m/s':>14}{'reduction':>11}   paper (own data)")
    red = doc.get("reduction_vs_nhc_pct", {})
    for m in modes:
        s = doc["modes"][m]
        r = red.get(m)
        pr = PAPER_REDUCTION.get(m)
        paper = f"{PAPER_OUTAGES[m]:.2f} m" + (f" ({pr:.0f} % less)" if pr else "") if m in PAPER_OUTAGES else ""
        lines.append(
            f"{MODE_TITLES.get(m, m):<30}{_f(s['rms_max_h_err_m']):>15}{_f(s['mean_pct_of_distance'], '{:.1f}'):>11}"
            f"{_f(s['bus_speed_rmse_in_outages']):>14}{(_f(r, '{:.0f} %') if m != 'nhc' else ''):>11}   {paper}"
        )
    if modes:
        used = doc["modes"][modes[0]].get("outages_used", len(first))
        if used != len(first):
            lines.append(f"note: figures over the {used} of {len(first)} outages where every mode had a solution")
    for s in doc.get("drives_without_outages", []):
        lines.append(f"note: {s['drive']} ({s['length_s']:.0f} s): {s['reason']}")
    return "\n".join(lines)
