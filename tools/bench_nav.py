"""Per-IMU-sample cost of the navigation core: propagation plus the usual updates.

    .venv/bin/python tools/bench_nav.py [--seconds 120] [--nhc-interval 0]

A simulated urban drive (odonetd.sim, consumer MEMS IMU at 50 Hz, RTK fixes at 5 Hz, a wheel
speed at 50 Hz) is fed to a Navigator with NHC at every sample; the wall time of each
``add_imu`` call (which propagates and applies everything due at that sample) is measured with
``time.perf_counter_ns``. Prints median, p90, p99 and max in microseconds, for all samples and
split by what the sample carried (GNSS epoch or not).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from odonetd.nav import ekf, ins, updates  # noqa: E402
from odonetd.nav.config import LeverArmConfig, MountingConfig, NavConfig, NhcConfig  # noqa: E402
from odonetd.nav.navigator import Navigator  # noqa: E402
from odonetd.sim import GnssConfig, ImuErrors, simulate  # noqa: E402


def _pct(a: np.ndarray) -> str:
    return f"median {np.median(a):6.1f}  p90 {np.percentile(a, 90):6.1f}  p99 {np.percentile(a, 99):6.1f}  max {a.max():7.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nhc-interval", type=float, default=0.0, help="NHC interval s (0: every sample)")
    args = ap.parse_args()
    mount = np.radians([180.0, -5.0, 95.0])
    res = simulate("urban_loop", ImuErrors.consumer_mems(), GnssConfig(), mounting=mount, rate_hz=50.0, seed=1, convention="instant")
    la = res.lever_arms
    cfg = NavConfig(
        lever_arms=LeverArmConfig(gnss_antenna_v_m=la.antenna_from_imu_v, wheel_point_v_m=tuple(-np.asarray(la.imu_from_axle_v))),
        mounting=MountingConfig(euler_deg=tuple(np.degrees(mount)), status="coarse"),
        nhc=NhcConfig(interval_s=args.nhc_interval),
    )
    nav = Navigator(cfg)
    t, W, A = res.t_s, res.imu.omega_ib_b, res.imu.f_ib_b
    fixes = res.gnss
    spd = res.truth.speed_mps
    gi = 0
    cost = np.zeros(t.size)
    gnss_epoch = np.zeros(t.size, dtype=bool)
    for k in range(t.size):
        while gi < len(fixes) and fixes[gi].t_s <= t[k]:
            nav.add_gnss(fixes[gi])
            gi += 1
            gnss_epoch[k] = True
        nav.add_speed(t[k], spd[k] + 0.05 * np.sin(k), None, "wheel")
        nav.set_stationary(t[k], bool(spd[k] < 0.01))
        t0 = time.perf_counter_ns()
        nav.add_imu(t[k], W[k], A[k])
        cost[k] = (time.perf_counter_ns() - t0) / 1000.0
    moving = (spd > 0.5) & (np.arange(t.size) > 100)
    print(f"Navigator.add_imu, urban_loop {t[-1]:.0f} s at 50 Hz, NHC interval {args.nhc_interval} s, GNSS 5 Hz, wheel odometer 50 Hz")
    print(f"  all samples ({t.size}):          {_pct(cost[100:])}  us")
    print(f"  moving, no GNSS ({int((moving & ~gnss_epoch).sum())}):     {_pct(cost[moving & ~gnss_epoch])}  us")
    print(f"  moving, GNSS epoch ({int((moving & gnss_epoch).sum())}):   {_pct(cost[moving & gnss_epoch])}  us")
    h = nav.health
    print("  updates:", {k: v.accepted for k, v in h.updates.items()})

    # the pieces, for reference
    import timeit

    st = nav.state
    P = nav.covariance
    e = ekf.Ekf(P, np.full(ekf.N, 1e-8), 3600.0, 3600.0)
    i0 = ins.ImuSample.of(0.0, W[500], A[500])
    i1 = ins.ImuSample.of(0.02, W[501], A[501])
    inc = ins.increment(i0, i1, st.b_g, st.b_a)
    C = st.C_bn
    v_v, Hv = updates.wheel_velocity_v(st.v_n, C, nav.C_bv, np.zeros(3), np.array([-1.2, 0.0, 0.8]))
    y, H, r = updates.nhc(v_v, Hv, 0.1)
    n = 3000
    for name, fn in (
        ("ins.mechanise", lambda: ins.mechanise(st, inc, inc, 0.02)),
        ("Ekf.predict (19x19)", lambda: e.predict(st.llh[0], st.llh[2], st.v_n, C, (0.1, 0.2, -9.8), 0.02)),
        ("wheel_velocity_v + nhc", lambda: updates.nhc(*updates.wheel_velocity_v(st.v_n, C, nav.C_bv, np.zeros(3), np.array([-1.2, 0.0, 0.8])), 0.1)),
        ("Ekf.update (2 rows)", lambda: e.update(y * 0.0, H, r, 3.84)),
    ):
        us = timeit.timeit(fn, number=n) / n * 1e6
        print(f"  {name:26s} {us:6.1f} us")


if __name__ == "__main__":
    main()
