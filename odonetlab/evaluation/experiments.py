"""The paper's two experiments on a list of drives, returning their JSON documents.

- :func:`speed_experiment`: the network's raw and filtered speed and the speed on the bus against
  the reference speed, with all GNSS used (paper Tables I-III, Fig. 8 and 11).
- :func:`outage_experiment`: mimic GNSS outages, three aiding modes, the maximum horizontal error
  at the antenna per outage and its RMS over outages (paper Table VI, Fig. 12).

Both run the drives through :func:`odonetlab.evaluation.runner.run_drive` (the daemon's processing
core) and also return the traces, for the figures. ``installation``: ``"new"`` (default) starts
every run as a new box with the default configuration (:func:`odonetlab.evaluation.runner.new_installation`:
mounting unknown, found while driving; lever arms zero; default IMU noise); ``"calibrated"`` gives
every run the mounting of a calibration drive with the fixes that run gets
(:func:`odonetlab.evaluation.runner.calibrated_installation`: an installer who drove the car once and
kept the state, plus the lever arms and the IMU noise taken from the drive itself), ``"offline"``
the offline estimate from the whole drive (:func:`odonetlab.evaluation.runner.installation_for`). ``box_state`` (outages): ``"fresh"`` (default)
starts every run with nothing saved, a new box; ``"learned"`` starts it from what the core saved at
the end of a first run of the same mode with the same fixes (biases, mounting, odometer calibration,
the wheel line's k and channel weights: a box that has driven the car once before, on this drive
with the outages' fixes left out).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from odonetd.data.drive import Drive
from odonetlab.evaluation import metrics
from odonetlab.evaluation.runner import (
    MODES, Installation, RunTrace, calibrated_installation, installation_for, new_installation, run_drive,
)  # fmt: skip
from odonetlab.evaluation.schedule import Outage, drive_first_fix_s, drive_outages, gnss_keep_mask, sequence_outages
from odonetlab.speed import metrics as speed_metrics
from odonetlab.speed.dataset import clean_reference

Array = np.ndarray
ProgressFn = Callable[[str], None]
RunFn = Callable[..., RunTrace]
INSTALLATIONS: tuple[str, ...] = ("new", "calibrated", "offline")
SETTLE_S = 60.0  # the bus speed is scored also after the drive's first minute (the box aligning from nothing)
BOX_STATES: tuple[str, ...] = ("fresh", "learned")


def _installation(kind: str, drive: Drive, keep_fix: Array | None, overrides: dict | None) -> Installation:
    if kind == "new":
        return new_installation()
    if kind == "calibrated":
        return calibrated_installation(drive, keep_fix, overrides)
    if kind == "offline":
        return installation_for(drive, keep_fix)
    raise ValueError(f"installation {kind!r} is not one of {', '.join(INSTALLATIONS)}")


def _quiet(_: str) -> None:
    pass


def _model_of(drive: Drive, model_path: Path | None, model_for: Mapping[str, Path] | None) -> Path | None:
    if model_for and drive.name in model_for:
        return Path(model_for[drive.name])
    return model_path


# ------------------------------------------------------------------------------------- speed


@dataclass(frozen=True)
class SpeedSeries:
    """The speeds of one drive paired with the reference (for the tables and the figures)."""

    name: str
    t_net_s: Array
    raw: Array
    filtered: Array
    zero: Array
    truth_raw: Array  # reference at the network's output times
    truth_filtered: Array  # reference at the times the filtered speed refers to (output time - delay)
    t_bus_s: Array
    bus: Array
    truth_bus: Array
    bus_gnss_aided: Array = field(default_factory=lambda: np.zeros(0, dtype=bool))
    t_start_s: float = 0.0  # the drive's first IMU sample
    # the reference at the frame times, nan where it is a GNSS jump (see :func:`checked_truth`)
    truth_bus_checked: Array = field(default_factory=lambda: np.zeros(0))

    def scored_within(self, t0_s: float, t1_s: float) -> SpeedSeries:
        """The same run scored only within [t0_s, t1_s) (a split's part of a drive): the
        reference is left out elsewhere, so every error outside is nan."""
        net = (self.t_net_s >= t0_s) & (self.t_net_s < t1_s)
        bus = (self.t_bus_s >= t0_s) & (self.t_bus_s < t1_s)
        return replace(
            self,
            truth_raw=np.where(net, self.truth_raw, np.nan),
            truth_filtered=np.where(net, self.truth_filtered, np.nan),
            truth_bus=np.where(bus, self.truth_bus, np.nan),
            truth_bus_checked=np.where(bus, self.truth_bus_checked, np.nan) if len(self.truth_bus_checked) else self.truth_bus_checked,
        )


def checked_truth(t_ref_s: Array, speed_ref_mps: Array, t_s: Array) -> Array:
    """The reference speed at ``t_s``, ``nan`` wherever it is not a car's speed.

    A reference made from GNSS positions (WID) jumps with them: spikes of several m/s, also while
    parked (``../shared/data/README.md``). The samples that the training label's spike test
    (:func:`odonetlab.speed.dataset.clean_reference`: Hampel test and physically impossible
    acceleration) rejects are left out, not replaced: an instant next to a rejected sample is
    not scored, so no interpolated value is taken for the truth.
    """
    _, rejected = clean_reference(t_ref_s, speed_ref_mps)
    return np.interp(t_s, t_ref_s, np.where(rejected, np.nan, speed_ref_mps), left=np.nan, right=np.nan)


def speed_series(drive: Drive, trace: RunTrace) -> SpeedSeries:
    ref = drive.speed_ref
    t = trace.t_net_s
    return SpeedSeries(
        name=drive.name,
        t_net_s=t,
        raw=trace.speed_raw_mps,
        filtered=trace.speed_filtered_mps,
        zero=trace.zero_velocity,
        truth_raw=ref.at(t),
        truth_filtered=ref.at(t - trace.filter_delay_s),
        t_bus_s=trace.t_bus_s,
        bus=trace.bus_speed_mps,
        truth_bus=ref.at(trace.t_bus_s),
        bus_gnss_aided=trace.bus_gnss_aided,
        t_start_s=float(drive.imu.t_s[0]),
        truth_bus_checked=checked_truth(ref.t_s, ref.speed_mps, trace.t_bus_s),
    )


def speed_block(s: SpeedSeries | Sequence[SpeedSeries], zero_threshold_mps: float = 0.1) -> dict[str, Any]:
    """``{"samples", "raw", "filtered", "bus", "bins", "zero_velocity", ...}`` of one drive or a pool.

    ``raw``: network output against the reference at its output time; ``filtered``: the post-filtered
    speed against the reference at the instant it refers to (its output time less the filter delay);
    ``zero_velocity``: the network's standstill flag against reference speed < 0.1 m/s (same instants
    as ``filtered``); ``bins`` of the filtered speed by reference speed, each with the issue's
    ``lo, hi, n, rmse, mae`` and the signed mean error ``bias`` (``bins_raw``: of the raw);
    ``bus``: the CAN speed against the reference at the frame times; ``bus_after_first_min`` the same
    from ``SETTLE_S`` after each drive's start, and ``gnss_aided_share`` the share of its valid frames
    flagged GNSS-aided; ``bus_after_first_min_checked`` the same against the reference with its GNSS
    jumps left out (:func:`checked_truth`) and ``bus_checked_share`` the share of the frames it keeps.
    """
    parts = [s] if isinstance(s, SpeedSeries) else list(s)
    cat = lambda name: np.concatenate([np.asarray(getattr(p, name), dtype=float) for p in parts]) if parts else np.zeros(0)  # noqa: E731
    raw, truth_raw = cat("raw"), cat("truth_raw")
    filt, truth_f = cat("filtered"), cat("truth_filtered")
    zero = np.concatenate([np.asarray(p.zero, dtype=bool) for p in parts]) if parts else np.zeros(0, dtype=bool)
    bus, truth_bus = cat("bus"), cat("truth_bus")
    late = np.concatenate([np.asarray(p.t_bus_s) >= p.t_start_s + SETTLE_S for p in parts]) if parts else np.zeros(0, bool)
    aided = np.concatenate([np.asarray(p.bus_gnss_aided, dtype=bool) if len(p.bus_gnss_aided) == len(p.bus)
                            else np.zeros(len(p.bus), dtype=bool) for p in parts]) if parts else np.zeros(0, bool)  # fmt: skip
    checked = np.concatenate([np.asarray(p.truth_bus_checked, dtype=float) if len(p.truth_bus_checked) == len(p.bus)
                              else np.asarray(p.truth_bus, dtype=float) for p in parts]) if parts else np.zeros(0)  # fmt: skip
    valid_late = late & np.isfinite(bus)
    scored_late = valid_late & np.isfinite(truth_bus)
    return {
        "samples": int(np.sum(np.isfinite(raw) & np.isfinite(truth_raw))),
        "raw": speed_metrics.error_stats(raw, truth_raw),
        "filtered": speed_metrics.error_stats(filt, truth_f),
        "bus": speed_metrics.error_stats(bus, truth_bus),
        "bus_samples": int(np.sum(np.isfinite(bus) & np.isfinite(truth_bus))),
        "bus_after_first_min": speed_metrics.error_stats(np.where(late, bus, np.nan), truth_bus),
        "bus_after_first_min_checked": speed_metrics.error_stats(np.where(late, bus, np.nan), checked),
        "bus_checked_share": float(np.isfinite(checked[scored_late]).mean()) if scored_late.any() else None,
        "gnss_aided_share": float(aided[valid_late].mean()) if valid_late.any() else None,
        "bins": speed_metrics.speed_bins(filt, truth_f),
        "bins_raw": speed_metrics.speed_bins(raw, truth_raw),
        "zero_velocity": speed_metrics.zero_velocity_confusion(zero, truth_f, zero_threshold_mps),
    }


@dataclass
class SpeedResult:
    doc: dict[str, Any]
    series: list[SpeedSeries] = field(default_factory=list)


def _first_valid_s(trace: RunTrace, t_start_s: float) -> float | None:
    """Seconds from the drive's first IMU sample to the first valid speed frame on the bus (the frame
    of that sample maps onto the drive's time within milliseconds: a negative rest is shown as 0)."""
    ok = np.flatnonzero(np.isfinite(np.asarray(trace.bus_speed_mps, dtype=float)))
    return max(float(trace.t_bus_s[ok[0]] - t_start_s), 0.0) if ok.size else None


