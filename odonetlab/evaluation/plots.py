"""PNG figures of the evaluation (``--plots DIR``). matplotlib is imported here only (a test/train extra).

Each figure says what was scored: the box's installation (a new box from nothing, a calibrated
box, or the offline mounting) and, per drive, whether the model had been trained on it.

- ``speed_<drive>.png``: speed and its error over time (paper Fig. 11);
- ``speed_error_distribution.png``: error histogram and CDF of |error| over all drives (Fig. 8);
- ``outage_error_cdf.png``: CDF of the horizontal error at the fixes inside the outages, per mode (Fig. 12);
- ``outage_track_<drive>_seq<k>.png``: the GNSS track with the outages marked and each mode's
  estimated antenna path during them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from odonetlab.evaluation.experiments import OutageResult, SpeedSeries

MODE_COLORS = {"nhc": "tab:red", "pseudo_odo": "tab:blue", "ref_odo": "tab:green"}
MODE_LABELS = {"nhc": "NHC only", "pseudo_odo": "pseudo-odometer", "ref_odo": "wheel odometer (ref)"}


INSTALLATION_WORDS = {
    "new": "new box (nothing saved, mounting found while driving)",
    "calibrated": "calibrated box (mounting and state from a calibration drive)",
    "offline": "mounting estimated offline from the whole drive",
}


def trained_on(model_path: str | Path | None) -> set[str] | None:
    """Names of the drives the model was trained on, from its card (``<model>.json``); None if unknown."""
    if model_path is None:
        return None
    card = Path(model_path).with_suffix(".json")
    try:
        drives = json.loads(card.read_text())["training"]["drives"]
        return {d["name"] for d in drives}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def scored_what(drive: str, installation: str | None, model_path: str | Path | None) -> str:
    """One line for a figure's title: the installation, the model and whether it saw this drive."""
    seen = trained_on(model_path)
    if model_path is None:
        model = "no model"
    elif seen is None:
        model = f"model {Path(model_path).name}"
    else:
        model = f"model {Path(model_path).name}, " + ("trained on this drive (in-sample)" if drive in seen else "drive unseen by the model")
    return f"{INSTALLATION_WORDS.get(installation or '', installation or 'installation unknown')}; {model}"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _cdf(ax, x: np.ndarray, **kw) -> None:
    x = np.sort(np.asarray(x, dtype=float)[np.isfinite(x)])
    if x.size:
        ax.plot(x, np.arange(1, x.size + 1) / x.size, **kw)


