#!/usr/bin/env python3
"""OdoNet evaluation on data the scored model never saw.

    .venv/bin/python tools/odonet_eval.py --out out/odonet_eval            # everything (about 15 min on 2 cores)
    .venv/bin/python tools/odonet_eval.py --parts lodo single --reuse       # reuse the models trained before

Parts:
- ``lodo``: leave-one-drive-out over the WID drives: each scored by a model trained on the other
  WID drives and the other vehicle's drive (never on the scored drive);
- ``single``: gnssimu_drive0708a scored on its last 90 s by a model trained on everything else
  (WID + 0708a without its last 90 s, one window length of guard);
- ``cross``: a model trained on one vehicle only, scored on the other (WID -> 0708a, 0708a -> WID);
- ``robust``: the paper's Fig. 9-10: RMSE of the lodo/single models against an added pitch or heading
  mounting error (0-15 deg) applied to the test windows, with and without bias compensation;
- ``filters``: every post-filter on the pooled unseen predictions: RMSE, MAE, delay;
- ``adapt``: the WID-only model fine-tuned on the first 1, 2, 3 minutes of gnssimu_drive0708a with a
  GNSS label (the navigation filter's GNSS-aided forward speed when it runs, else the RTK velocity
  projected on the vehicle's forward axis; never speed_ref), scored on the last 90 s against speed_ref.

Scores use the exported ONNX model through onnxruntime (the daemon's path). Truth = speed_ref.csv at
the window end; figures against the cleaned reference (spikes removed) are given beside them.
Writes ``report.json`` and PNG plots to ``--out``; prints tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np


from odonetlab.training import export, pipeline
from odonetlab.training.train import Segment, TrainConfig, train

from odonetd.nav.rotation import euler_to_dcm
from odonetlab.speed import metrics
from odonetd.speed.config import ModelConfig, SpeedConfig
from odonetlab.speed.dataset import CleanedDrive, windows_at
from odonetd.speed.labels import StoreData
from odonetd.speed.model import OdoNetModel

CAR2 = "gnssimu_drive0708a"
TEST_TAIL_S = 90.0
DEFAULT_FILTER = SpeedConfig().postfilter
DEFAULT_ZV = "filtered"  # the daemon's standstill source


def log(*a):
    print(*a, flush=True)


# ------------------------------------------------------------------------------ training/caching


def get_model(work: Path, tag: str, cds: dict[str, CleanedDrive], names: list[str], t_range: dict | None, cfg: TrainConfig, reuse: bool) -> OdoNetModel:
    d = work / "models" / tag
    if not (reuse and (d / "odonet.json").is_file()):
        log(f"== training {tag} on {', '.join(names)}")
        res = train(pipeline.segments(cds, names, t_range), None, cfg, log=lambda *a: None)
        sub = {n: cds[n] for n in names}
        pipeline.write_model(res, sub, d, f"tools/odonet_eval.py ({tag})", extra={"eval_tag": tag, "t_range": t_range})
        log(f"   best epoch {res.best_epoch}, validation RMSE {res.best_val_rmse:.3f} m/s, {res.seconds:.0f} s")
    return OdoNetModel.load(d / "odonet.onnx", d / "odonet.json", ModelConfig())


# ------------------------------------------------------------------------------ tables


def fmt_block(name: str, r: dict) -> str:
    z = r["zero_velocity"]
    return (
        f"{name:<22} {r['samples']:>6} raw {r['raw']['rmse']:.3f}/{r['raw']['mae']:.3f}  filt {r['filtered']['rmse']:.3f}/"
        f"{r['filtered']['mae']:.3f}  ZV tp {z['tp']} fp {z['fp']} tn {z['tn']} fn {z['fn']} "
        f"P {z['precision'] * 100 if z['precision'] == z['precision'] else float('nan'):.1f}% "
        f"R {z['recall'] * 100 if z['recall'] == z['recall'] else float('nan'):.1f}%"
    )


def score_set(scored: list[pipeline.Scored], title: str, filt: str = DEFAULT_FILTER, zv: str = DEFAULT_ZV) -> dict:
    log(f"\n{title} (filter {filt}, zero velocity from {zv}; RMSE/MAE m/s against speed_ref | cleaned reference)")
    out = {"drives": [], "filter": filt, "zero_velocity_from": zv}
    for s in scored + ([pipeline.pool_scored(scored)] if len(scored) > 1 else []):
        r = pipeline.report(s, filt, zv, "ref")
        rc = pipeline.report(s, filt, zv, "clean")
        r["name"] = s.name
        r["against_cleaned_reference"] = {k: rc[k] for k in ("raw", "filtered", "zero_velocity")}
        zc = rc["zero_velocity"]
        log(fmt_block(s.name, r) + f"  | clean raw {rc['raw']['rmse']:.3f} filt {rc['filtered']['rmse']:.3f} "
            f"ZV P {zc['precision'] * 100:.1f}% R {zc['recall'] * 100:.1f}%")
        if s.name == "overall":
            out["overall"] = r
        else:
            out["drives"].append(r)
    last = out.get("overall") or out["drives"][-1]
    log("   bins (filtered, vs speed_ref): " + "  ".join(f"{b['lo']:g}-{b['hi']:g}: n {b['n']} rmse {b['rmse']:.3f}" for b in last["bins"] if b["n"]))
    return out


# ------------------------------------------------------------------------------ plots


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_series(scored: list[pipeline.Scored], path: Path, filt: str) -> None:
    plt = _plt()
    fig, axes = plt.subplots(len(scored), 1, figsize=(11, 2.3 * len(scored)), squeeze=False)
    for ax, s in zip(axes[:, 0], scored):
        t = s.t_s - s.t_s[0]
        ax.plot(t, s.truth, "k-", lw=1, label="speed_ref")
        ax.plot(t, s.raw, "-", lw=0.5, alpha=0.6, label="raw")
        ax.plot(t, s.filtered[filt], "-", lw=1, label=filt)
        ax.set_ylabel("m/s")
        ax.set_title(s.name, fontsize=9)
        ax.grid(True)
    axes[0, 0].legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("s")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_robust(curves: dict, path: Path) -> None:
    plt = _plt()
    kinds = [k for k in ("pitch", "heading", "roll") if k in curves]
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 4))
    for ax, kind in zip(np.atleast_1d(axes), kinds):
        for key, lab in (("bias_compensated", "biases compensated"), ("no_bias_compensation", "no bias compensation")):
            if key not in curves[kind]:
                continue
            c = curves[kind][key]
            ax.plot(c["deg"], c["rmse_raw"], "o-", label=f"raw, {lab}")
            ax.plot(c["deg"], c["rmse_filtered"], "s--", label=f"filtered, {lab}")
        ax.set_xlabel(f"added {kind} mounting error (deg)")
        ax.set_ylabel("speed RMSE (m/s)")
        ax.grid(True)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------------ parts


def part_lodo(cds, work, cfg, reuse):
    wid = [n for n in cds if n.startswith("wid")]
    scored, models = [], {}
    for test in wid:
        names = [n for n in cds if n != test]
        m = get_model(work, f"lodo-{test}", cds, names, None, cfg, reuse)
        models[test] = m
        scored.append(pipeline.predict_drive(m.predict_batch, cds[test]))
    return scored, models


def part_single(cds, work, cfg, reuse):
    tr, te = pipeline.tail_range(cds[CAR2], TEST_TAIL_S, pipeline.DEFAULT_TRAIN.arch.window)
    m = get_model(work, f"single-{CAR2}", cds, list(cds), {CAR2: tr}, cfg, reuse)
    return pipeline.predict_drive(m.predict_batch, cds[CAR2], t_range=te), m, te


def part_cross(cds, work, cfg, reuse):
    wid = [n for n in cds if n.startswith("wid")]
    m_w = get_model(work, "wid-only", cds, wid, None, cfg, reuse)
    s_w = pipeline.predict_drive(m_w.predict_batch, cds[CAR2])
    m_c = get_model(work, "car2-only", cds, [CAR2], None, cfg, reuse)
    s_c = [pipeline.predict_drive(m_c.predict_batch, cds[n]) for n in wid]
    return s_w, s_c, m_w


def perturbed(cd: CleanedDrive, kind: str, deg: float, bias: bool) -> CleanedDrive:
    """The test drive as a wrongly mounted / uncompensated box would clean it."""
    a = np.radians(deg)
    R = euler_to_dcm(np.array({"roll": [a, 0.0, 0.0], "pitch": [0.0, a, 0.0], "heading": [0.0, 0.0, a]}[kind]))
    x = cd.x.astype(float).copy()
    if not bias:  # the biases were not subtracted: add them back, rotated into the vehicle frame
        C = cd.compensation.C_bv
        x[:, :3] += np.asarray(cd.compensation.gyro_bias_b) @ C.T
        x[:, 3:] += np.asarray(cd.compensation.accel_bias_b) @ C.T
    x[:, :3] = x[:, :3] @ R.T
    x[:, 3:] = x[:, 3:] @ R.T
    return dataclasses.replace(cd, x=x.astype(np.float32))


def part_robust(cds, lodo_models, single, degs=(0, 1, 2, 3, 5, 8, 12, 15), roll_degs=(0, 10, 30, 90, 180)):
    """RMSE (pooled over the unseen WID drives and the 0708a tail) against an added mounting error
    (pitch, heading: with and without bias compensation; roll: with)."""
    out = {}
    s_model, te = single
    for kind in ("pitch", "heading", "roll"):
        out[kind] = {}
        for bias in (True, False) if kind != "roll" else (True,):
            degs_k = roll_degs if kind == "roll" else degs
            rr, rf = [], []
            for deg in degs_k:
                items = []
                for n, m in lodo_models.items():
                    items.append(pipeline.predict_drive(m.predict_batch, perturbed(cds[n], kind, deg, bias)))
                items.append(pipeline.predict_drive(s_model.predict_batch, perturbed(cds[CAR2], kind, deg, bias), t_range=te))
                p = pipeline.pool_scored(items)
                rr.append(metrics.rmse(p.raw, p.truth))
                rf.append(metrics.rmse(p.filtered[DEFAULT_FILTER], p.truth))
            key = "bias_compensated" if bias else "no_bias_compensation"
            out[kind][key] = {"deg": list(degs_k), "rmse_raw": rr, "rmse_filtered": rf}
            log(f"robust {kind:<7} {key:<22} " + " ".join(f"{d}deg:{r:.2f}/{f:.2f}" for d, r, f in zip(degs_k, rr, rf)))
    return out


def lag_s(est: np.ndarray, ref: np.ndarray, rate: float = 50.0, max_lag: int = 100) -> float:
    """Delay (s) of ``est`` behind ``ref`` maximising the normalised correlation of their
    changes (first differences smoothed over 0.2 s, so the level offsets do not count)."""
    ok = np.isfinite(est) & np.isfinite(ref)
    k10 = np.ones(10) / 10.0
    e = np.convolve(np.diff(np.where(ok, est, 0.0)), k10, "same")
    t = np.convolve(np.diff(np.where(ok, ref, 0.0)), k10, "same")
    best, arg = -np.inf, 0
    for k in range(0, max_lag + 1):
        a, b = e[k:], t[: len(t) - k]
        c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
        if c > best:
            best, arg = c, k
    return arg / rate


def part_filters(scored: list[pipeline.Scored]) -> dict:
    from odonetlab.training.postfilters import design_fir_lowpass, response_edges

    p = pipeline.pool_scored(scored)
    out = {}
    log("\nfilters on the pooled unseen predictions (vs speed_ref | vs cleaned reference), delay by cross-correlation")
    for k in pipeline.FILTERS:
        f = p.filtered[k]
        lags = [lag_s(s.filtered[k], s.truth_clean) for s in scored]
        lags_raw = [lag_s(s.filtered[k], s.raw) for s in scored]
        z = metrics.zero_velocity_confusion(p.zero[k], p.truth)
        out[k] = {
            "rmse": metrics.rmse(f, p.truth), "mae": metrics.mae(f, p.truth),
            "rmse_clean": metrics.rmse(f, p.truth_clean), "mae_clean": metrics.mae(f, p.truth_clean),
            "lag_s_median": float(np.median(lags)), "lag_behind_raw_s_median": float(np.median(lags_raw)), "zero_velocity": z,
        }
        log(f"  {k:<11} rmse {out[k]['rmse']:.3f} mae {out[k]['mae']:.3f} | {out[k]['rmse_clean']:.3f} {out[k]['mae_clean']:.3f}"
            f"  lag vs reference {out[k]['lag_s_median']:.2f} s, behind raw {out[k]['lag_behind_raw_s_median']:.2f} s  ZV P {z['precision'] * 100:.1f}% R {z['recall'] * 100:.1f}%")
    z = metrics.zero_velocity_confusion(np.concatenate([s.raw < 0.1 for s in scored]), p.truth)
    out["zero_velocity_from_raw"] = z
    log(f"  zero velocity from the raw speed: P {z['precision'] * 100:.1f}% R {z['recall'] * 100:.1f}%")
    for order in (64, 24):
        e = response_edges(design_fir_lowpass(order, 0.1, 50.0), 50.0)
        out[f"fir{order}_response"] = e
        log(f"  FIR order {order}, 0.1 Hz design at 50 Hz: -3 dB at {e['f_3db_hz']:.3f} Hz, -20 dB at {e['f_20db_hz']:.3f} Hz, "
            f"delay {e['delay_s']:.2f} s")
    return out


def part_filter_grid(out_dir: Path) -> dict:
    """A coarse grid over the Kalman filters' noise settings on the saved unseen predictions
    (scored_*.npz of lodo and single): RMSE against the cleaned reference, pooled."""
    import itertools

    from odonetlab.training.postfilters import KalmanSpeed
    from odonetd.speed.postfilter import KalmanImuSpeed, filter_series

    files = sorted(out_dir.glob("scored_lodo_*.npz")) + sorted(out_dir.glob("scored_single_*.npz"))
    if not files:
        raise SystemExit(f"{out_dir}: no scored_*.npz (run the lodo and single parts first)")
    sets = [dict(np.load(f)) for f in files]

    def pooled(make) -> float:
        err = []
        for z in sets:
            y = filter_series(make(), z["raw"], z["f_forward"])
            err.append(y - z["truth_clean"])
        e = np.concatenate(err)
        return float(np.sqrt(np.nanmean(e**2)))

    out = {"kalman": [], "kalman_imu": []}
    for r, q in itertools.product((0.3, 0.5, 1.0, 2.0), (0.05, 0.2, 0.5, 2.0)):
        out["kalman"].append({"meas_sd": r, "accel_psd": q, "rmse_clean": pooled(lambda: KalmanSpeed(50.0, r, q))})
    for r, a, b in itertools.product((0.3, 0.5, 1.0, 2.0), (0.1, 0.3, 1.0), (1e-3, 1e-2, 1e-1)):
        out["kalman_imu"].append({"meas_sd": r, "accel_sd": a, "bias_psd": b, "rmse_clean": pooled(lambda: KalmanImuSpeed(50.0, r, a, b))})
    for k in out:
        out[k].sort(key=lambda d: d["rmse_clean"])
        log(f"filter grid {k}: best {out[k][0]}, worst {out[k][-1]}")
    return out


def gnss_forward_speed(cd: CleanedDrive, drive_path: Path, source: str = "auto") -> tuple[np.ndarray, np.ndarray, str]:
    """A GNSS label at the 50 Hz instants: (label, good mask, source).

    The navigation filter's forward speed when it runs plausibly over the drive; else the RTK
    velocity projected on the vehicle's forward axis (the vehicle heading from the IMU: the
    horizontal forward axis of C_bn C_bv^T integrated from the gyro and aligned to the GNSS
    course at speed; in practice the horizontal velocity, signed by that axis)."""
    from odonetd.data.drive import load_drive

    d = load_drive(drive_path)
    try:
        if source == "rtk":
            raise LookupError("RTK velocity asked for")
        from odonetlab.speed.dataset import run_navigator

        sols = run_navigator(d, cd.compensation.C_bv, every=2)
        ts = np.array([s.t_s for s in sols])
        sp = np.array([s.speed_mps for s in sols])
        aided = np.array([s.mode.value == "gnss_aided" for s in sols])
        lab = np.interp(cd.t_s, ts, sp)
        good = np.interp(cd.t_s, ts, aided.astype(float)) > 0.99
        ref = cd.speed_label
        ok = good & np.isfinite(ref)
        cover = ok.sum() / len(ref)
        if ok.sum() > 50 * 60 and np.sqrt(np.mean((lab[ok] - ref[ok]) ** 2)) < 0.3:
            return lab, good, f"navigator forward speed while GNSS-aided ({cover:.0%} of the drive)"
        log(f"   navigator speed not plausible here (rms vs reference {np.sqrt(np.mean((lab[ok] - ref[ok]) ** 2)):.2f} m/s over {ok.sum()} samples); using the RTK velocity")
    except Exception as exc:  # the navigator is another helper's module: fall back, say why
        log(f"   navigator unavailable ({type(exc).__name__}: {exc}); using the RTK velocity")
    g = d.gnss
    ok = np.all(np.isfinite(g.v_n), axis=1)
    vn = np.column_stack([np.interp(cd.t_s, g.t_s[ok], g.v_n[ok, k]) for k in range(3)])
    fix = np.interp(cd.t_s, g.t_s, (g.fix == 1).astype(float)) > 0.99
    # forward axis in NED: course of the velocity; the projection of v_n on the vehicle's forward
    # axis is |v_h| cos(side slip) + v_d sin(pitch) ~ the horizontal speed plus the along-slope part
    vh = np.hypot(vn[:, 0], vn[:, 1])
    theta = np.arctan2(-vn[:, 2], np.maximum(vh, 1e-3))
    fwd = vh * np.cos(theta) - vn[:, 2] * np.sin(theta)
    return fwd, fix, "RTK velocity projected on the forward axis (course and slope of the GNSS velocity)"


def part_adapt(cds, work, cfg, reuse, minutes=(1.0, 2.0, 2.9)):
    from odonetlab.training import finetune as ft

    wid = [n for n in cds if n.startswith("wid")]
    base = get_model(work, "wid-only", cds, wid, None, cfg, reuse)
    cd = cds[CAR2]
    _, te = pipeline.tail_range(cd, TEST_TAIL_S, pipeline.DEFAULT_TRAIN.arch.window)
    before = pipeline.predict_drive(base.predict_batch, cd, t_range=te)
    res = {"test": f"last {TEST_TAIL_S:g} s of {CAR2} against speed_ref", "before": pipeline.report(before, DEFAULT_FILTER, DEFAULT_ZV)}
    log(f"\nadaptation: WID-only model on the last {TEST_TAIL_S:g} s of {CAR2}: raw {res['before']['raw']['rmse']:.3f} filtered {res['before']['filtered']['rmse']:.3f} m/s")
    for source in ("auto", "rtk"):
        lab, good, src = gnss_forward_speed(cd, pipeline.DEFAULT_DRIVES / CAR2, source)
        key = "navigator" if src.startswith("navigator") else "rtk_projection"
        if key in res:
            continue
        res[key] = _adapt_runs(cd, te, lab, good, src, work, minutes, ft)
    return res


def _adapt_runs(cd, te, lab, good, src, work, minutes, ft):
    import shutil
    import tempfile

    out = {"label_source": src, "after": []}
    log(f"  label: {src}")
    t0 = cd.t_s[0]
    for mins in minutes:
        sel = (cd.t_s < t0 + 60.0 * mins) & (cd.t_s < te[0] - 1.0) & good & np.isfinite(lab)
        data = StoreData(cd.t_s[sel], cd.x[sel], lab[sel].astype(np.float32), np.full(sel.sum(), 0.05, np.float32))
        tmp = Path(tempfile.mkdtemp(prefix="odonet-adapt-", dir=work))
        for f in ("odonet.onnx", "odonet.pt", "odonet.json"):
            shutil.copy2(work / "models" / "wid-only" / f, tmp / f)
        try:
            r = ft.finetune(Path("(in memory)"), tmp, data=data, log=lambda *a: None, command=f"tools/odonet_eval.py adapt {mins} min")
        except ValueError as exc:
            out["after"].append({"minutes": mins, "samples": int(sel.sum()), "written": False, "error": str(exc)})
            log(f"  {mins:.1f} min of driving ({sel.sum()} labelled samples): {exc}")
            shutil.rmtree(tmp)
            continue
        m = OdoNetModel.load(tmp / "odonet.onnx", tmp / "odonet.json", ModelConfig())
        after = pipeline.predict_drive(m.predict_batch, cd, t_range=te)
        rep = pipeline.report(after, DEFAULT_FILTER, DEFAULT_ZV)
        out["after"].append({"minutes": mins, "samples": int(sel.sum()), "written": r.written, "holdout_old": r.old_rmse, "holdout_new": r.new_rmse, **rep})
        log(f"  {mins:.1f} min of driving ({sel.sum()} labelled samples): held-back {r.old_rmse:.3f} -> {r.new_rmse:.3f} ({'written' if r.written else 'refused'}); "
            f"test raw {rep['raw']['rmse']:.3f} filtered {rep['filtered']['rmse']:.3f} m/s")
        shutil.rmtree(tmp)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=Path, default=pipeline.DEFAULT_DRIVES)
    ap.add_argument("--out", type=Path, default=pipeline.REPO / "out" / "odonet_eval")
    ap.add_argument("--parts", nargs="*", default=["lodo", "single", "cross", "filters", "robust", "adapt"])
    ap.add_argument("--reuse", action="store_true", help="reuse models already trained in --out/models")
    ap.add_argument("--epochs", type=int, default=pipeline.DEFAULT_TRAIN.epochs)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = dataclasses.replace(pipeline.DEFAULT_TRAIN, epochs=args.epochs)
    t0 = time.perf_counter()
    cds = pipeline.clean_all(args.drives, log=lambda *a: None)
    rep_path = args.out / "report.json"
    report = json.loads(rep_path.read_text()) if rep_path.is_file() else {}
    report["train_config"] = cfg.to_dict()
    parts = set(args.parts)
    lodo_scored = lodo_models = single = None
    if parts & {"lodo", "filters", "robust"}:
        lodo_scored, lodo_models = part_lodo(cds, args.out, cfg, args.reuse or "lodo" not in parts)
        for s_ in lodo_scored:
            s_.save(args.out / f"scored_lodo_{s_.name}.npz")
        if "lodo" in parts:
            report["lodo"] = score_set(lodo_scored, "leave-one-drive-out over WID")
            plot_series(lodo_scored, args.out / "lodo_series.png", DEFAULT_FILTER)
    if parts & {"single", "filters", "robust"}:
        s, m, te = part_single(cds, args.out, cfg, args.reuse or "single" not in parts)
        single = (m, te)
        s.save(args.out / f"scored_single_{s.name}.npz")
        if "single" in parts:
            report["single"] = score_set([s], f"{CAR2}: last {TEST_TAIL_S:g} s, model trained without them")
            plot_series([s], args.out / "single_series.png", DEFAULT_FILTER)
        if lodo_scored is not None:  # --parts single alone scores the tail only
            report["unseen_pooled"] = score_set(lodo_scored + [s], "all unseen data pooled (lodo + 0708a tail)")
    if "cross" in parts:
        s_w, s_c, _ = part_cross(cds, args.out, cfg, args.reuse)
        report["cross_wid_to_car2"] = score_set([s_w], "cross-vehicle: trained on WID only, scored on 0708a")
        report["cross_car2_to_wid"] = score_set(s_c, "cross-vehicle: trained on 0708a only, scored on WID")
    if "filters" in parts:
        report["filters"] = part_filters(lodo_scored + [pipeline.predict_drive(single[0].predict_batch, cds[CAR2], t_range=single[1])])
    if "filtergrid" in parts:
        report["filter_grid"] = part_filter_grid(args.out)
    if "robust" in parts:
        report["robustness"] = part_robust(cds, lodo_models, single)
        plot_robust(report["robustness"], args.out / "robustness.png")
    if "adapt" in parts:
        report["adaptation"] = part_adapt(cds, args.out, cfg, args.reuse)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    rep_path.write_text(json.dumps(report, indent=2, default=float) + "\n")
    log(f"\nwrote {rep_path} ({report['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