def speed_experiment(
    drives: Sequence[Drive],
    model_path: Path | None = None,
    progress: ProgressFn = _quiet,
    run: RunFn = run_drive,
    overrides: dict | None = None,
    model_for: Mapping[str, Path] | None = None,
    installation: str = "new",
    score_within: Mapping[str, tuple[float, float]] | None = None,
) -> SpeedResult:
    """The speed evaluation (all GNSS used, the daemon as shipped: ``pseudo_odo``).

    ``model_for``: drive name -> model to use on that drive instead of ``model_path`` (e.g. a
    leave-one-drive-out model); the model each drive used is in its entry as ``model``.
    ``score_within``: drive name -> (t0, t1) in the drive's time: the whole drive is replayed
    (the box drives it from its start) and scored within that span only (a split's part).
    """
    out: list[dict[str, Any]] = []
    series: list[SpeedSeries] = []
    t_all = time.perf_counter()
    for i, drive in enumerate(drives, start=1):
        t0 = time.perf_counter()
        progress(f"[{i}/{len(drives)}] {drive.name}: replaying {drive.imu.t_s[-1] - drive.imu.t_s[0]:.0f} s through the core")
        mp = _model_of(drive, model_path, model_for)
        inst = _installation(installation, drive, None, overrides)
        trace = run(drive, "pseudo_odo", keep_fix=None, model_path=mp, overrides=overrides, installation=inst)
        s = speed_series(drive, trace)
        span = (score_within or {}).get(drive.name)
        if span is not None:
            s = s.scored_within(*span)
        series.append(s)
        out.append({"name": drive.name, **speed_block(s), "filter_delay_s": trace.filter_delay_s,
                    "milestones_s": {k: v - float(drive.imu.t_s[0]) for k, v in trace.milestones.items() if k != "imu_noise"},
                    "first_valid_frame_s": _first_valid_s(trace, float(drive.imu.t_s[0])),
                    "fixes_used": _fixes_used(trace.counters),
                    "core_s": trace.wall_s, "installation": trace.installation,
                    "model": None if mp is None else str(mp),
                    **({} if span is None else {"scored_within_s": [span[0] - float(drive.imu.t_s[0]), span[1] - float(drive.imu.t_s[0])]})})  # fmt: skip
        progress(f"[{i}/{len(drives)}] {drive.name}: done in {time.perf_counter() - t0:.1f} s")
    doc = {"drives": out, "overall": speed_block(series), "installation": installation,
           "runtime_s": time.perf_counter() - t_all}  # fmt: skip
    return SpeedResult(doc, series)