def speed_figures(series: Sequence[SpeedSeries], out_dir: Path, doc: Mapping[str, Any] | None = None) -> list[Path]:
    """``doc``: the speed experiment's document (installation and model per drive, for the titles)."""
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    per_drive = {d["name"]: d for d in (doc or {}).get("drives", [])}
    for s in series:
        info = per_drive.get(s.name, {})
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
        t0 = s.t_net_s[0] if s.t_net_s.size else (s.t_bus_s[0] if s.t_bus_s.size else 0.0)
        a1.plot(s.t_net_s - t0, s.truth_raw, "k-", lw=1.6, label="reference speed")
        a1.plot(s.t_net_s - t0, s.raw, "-", color="tab:orange", lw=0.6, alpha=0.8, label="network, raw")
        a1.plot(s.t_net_s - t0, s.filtered, "-", color="tab:blue", lw=1.0, label="network, post-filtered")
        a1.plot(s.t_bus_s - t0, s.bus, "-", color="tab:green", lw=0.8, label="on the CAN bus (filter's fused speed)")
        a1.set_ylabel("forward speed (m/s)")
        a1.legend(loc="upper right", fontsize=8)
        a1.set_title(f"{s.name}: forward speed, all GNSS used\n{scored_what(s.name, (doc or {}).get('installation'), info.get('model'))}",
                     fontsize=10)  # fmt: skip
        a2.plot(s.t_net_s - t0, s.raw - s.truth_raw, "-", color="tab:orange", lw=0.6, alpha=0.8, label="network, raw")
        a2.plot(s.t_net_s - t0, s.filtered - s.truth_filtered, "-", color="tab:blue", lw=1.0, label="network, post-filtered")
        a2.plot(s.t_bus_s - t0, s.bus - s.truth_bus, "-", color="tab:green", lw=0.8, label="on the CAN bus")
        a2.axhline(0.0, color="k", lw=0.5)
        a2.set_ylabel("speed error (m/s)")
        a2.set_xlabel("time since first output (s)")
        a2.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        p = out_dir / f"speed_{_safe(s.name)}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # distribution and CDF over all drives
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    errs = {
        "network, raw": np.concatenate([s.raw - s.truth_raw for s in series]) if series else np.zeros(0),
        "network, post-filtered": np.concatenate([s.filtered - s.truth_filtered for s in series]) if series else np.zeros(0),
        "on the CAN bus": np.concatenate([s.bus - s.truth_bus for s in series]) if series else np.zeros(0),
    }
    colors = {"network, raw": "tab:orange", "network, post-filtered": "tab:blue", "on the CAN bus": "tab:green"}
    bins = np.linspace(-3, 3, 121)
    for k, e in errs.items():
        e = e[np.isfinite(e)]
        a1.hist(np.clip(e, bins[0], bins[-1]), bins=bins, histtype="step", color=colors[k], label=k, density=True)
        _cdf(a2, np.abs(e), color=colors[k], label=k)
    a1.set_xlabel("speed error (m/s)")
    a1.set_ylabel("density")
    a1.legend(fontsize=8)
    inst = INSTALLATION_WORDS.get((doc or {}).get("installation", ""), "")
    fig.suptitle(f"Speed error over {len(series)} drive(s), all GNSS used" + (f"; {inst}" if inst else ""), fontsize=10)
    a1.set_title("error distribution")
    a2.set_xlabel("|speed error| (m/s)")
    a2.set_ylabel("CDF")
    a2.set_xlim(0, 3)
    a2.grid(alpha=0.3)
    a2.legend(fontsize=8)
    a2.set_title("cumulative share of |error|")
    fig.tight_layout()
    p = out_dir / "speed_error_distribution.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def outage_figures(result: OutageResult, out_dir: Path) -> list[Path]:
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    modes = list(result.doc["modes"])
    for m in modes:
        errs = []
        for r in result.runs:
            if r.mode != m:
                continue
            inside = np.zeros(r.t_fix_s.shape, dtype=bool)
            for o in r.outages:
                inside |= o.contains(r.t_fix_s)
            errs.append(r.h_err_m[inside])
        _cdf(ax, np.concatenate(errs) if errs else np.zeros(0), color=MODE_COLORS.get(m), label=MODE_LABELS.get(m, m))
    doc = result.doc
    sched = doc.get("schedule", {})
    ax.set_xscale("log")  # errors span centimetres to hundreds of metres: one long tail would flatten the rest
    ax.set_xlabel("horizontal error at the antenna during the outages (m, log scale)")
    ax.set_ylabel("share of the fixes withheld")
    ax.grid(alpha=0.3)
    ax.legend(title="speed aiding in the outages")
    ax.set_title(f"Position error in simulated GNSS outages: {sched.get('outage_s', '?')} s every {sched.get('period_s', '?')} s,\n"
                 f"{len(doc.get('drives', []))} drive(s); {INSTALLATION_WORDS.get(doc.get('installation', ''), '')}",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    p = out_dir / "outage_error_cdf.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    keys = sorted({(r.drive, r.sequence) for r in result.runs})
    info = {d["name"]: d for d in doc.get("drives", [])}
    for drive, seq in keys:
        runs = [r for r in result.runs if r.drive == drive and r.sequence == seq]
        t_fix, ned = result.truth_ned[drive]
        fig, (ax, ae) = plt.subplots(1, 2, figsize=(13, 6.2), gridspec_kw={"width_ratios": [1.15, 1.0]})
        ax.plot(ned[:, 1], ned[:, 0], "-", color="0.6", lw=1.0, label="RTK GNSS track (truth)")
        for j, o in enumerate(runs[0].outages):
            sel = o.contains(t_fix)
            ax.plot(ned[sel, 1], ned[sel, 0], "k-", lw=2.5, label="truth while GNSS is withheld" if j == 0 else None)
            if sel.any():
                i0 = np.flatnonzero(sel)[0]
                ax.plot(ned[i0, 1], ned[i0, 0], "ko", ms=5)
                ax.annotate(f"{o.start_s - t_fix[0]:.0f} s", (ned[i0, 1], ned[i0, 0]), fontsize=8)
        styles = ["-", "--", ":", "-."]
        for r in runs:
            for j, o in enumerate(r.outages):
                sel = o.contains(r.t_est_s)
                lab = MODE_LABELS.get(r.mode, r.mode)
                ax.plot(r.ned_est[sel, 1], r.ned_est[sel, 0], "-", color=MODE_COLORS.get(r.mode), lw=1.3,
                        label=lab if j == 0 else None)  # fmt: skip
                fsel = o.contains(r.t_fix_s)
                ae.plot(r.t_fix_s[fsel] - o.start_s, r.h_err_m[fsel], styles[j % len(styles)], color=MODE_COLORS.get(r.mode),
                        lw=1.2, label=f"{lab}, outage at {o.start_s - t_fix[0]:.0f} s")  # fmt: skip
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        d = info.get(drive, {})
        fig.suptitle(f"{drive}, outage sequence {seq}: {scored_what(drive, doc.get('installation'), d.get('model'))}", fontsize=10)
        ax.set_title("estimated antenna paths while GNSS is withheld (outage start marked)", fontsize=9)
        ae.set_xlabel("time since the outage began (s)")
        ae.set_ylabel("horizontal error at the antenna (m)")
        ae.grid(alpha=0.3)
        ae.legend(fontsize=7)
        ae.set_title("horizontal error growth in each outage", fontsize=9)
        fig.tight_layout()
        p = out_dir / f"outage_track_{_safe(drive)}_seq{seq}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
