"""Position error metrics of the outage evaluation (the paper's Table VI and Fig. 12).

- The estimate is the filter's IMU position and attitude; the point compared is the GNSS antenna,
  ``r_ant = r_imu + C_bn C_bv^T l_v`` (Groves 2013 eq. 14.4 with the lever arm ``l_v`` from the
  IMU to the antenna in the vehicle frame), against the drive's own GNSS positions (the ones removed
  during the outage), in a local NED frame (exact, through ECEF).
- The estimate is linearly interpolated in that frame to each fix time; the horizontal error is
  ``hypot(dN, dE)``. Per outage: the maximum over the fixes inside it (``max_h_err_m``); over
  outages: the RMS of those maxima (``rms_max_h_err_m``, the paper's figure) and the mean share of
  the distance travelled (``100 * max / distance``; outages shorter than :data:`MIN_DISTANCE_M`
  travelled give ``null`` and are left out of the mean, since a parked car divides by nearly 0).
- The distance travelled in an outage is the integral of the reference speed over it (positions
  would add their noise, about a centimetre per fix, to the length of a standstill).
- ``bus_speed_rmse``: the error of the speed the daemon puts on CAN against the reference speed,
  at the speed frames' times inside the outage; pooled over all outage samples for the mode.

Speed metrics (RMSE, MAE, bins, zero-velocity confusion) are :mod:`odonetlab.speed.metrics`.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from odonetd.nav import earth
from odonetlab.evaluation.schedule import Outage
from odonetlab.speed import metrics as speed_metrics

Array = np.ndarray

MIN_DISTANCE_M = 10.0  # outages travelling less are left out of mean_pct_of_distance
MAX_INTERP_GAP_S = 0.5  # an estimate is not interpolated across a gap longer than this


def llh_to_ecef_many(llh: Array) -> Array:
    """(N, 3) ECEF positions of (N, 3) geodetic positions (rad, rad, m)."""
    llh = np.atleast_2d(np.asarray(llh, dtype=float))
    lat, lon, h = llh[:, 0], llh[:, 1], llh[:, 2]
    s = np.sin(lat)
    R_N = earth.A_M / np.sqrt(1.0 - earth.E2 * s * s)
    return np.column_stack(
        [(R_N + h) * np.cos(lat) * np.cos(lon), (R_N + h) * np.cos(lat) * np.sin(lon), (R_N * (1.0 - earth.E2) + h) * s]
    )


def local_ned(llh: Array, llh0: Array) -> Array:
    """(N, 3) NED offsets of ``llh`` (N, 3) from the origin ``llh0`` (exact, through ECEF)."""
    llh0 = np.asarray(llh0, dtype=float)
    r = llh_to_ecef_many(llh) - llh_to_ecef_many(llh0[None, :])[0]
    return r @ earth.C_ne(llh0[0], llh0[1])


def antenna_ned(ned_imu: Array, C_bn: Array, C_bv: Array, lever_v: Array) -> Array:
    """Antenna positions ``r_imu + C_bn C_bv^T l_v`` (N, 3) from IMU positions in a local NED frame.

    ``C_bn`` is (N, 3, 3); ``C_bv`` is (3, 3) or (N, 3, 3) (the mounting estimate may change);
    ``lever_v`` (3,) from the IMU to the antenna, vehicle frame (forward, right, down). Over the few
    kilometres of a drive the local frame's rotation against each sample's own NED is below 1e-3 rad,
    i.e. under a millimetre on a lever arm of a metre.
    """
    ned_imu = np.asarray(ned_imu, dtype=float)
    C_bn = np.asarray(C_bn, dtype=float)
    C_bv = np.asarray(C_bv, dtype=float)
    lever_v = np.asarray(lever_v, dtype=float)
    if C_bv.ndim == 2:
        l_b = C_bv.T @ lever_v
        l_n = np.einsum("nij,j->ni", C_bn, l_b)
    else:
        l_b = np.einsum("nji,j->ni", C_bv, lever_v)
        l_n = np.einsum("nij,nj->ni", C_bn, l_b)
    return ned_imu + l_n


def interpolate_track(t_est: Array, ned_est: Array, t_query: Array, max_gap_s: float = MAX_INTERP_GAP_S) -> Array:
    """``ned_est`` (N, 3) at ``t_est`` linearly interpolated to ``t_query``; nan outside the track and
    where the two neighbouring estimates are more than ``max_gap_s`` apart."""
    t_est = np.asarray(t_est, dtype=float)
    ned_est = np.asarray(ned_est, dtype=float)
    t_query = np.asarray(t_query, dtype=float)
    out = np.full((t_query.size, ned_est.shape[1]), np.nan)
    ok_est = np.all(np.isfinite(ned_est), axis=1) & np.isfinite(t_est)
    t_e, p_e = t_est[ok_est], ned_est[ok_est]
    if t_e.size < 2:
        return out
    j = np.searchsorted(t_e, t_query, side="right")
    inside = (j > 0) & (j < t_e.size) | (t_query == t_e[-1])
    j = np.clip(j, 1, t_e.size - 1)
    gap = t_e[j] - t_e[j - 1]
    inside &= gap <= max_gap_s
    for k in range(ned_est.shape[1]):
        out[:, k] = np.interp(t_query, t_e, p_e[:, k])
    out[~inside] = np.nan
    return out


def horizontal_errors(t_est: Array, ned_est: Array, t_truth: Array, ned_truth: Array) -> Array:
    """Horizontal distance (m) between the interpolated estimate and each truth point (nan where none)."""
    at = interpolate_track(t_est, ned_est, t_truth)
    d = at[:, :2] - np.asarray(ned_truth, dtype=float)[:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def distance_travelled(t_ref: Array, speed_ref: Array, start_s: float, end_s: float, step_s: float = 0.02) -> float:
    """Integral of the reference speed over ``[start_s, end_s]`` (negative speeds count as 0)."""
    t_ref = np.asarray(t_ref, dtype=float)
    v = np.asarray(speed_ref, dtype=float)
    ok = np.isfinite(v)
    t_ref, v = t_ref[ok], np.maximum(v[ok], 0.0)
    if t_ref.size < 2 or end_s <= start_s:
        return 0.0
    n = max(2, int(math.ceil((end_s - start_s) / step_s)) + 1)
    tt = np.linspace(start_s, end_s, n)
    vv = np.interp(tt, t_ref, v)
    return float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)))


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def outage_row(
    drive: str,
    outage: Outage,
    t_truth: Array,
    h_err: Array,
    t_ref: Array,
    speed_ref: Array,
    t_bus: Array,
    bus_speed: Array,
) -> dict[str, Any]:
    """One outage's row of the issue-6 JSON (plus ``index``, ``end_s``, ``pct_of_distance``,
    ``fixes`` and ``bus_speed_samples``).

    ``h_err`` are the horizontal errors at the truth times ``t_truth`` (all of the drive's fixes);
    ``bus_speed`` the CAN speed at ``t_bus`` (nan where the frame said not available).
    """
    t_truth = np.asarray(t_truth, dtype=float)
    h_err = np.asarray(h_err, dtype=float)
    sel = outage.contains(t_truth) & np.isfinite(h_err)
    max_err = float(np.max(h_err[sel])) if sel.any() else float("nan")
    dist = distance_travelled(t_ref, speed_ref, outage.start_s, outage.end_s)
    t_bus = np.asarray(t_bus, dtype=float)
    bus_speed = np.asarray(bus_speed, dtype=float)
    in_out = outage.contains(t_bus)
    truth_bus = np.interp(t_bus[in_out], t_ref, speed_ref, left=np.nan, right=np.nan) if in_out.any() else np.zeros(0)
    est_bus = bus_speed[in_out]
    n_bus = int(np.sum(np.isfinite(truth_bus) & np.isfinite(est_bus)))
    pct = 100.0 * max_err / dist if dist >= MIN_DISTANCE_M and math.isfinite(max_err) else float("nan")
    return {
        "drive": drive,
        "sequence": int(outage.sequence),
        "index": int(outage.index),
        "start_s": float(outage.start_s),
        "end_s": float(outage.end_s),
        "distance_m": dist,
        "max_h_err_m": _finite_or_none(max_err),
        "pct_of_distance": _finite_or_none(pct),
        "fixes": int(sel.sum()),
        "bus_speed_rmse": _finite_or_none(speed_metrics.rmse(est_bus, truth_bus)),
        "bus_speed_samples": n_bus,
    }


def rms(values: Iterable[float | None]) -> float | None:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return float(np.sqrt(np.mean(v * v))) if v.size else None


def mode_summary(rows: Sequence[Mapping[str, Any]], use: Sequence[bool] | None = None) -> dict[str, Any]:
    """``{"outages", "rms_max_h_err_m", "mean_pct_of_distance", "bus_speed_rmse_in_outages", "outages_used"}``
    of one mode.

    All rows are listed; the figures are over the rows where ``use`` is True (default all), so that
    modes are compared on the same outages (an outage where some mode had no solution is left out
    of every mode's figures). The bus speed RMSE pools every sample (weights outages by their samples).
    """
    used = [r for i, r in enumerate(rows) if use is None or use[i]]
    pcts = [r["pct_of_distance"] for r in used if r.get("pct_of_distance") is not None]
    sq = n = 0.0
    for r in used:
        if r.get("bus_speed_rmse") is not None and r.get("bus_speed_samples"):
            sq += r["bus_speed_rmse"] ** 2 * r["bus_speed_samples"]
            n += r["bus_speed_samples"]
    return {
        "outages": [dict(r) for r in rows],
        "rms_max_h_err_m": rms(r["max_h_err_m"] for r in used),
        "mean_pct_of_distance": float(np.mean(pcts)) if pcts else None,
        "bus_speed_rmse_in_outages": float(math.sqrt(sq / n)) if n else None,
        "outages_used": len(used),
    }


def comparable(rows_by_mode: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[bool]:
    """Per outage (same order in every mode): True where every mode has a maximum error."""
    lists = list(rows_by_mode.values())
    if not lists:
        return []
    return [all(rs[i].get("max_h_err_m") is not None for rs in lists) for i in range(len(lists[0]))]


def reduction_pct(reference: float | None, value: float | None) -> float | None:
    """``100 * (1 - value / reference)``: how much smaller ``value`` is than ``reference``, in percent."""
    if reference is None or value is None or not math.isfinite(reference) or reference <= 0 or not math.isfinite(value):
        return None
    return 100.0 * (1.0 - value / reference)