def _fixes_used(counters: Mapping[str, int]) -> float | None:
    """Share of the fixes the receiver gave that the filter took (``nav.accepted.gnss`` over
    ``gnss.fix.fixes``)."""
    n = counters.get("gnss.fix.fixes", 0)
    return counters.get("nav.accepted.gnss", 0) / n if n else None


# ----------------------------------------------------------------------------------- outages


@dataclass(frozen=True)
class OutageRun:
    """One mode on one sequence of one drive: the trace and the errors at the drive's fixes."""

    drive: str
    sequence: int
    mode: str
    outages: tuple[Outage, ...]
    t_fix_s: Array  # all the drive's fix times
    h_err_m: Array  # horizontal error at the antenna at each fix
    ned_est: Array  # (N, 3) estimated antenna track (local NED of the drive's first fix)
    t_est_s: Array
    trace: RunTrace


@dataclass
class OutageResult:
    doc: dict[str, Any]
    runs: list[OutageRun] = field(default_factory=list)
    truth_ned: dict[str, tuple[Array, Array]] = field(default_factory=dict)  # drive -> (t_fix, ned)


def truth_track(drive: Drive) -> tuple[Array, Array, Array]:
    """(t, local NED, origin llh) of the drive's own GNSS positions (the antenna's truth)."""
    g = drive.gnss
    llh = g.llh_rad
    ok = np.all(np.isfinite(llh), axis=1)
    origin = llh[np.flatnonzero(ok)[0]]
    return g.t_s[ok], metrics.local_ned(llh[ok], origin), origin


def antenna_track(trace: RunTrace, origin: Array) -> tuple[Array, Array]:
    """(t, local NED) of the estimated antenna positions of a trace (rows before the first solution dropped)."""
    ok = np.all(np.isfinite(trace.llh), axis=1)
    t = trace.t_s[ok]
    if t.size == 0:
        return t, np.zeros((0, 3))
    ned = metrics.local_ned(trace.llh[ok], origin)
    return t, metrics.antenna_ned(ned, trace.C_bn[ok], trace.C_bv[ok], trace.lever_gnss_v)


def outage_experiment(
    drives: Sequence[Drive],
    outage_s: float,
    period_s: float,
    offsets_s: Sequence[float],
    model_path: Path | None = None,
    modes: Sequence[str] = MODES,
    progress: ProgressFn = _quiet,
    run: RunFn = run_drive,
    overrides: dict | None = None,
    model_for: Mapping[str, Path] | None = None,
    installation: str = "new",
    box_state: str = "fresh",
) -> OutageResult:
    """The outage evaluation (see :mod:`odonetlab.evaluation.metrics` for the metric).

    ``model_for``: drive name -> model for the ``pseudo_odo`` runs on that drive instead of
    ``model_path``; each drive's entry in ``drives`` names the model it used (``model``).
    """
    if box_state not in BOX_STATES:
        raise ValueError(f"box_state {box_state!r} is not one of {', '.join(BOX_STATES)}")
    rows: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    runs: list[OutageRun] = []
    truth: dict[str, tuple[Array, Array]] = {}
    skipped: list[dict[str, Any]] = []
    plan = []
    for drive in drives:
        outs = drive_outages(drive, outage_s, period_s, offsets_s)
        seqs = sorted({o.sequence for o in outs})
        if not seqs:
            t0, t1 = drive.t_span_s
            skipped.append({"drive": drive.name, "length_s": t1 - t0, "reason": "no outage ends before the drive does"})
        for seq in seqs:
            plan.append((drive, seq, tuple(sequence_outages(outs, seq))))
    n_runs = len(plan) * len(modes)
    drive_info: dict[str, dict[str, Any]] = {}
    k = 0
    t_all = time.perf_counter()
    for drive, seq, outs in plan:
        t_fix, ned_truth, origin = truth_track(drive)
        first_fix = drive_first_fix_s(drive)
        truth[drive.name] = (t_fix, ned_truth)
        keep = gnss_keep_mask(drive.gnss.t_s, outs)
        t0 = time.perf_counter()
        inst = _installation(installation, drive, keep, overrides)  # the same for the three modes
        if installation == "calibrated":
            progress(f"{drive.name} seq {seq}: calibration drive (nhc, the run's fixes) in {time.perf_counter() - t0:.1f} s")
        for mode in modes:
            k += 1
            t0 = time.perf_counter()
            mp = _model_of(drive, model_path, model_for)
            saved = None
            if box_state == "learned":  # the box's first drive, then the scored one from what it saved
                saved = run(drive, mode, keep_fix=keep, model_path=mp, overrides=overrides, installation=inst).persisted_end
            trace = run(drive, mode, keep_fix=keep, model_path=mp, overrides=overrides, installation=inst, saved=saved)
            t_est, ned_est = antenna_track(trace, origin)
            err = metrics.horizontal_errors(t_est, ned_est, t_fix, ned_truth)
            runs.append(OutageRun(drive.name, seq, mode, outs, t_fix, err, ned_est, t_est, trace))
            drive_info.setdefault(drive.name, {"name": drive.name, "first_fix_s": first_fix, "end_s": drive.t_span_s[1],
                                               "installation": trace.installation})  # fmt: skip
            if mode == "pseudo_odo":
                drive_info[drive.name]["model"] = str(_model_of(drive, model_path, model_for))
            for o in outs:
                row = metrics.outage_row(
                    drive.name, o, t_fix, err, drive.speed_ref.t_s, drive.speed_ref.speed_mps, trace.t_bus_s, trace.bus_speed_mps
                )
                row["since_first_fix_s"] = o.start_s - first_fix
                rows[mode].append(row)
            maxima = [r["max_h_err_m"] for r in rows[mode][-len(outs) :] if r["max_h_err_m"] is not None]
            worst = f"{max(maxima):.2f} m" if maxima else "- (no solution in the outage)"
            progress(
                f"[{k}/{n_runs}] {drive.name} seq {seq} ({len(outs)} outage{'s' if len(outs) != 1 else ''}) {mode}: "
                f"max error {worst}, {time.perf_counter() - t0:.1f} s"
            )
    use = metrics.comparable(rows)
    doc: dict[str, Any] = {"modes": {m: metrics.mode_summary(rows[m], use) for m in modes}}
    ref = doc["modes"].get("nhc", {}).get("rms_max_h_err_m")
    doc["reduction_vs_nhc_pct"] = {
        m: metrics.reduction_pct(ref, doc["modes"][m]["rms_max_h_err_m"]) for m in modes if m != "nhc"
    }
    doc["schedule"] = {"outage_s": outage_s, "period_s": period_s, "offsets_s": list(offsets_s)}
    doc["installation"] = installation
    doc["box_state"] = box_state
    doc["drives"] = list(drive_info.values())
    doc["drives_without_outages"] = skipped
    doc["runtime_s"] = time.perf_counter() - t_all
    return OutageResult(doc, runs, truth)
