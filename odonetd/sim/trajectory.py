"""Truth trajectories of a car on the WGS-84 ellipsoid, from a scenario of driving segments.

The vehicle is described by smooth channels of time, each a constant plus a sequence of
non-overlapping C3 "smooth steps" (the septic polynomial S(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7,
whose first three derivatives vanish at both ends, so acceleration, jerk and angular acceleration
are continuous):

- ``V(t)``: forward speed of the rear-axle point (the wheel point), along the vehicle's x axis;
- ``psi(t)``: heading (yaw of the vehicle frame v = forward-right-down in local NED), the integral
  of a yaw-rate channel (turns ramp the yaw rate up, hold it, ramp it down);
- ``theta(t)``: pitch = road grade;
- ``phi(t) = -k_roll * V * psi_dot``: a small body roll towards the outside of a turn.

The motion is non-holonomic: the rear-axle point moves along the vehicle x axis only,
``v_n = C_vn @ [V, 0, 0]`` (no lateral or vertical velocity in the vehicle frame). All channel
values and derivatives are analytic, so velocities, accelerations and angular rates of any point
rigidly attached to the vehicle can be evaluated exactly at any time (:func:`point_state`);
only the rear-axle position is integrated numerically (4-node Gauss-Legendre per grid step,
fixed point over the earth radii, error far below a millimetre) and interpolated between grid
points with cubic Hermite polynomials (using the exact velocity).

Scenarios are lists of segments that follow one another in time (:class:`Scenario`); each
segment moves one channel (a speed change, a turn, a grade change) or holds them all. Named
scenarios: :func:`urban_loop`, :func:`highway`, :func:`hills`, :func:`stationary` and the
generator :func:`random_drive`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from odonetd.nav import earth

Array = np.ndarray

# Peak of S'(x) (at x = 1/2): a smooth step of height A over T has peak rate 35/16 * A / T.
PEAK_RATE = 35.0 / 16.0
DEFAULT_ORIGIN_LLH = (np.radians(48.137), np.radians(11.575), 520.0)  # a city, ellipsoidal height


# --------------------------------------------------------------------------------------------
# the smooth step and channels
# --------------------------------------------------------------------------------------------
def _septic(x: Array, order: int) -> Array:
    """S^(order)(x) of the septic smooth step on [0, 1] (0 outside for order >= 1).

    ``order = -1`` is the integral from 0 (equal to 1/2 at x = 1).
    """
    if order == -1:
        return x**5 * (7.0 - 14.0 * x + 10.0 * x**2 - 2.5 * x**3)
    if order == 0:
        return x**4 * (35.0 - 84.0 * x + 70.0 * x**2 - 20.0 * x**3)
    if order == 1:
        return 140.0 * x**3 * (1.0 - x) ** 3
    if order == 2:
        return 420.0 * x**2 * (1.0 - x) ** 2 * (1.0 - 2.0 * x)
    if order == 3:
        return 840.0 * x * (1.0 - x) * (1.0 - 5.0 * x + 5.0 * x**2)
    raise ValueError(f"septic step: derivative order {order} not available")


@dataclass(frozen=True)
class Channel:
    """``value(t) = v0 + sum_i amp_i * S((t - t0_i) / T_i)`` with non-overlapping steps."""

    v0: float
    t0: Array  # (K,) start times, increasing
    dur: Array  # (K,) durations > 0
    amp: Array  # (K,) heights

    @staticmethod
    def build(v0: float, steps: list[tuple[float, float, float]]) -> "Channel":
        steps = sorted(steps)
        t0 = np.array([s[0] for s in steps], dtype=float)
        dur = np.array([s[1] for s in steps], dtype=float)
        amp = np.array([s[2] for s in steps], dtype=float)
        if np.any(dur <= 0):
            raise ValueError("trajectory channel: a step has a non-positive duration")
        if t0.size > 1 and np.any(t0[1:] < t0[:-1] + dur[:-1] - 1e-9):
            raise ValueError("trajectory channel: steps overlap")
        return Channel(float(v0), t0, dur, amp)

    def integral(self, t: Array) -> Array:
        """``int_0^t value dt'`` (analytic)."""
        return self._antiderivative(np.asarray(t, dtype=float)) - self._antiderivative(np.zeros(1))[0]

    def _antiderivative(self, t: Array) -> Array:
        out = self.v0 * t
        if self.t0.size == 0:
            return out
        i = np.searchsorted(self.t0, t, side="right") - 1
        ic = np.clip(i, 0, None)
        started = i >= 0
        # completed steps before step i contribute amp * (t - t0 - T/2)
        done_amp = np.concatenate([[0.0], np.cumsum(self.amp)])
        done_mom = np.concatenate([[0.0], np.cumsum(self.amp * (self.t0 + 0.5 * self.dur))])
        out = out + np.where(started, done_amp[ic] * t - done_mom[ic], 0.0)
        x = np.where(started, (t - self.t0[ic]) / self.dur[ic], 0.0)
        cur = np.where(
            x < 1.0,
            self.amp[ic] * self.dur[ic] * _septic(np.clip(x, 0.0, 1.0), -1),
            self.amp[ic] * (t - self.t0[ic] - 0.5 * self.dur[ic]),
        )
        return out + np.where(started, cur, 0.0)

    def eval(self, t: Array, order: int = 0) -> Array:
        """The ``order``-th time derivative at ``t`` (order 0..3)."""
        t = np.asarray(t, dtype=float)
        if self.t0.size == 0:
            return np.full(t.shape, self.v0 if order == 0 else 0.0)
        i = np.searchsorted(self.t0, t, side="right") - 1  # the last step started at or before t
        ic = np.clip(i, 0, None)
        x = np.where(i >= 0, (t - self.t0[ic]) / self.dur[ic], 0.0)
        inside = (i >= 0) & (x < 1.0)
        xc = np.clip(x, 0.0, 1.0)
        if order == 0:
            done = np.concatenate([[0.0], np.cumsum(self.amp)])  # heights of steps before step i
            base = self.v0 + done[ic] * (i >= 0)
            return base + np.where(i >= 0, self.amp[ic] * _septic(xc, 0), 0.0)
        return np.where(inside, self.amp[ic] * _septic(xc, order) / self.dur[ic] ** order, 0.0)

    @property
    def final(self) -> float:
        return float(self.v0 + self.amp.sum())


# --------------------------------------------------------------------------------------------
# scenario description
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One piece of a drive. Build with :func:`accelerate`, :func:`brake`, :func:`cruise`,
    :func:`stop`, :func:`turn`, :func:`grade`, :func:`hill`."""

    kind: str  # "speed", "hold", "turn", "grade"
    duration_s: float = 0.0
    target: float = 0.0  # speed (m/s) for "speed", turn angle (rad) for "turn", grade (rad) for "grade"
    rate: float = 0.0  # peak acceleration for "speed" (m/s^2), radius for "turn" (m), 0 = use duration
    require_stopped: bool = False
    ramp_s: float = 0.0  # yaw-rate ramp of a turn


def accelerate(to_mps: float, accel_mps2: float = 1.5) -> Segment:
    """Change speed to ``to_mps`` with a peak longitudinal acceleration ``accel_mps2``."""
    if not 0.0 <= to_mps <= 60.0:
        raise ValueError(f"accelerate: speed {to_mps!r} m/s outside 0..60")
    if accel_mps2 <= 0.0:
        raise ValueError(f"accelerate: peak acceleration {accel_mps2!r} must be > 0")
    return Segment("speed", target=float(to_mps), rate=float(accel_mps2))


def brake(to_mps: float = 0.0, decel_mps2: float = 2.0) -> Segment:
    """Slow down to ``to_mps`` with a peak deceleration ``decel_mps2``."""
    return accelerate(to_mps, decel_mps2)


def cruise(duration_s: float) -> Segment:
    """Hold speed, heading and grade for ``duration_s``."""
    return Segment("hold", duration_s=float(duration_s))


def stop(duration_s: float) -> Segment:
    """Stand still (dwell) for ``duration_s``; the vehicle must already be stopped."""
    return Segment("hold", duration_s=float(duration_s), require_stopped=True)


def turn(angle_deg: float, radius_m: float | None = None, duration_s: float | None = None, ramp_s: float = 1.5) -> Segment:
    """Turn by ``angle_deg`` (positive = right, clockwise seen from above) at the current speed.

    The yaw rate ramps up smoothly over ``ramp_s``, holds, and ramps down over ``ramp_s`` (a
    clothoid-like entry and exit). Give the ``radius_m`` of the constant part (yaw rate =
    speed / radius) or the total ``duration_s`` (yaw rate = angle / (duration - ramp)).
    """
    if (radius_m is None) == (duration_s is None):
        raise ValueError("turn: give exactly one of radius_m or duration_s")
    if radius_m is not None and radius_m <= 0:
        raise ValueError(f"turn: radius {radius_m!r} m must be > 0")
    if duration_s is not None and duration_s <= 0:
        raise ValueError(f"turn: duration {duration_s!r} s must be > 0")
    if ramp_s <= 0:
        raise ValueError(f"turn: ramp {ramp_s!r} s must be > 0")
    return Segment(
        "turn",
        duration_s=float(duration_s or 0.0),
        target=float(np.radians(angle_deg)),
        rate=float(radius_m or 0.0),
        ramp_s=float(ramp_s),
    )


def grade(to_deg: float, duration_s: float = 5.0) -> Segment:
    """Change the road grade (vehicle pitch, positive = nose up, climbing) to ``to_deg``."""
    if abs(to_deg) > 20.0:
        raise ValueError(f"grade: {to_deg!r} deg is steeper than 20 deg")
    return Segment("grade", duration_s=float(duration_s), target=float(np.radians(to_deg)))


def hill(grade_deg: float, duration_s: float, ramp_s: float = 5.0) -> list[Segment]:
    """Drive over a hill: grade ramps to ``grade_deg``, holds, and ramps back to level."""
    hold = duration_s - 2.0 * ramp_s
    if hold < 0:
        raise ValueError(f"hill: duration {duration_s!r} s shorter than two ramps of {ramp_s!r} s")
    return [grade(grade_deg, ramp_s), cruise(hold), grade(0.0, ramp_s)]


@dataclass(frozen=True)
class Scenario:
    """A named sequence of segments starting at ``origin_llh`` (rad, rad, m) with heading
    ``heading0_rad``, speed ``speed0_mps`` and grade ``grade0_rad``."""

    name: str
    segments: tuple[Segment, ...]
    origin_llh: tuple[float, float, float] = DEFAULT_ORIGIN_LLH
    heading0_rad: float = 0.0
    speed0_mps: float = 0.0
    grade0_rad: float = 0.0
    k_roll_rad_per_mps2: float = 0.008  # body roll per m/s^2 of lateral acceleration (about 0.46 deg)
    lead_s: float = 0.0  # time before the first segment (held still / at speed0)


@dataclass(frozen=True)
class Trajectory:
    """A scenario compiled into channels (analytic) plus the integrated rear-axle position."""

    name: str
    duration_s: float
    speed: Channel
    yaw_rate: Channel  # heading = heading0 + its integral
    pitch: Channel
    k_roll: float
    heading0: float
    origin_llh: Array
    grid_t: Array = field(repr=False)  # integration grid
    grid_llh: Array = field(repr=False)  # (G, 3) rear-axle lat, lon, h on the grid
    grid_llh_dot: Array = field(repr=False)  # (G, 3) their exact rates


def compile_scenario(sc: Scenario) -> tuple[Channel, Channel, Channel, float]:
    """The channels (speed, yaw rate, pitch) and total duration of a scenario."""
    t = float(sc.lead_s)
    v = float(sc.speed0_mps)
    steps_v: list[tuple[float, float, float]] = []
    steps_psi: list[tuple[float, float, float]] = []
    steps_th: list[tuple[float, float, float]] = []
    th = float(sc.grade0_rad)
    for k, seg in enumerate(sc.segments):
        where = f"scenario {sc.name!r} segment {k} ({seg.kind})"
        if seg.kind == "speed":
            dv = seg.target - v
            if abs(dv) < 1e-9:
                continue
            dur = seg.duration_s or PEAK_RATE * abs(dv) / seg.rate
            steps_v.append((t, dur, dv))
            v = seg.target
        elif seg.kind == "hold":
            dur = seg.duration_s
            if dur < 0:
                raise ValueError(f"{where}: negative duration {dur!r}")
            if seg.require_stopped and v != 0.0:
                raise ValueError(f"{where}: stop while moving at {v} m/s (brake first)")
        elif seg.kind == "turn":
            if v < 0.5:
                raise ValueError(f"{where}: a turn needs a speed of at least 0.5 m/s, have {v}")
            angle = abs(seg.target)
            sign = 1.0 if seg.target >= 0 else -1.0
            ramp = seg.ramp_s
            if seg.duration_s:
                dur = seg.duration_s
                ramp = min(ramp, 0.5 * dur)
                rate = angle / (dur - ramp)
            else:
                rate = v / seg.rate
                if angle / rate < ramp:  # too short for a constant part: two ramps only
                    rate = angle / ramp
                dur = angle / rate + ramp
            # heading change = rate * (dur - ramp): each ramp contributes rate * ramp / 2
            steps_psi.append((t, ramp, sign * rate))
            steps_psi.append((t + dur - ramp, ramp, -sign * rate))
        elif seg.kind == "grade":
            dur = seg.duration_s
            if dur <= 0:
                raise ValueError(f"{where}: duration {dur!r} must be > 0")
            if abs(seg.target - th) > 1e-12:
                steps_th.append((t, dur, seg.target - th))
            th = seg.target
        else:
            raise ValueError(f"{where}: unknown segment kind")
        t += dur
    return (
        Channel.build(sc.speed0_mps, steps_v),
        Channel.build(0.0, steps_psi),
        Channel.build(sc.grade0_rad, steps_th),
        t,
    )


# --------------------------------------------------------------------------------------------
# kinematics
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleKinematics:
    """Rear-axle kinematics at times ``t`` (all (N,) or (N, 3) / (N, 3, 3))."""

    t_s: Array
    speed_mps: Array  # V
    accel_mps2: Array  # dV/dt
    euler_vn: Array  # (N, 3) roll, pitch, yaw of the vehicle in local NED
    C_vn: Array  # (N, 3, 3)
    omega_nv_v: Array  # (N, 3) angular rate of v relative to n, in v
    omega_nv_v_dot: Array  # (N, 3) its time derivative
    v_n: Array  # (N, 3) velocity of the rear-axle point
    v_n_dot: Array  # (N, 3) time derivative of the NED components of v_n


def euler_to_dcm_many(e: Array) -> Array:
    """Vectorised :func:`odonetd.nav.rotation.euler_to_dcm` for (N, 3) angles -> (N, 3, 3)."""
    r, p, y = e[:, 0], e[:, 1], e[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    C = np.empty((e.shape[0], 3, 3))
    C[:, 0, 0] = cp * cy
    C[:, 0, 1] = -cr * sy + sr * sp * cy
    C[:, 0, 2] = sr * sy + cr * sp * cy
    C[:, 1, 0] = cp * sy
    C[:, 1, 1] = cr * cy + sr * sp * sy
    C[:, 1, 2] = -sr * cy + cr * sp * sy
    C[:, 2, 0] = -sp
    C[:, 2, 1] = sr * cp
    C[:, 2, 2] = cr * cp
    return C


def kinematics(traj: Trajectory, t: Array) -> VehicleKinematics:
    t = np.asarray(t, dtype=float)
    V = np.maximum(traj.speed.eval(t, 0), 0.0)  # round-off of the summed steps
    Vd = traj.speed.eval(t, 1)
    Vdd = traj.speed.eval(t, 2)
    psi = traj.heading0 + traj.yaw_rate.integral(t)
    psid = traj.yaw_rate.eval(t, 0)
    psidd = traj.yaw_rate.eval(t, 1)
    psiddd = traj.yaw_rate.eval(t, 2)
    th = traj.pitch.eval(t, 0)
    thd = traj.pitch.eval(t, 1)
    thdd = traj.pitch.eval(t, 2)
    k = traj.k_roll
    # roll = -k * lateral acceleration (V * psi_dot), leaning out of the turn
    ph = -k * V * psid
    phd = -k * (Vd * psid + V * psidd)
    phdd = -k * (Vdd * psid + 2.0 * Vd * psidd + V * psiddd)
    euler = np.column_stack([ph, th, psi])
    C_vn = euler_to_dcm_many(euler)
    sph, cph, sth, cth = np.sin(ph), np.cos(ph), np.sin(th), np.cos(th)
    # ZYX Euler kinematics (Groves 2.58 inverse / Titterton 3.60): omega_nv_v
    wx = phd - psid * sth
    wy = thd * cph + psid * sph * cth
    wz = -thd * sph + psid * cph * cth
    wxd = phdd - psidd * sth - psid * cth * thd
    wyd = thdd * cph - thd * sph * phd + psidd * sph * cth + psid * (cph * phd * cth - sph * sth * thd)
    wzd = -thdd * sph - thd * cph * phd + psidd * cph * cth + psid * (-sph * phd * cth - cph * sth * thd)
    w = np.column_stack([wx, wy, wz])
    wd = np.column_stack([wxd, wyd, wzd])
    v_n = V[:, None] * C_vn[:, :, 0]
    # d/dt (C_vn [V,0,0]) = C_vn ([Vd,0,0] + omega_nv_v x [V,0,0]) = C_vn [Vd, V wz, -V wy]
    body = np.column_stack([Vd, V * wz, -V * wy])
    v_n_dot = np.einsum("nij,nj->ni", C_vn, body)
    return VehicleKinematics(t, V, Vd, euler, C_vn, w, wd, v_n, v_n_dot)


# --------------------------------------------------------------------------------------------
# position integration
# --------------------------------------------------------------------------------------------
_GL_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GL_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])


def _llh_rate(llh: Array, v_n: Array) -> Array:
    lat, h = llh[:, 0], llh[:, 2]
    R_M, R_N = earth.radii(lat)
    return np.column_stack([v_n[:, 0] / (R_M + h), v_n[:, 1] / ((R_N + h) * np.cos(lat)), -v_n[:, 2]])


def _hermite(t: Array, tg: Array, yg: Array, dyg: Array) -> Array:
    """Cubic Hermite interpolation of (G, 3) values ``yg`` with rates ``dyg`` at times ``t``."""
    i = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, tg.size - 2)
    h = tg[i + 1] - tg[i]
    s = ((t - tg[i]) / h)[:, None]
    h = h[:, None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * yg[i] + h10 * h * dyg[i] + h01 * yg[i + 1] + h11 * h * dyg[i + 1]


def build_trajectory(sc: Scenario, grid_dt_s: float = 0.02, t_pad_s: float = 1.0) -> Trajectory:
    """Compile ``sc`` and integrate the rear-axle position on a grid of ``grid_dt_s``.

    The grid covers ``[-t_pad_s, duration + t_pad_s]`` so that samples averaged over the
    interval before t = 0 and fixes at the very end are defined. Per grid interval the rates
    (lat, lon, h)' are integrated with 4-node Gauss-Legendre quadrature, the positions at the
    nodes taken from the cubic Hermite interpolant of the previous iterate (fixed point over the
    radii of curvature, which change by ~1e-7 per km: 3 iterations reach round-off).
    """
    speed, yaw_rate, pitch, dur = compile_scenario(sc)
    n = int(np.ceil((dur + 2 * t_pad_s) / grid_dt_s)) + 1
    tg = -t_pad_s + grid_dt_s * np.arange(n)
    half = 0.5 * grid_dt_s
    tn = (0.5 * (tg[1:] + tg[:-1])[:, None] + half * _GL_X[None, :]).ravel()
    origin = np.asarray(sc.origin_llh, dtype=float)
    shell = Trajectory(sc.name, dur, speed, yaw_rate, pitch, sc.k_roll_rad_per_mps2, float(sc.heading0_rad), origin, tg, np.zeros((n, 3)), np.zeros((n, 3)))
    vn_nodes = kinematics(shell, tn).v_n
    vn_grid = kinematics(shell, tg).v_n
    # Hermite basis at the node fractions (the same in every interval)
    sx = (0.5 * (_GL_X + 1.0))[None, :, None]
    h00, h10 = 2 * sx**3 - 3 * sx**2 + 1, (sx**3 - 2 * sx**2 + sx) * grid_dt_s
    h01, h11 = -2 * sx**3 + 3 * sx**2, (sx**3 - sx**2) * grid_dt_s
    i0 = int(np.argmin(np.abs(tg)))  # integrate from the grid point at t = 0
    llh = np.tile(origin, (n, 1))
    for _ in range(3):
        dots = _llh_rate(llh, vn_grid)
        nodes = h00 * llh[:-1, None, :] + h10 * dots[:-1, None, :] + h01 * llh[1:, None, :] + h11 * dots[1:, None, :]
        rate_nodes = _llh_rate(nodes.reshape(-1, 3), vn_nodes).reshape(n - 1, 4, 3)
        inc = half * np.einsum("k,nkj->nj", _GL_W, rate_nodes)
        cum = np.vstack([np.zeros((1, 3)), np.cumsum(inc, axis=0)])
        llh = origin + cum - cum[i0]
    dots = _llh_rate(llh, vn_grid)
    return Trajectory(sc.name, dur, speed, yaw_rate, pitch, sc.k_roll_rad_per_mps2, float(sc.heading0_rad), origin, tg, llh, dots)


def axle_llh(traj: Trajectory, t: Array) -> Array:
    """Rear-axle geodetic position at arbitrary times (cubic Hermite between grid points)."""
    t = np.asarray(t, dtype=float)
    if t.size and (t.min() < traj.grid_t[0] or t.max() > traj.grid_t[-1]):
        raise ValueError(
            f"trajectory {traj.name!r}: time {t.min():.3f}..{t.max():.3f} s outside "
            f"{traj.grid_t[0]:.3f}..{traj.grid_t[-1]:.3f} s"
        )
    return _hermite(t, traj.grid_t, traj.grid_llh, traj.grid_llh_dot)


# --------------------------------------------------------------------------------------------
# vectorised earth helpers
# --------------------------------------------------------------------------------------------
def C_ne_many(lat: Array, lon: Array) -> Array:
    """(N, 3, 3) DCMs NED -> ECEF (vectorised :func:`odonetd.nav.earth.C_ne`)."""
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    C = np.empty((lat.size, 3, 3))
    C[:, 0, 0] = -sl * co
    C[:, 0, 1] = -so
    C[:, 0, 2] = -cl * co
    C[:, 1, 0] = -sl * so
    C[:, 1, 1] = co
    C[:, 1, 2] = -cl * so
    C[:, 2, 0] = cl
    C[:, 2, 1] = 0.0
    C[:, 2, 2] = -sl
    return C


def llh_to_ecef_many(llh: Array) -> Array:
    lat, lon, h = llh[:, 0], llh[:, 1], llh[:, 2]
    _, R_N = earth.radii(lat)
    return np.column_stack(
        [(R_N + h) * np.cos(lat) * np.cos(lon), (R_N + h) * np.cos(lat) * np.sin(lon), (R_N * (1 - earth.E2) + h) * np.sin(lat)]
    )


def ecef_to_llh_many(r: Array) -> Array:
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - earth.E2))
    h = np.zeros_like(x)
    for _ in range(8):
        _, R_N = earth.radii(lat)
        h = p / np.cos(lat) - R_N
        lat = np.arctan2(z, p * (1.0 - earth.E2 * R_N / (R_N + h)))
    return np.column_stack([lat, lon, h])


def omega_en_n_many(llh: Array, v_n: Array) -> Array:
    lat, h = llh[:, 0], llh[:, 2]
    R_M, R_N = earth.radii(lat)
    return np.column_stack([v_n[:, 1] / (R_N + h), -v_n[:, 0] / (R_M + h), -v_n[:, 1] * np.tan(lat) / (R_N + h)])


def omega_ie_n_many(lat: Array) -> Array:
    return np.column_stack([earth.OMEGA_IE * np.cos(lat), np.zeros_like(lat), -earth.OMEGA_IE * np.sin(lat)])


# --------------------------------------------------------------------------------------------
# a point rigidly attached to the vehicle
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PointState:
    """Exact state of a point at lever arm ``l_v`` (vehicle frame) from the rear axle."""

    t_s: Array
    llh: Array  # (N, 3) geodetic position of the point
    v_n: Array  # (N, 3) ground velocity in the point's own local NED
    C_vn: Array  # (N, 3, 3) vehicle attitude in the point's own local NED
    r_e: Array  # (N, 3) ECEF position
    v_e: Array  # (N, 3) ECEF velocity
    a_e: Array  # (N, 3) ECEF acceleration (second derivative of r_e)
    omega_iv_v: Array  # (N, 3) inertial angular rate of the vehicle, in v
    f_v: Array  # (N, 3) specific force at the point, in v
    speed_axle_mps: Array  # (N,) forward speed at the rear axle
    C_vn_axle: Array  # (N, 3, 3) vehicle attitude in the rear axle's local NED


def point_state(traj: Trajectory, t: Array, l_v: Array) -> PointState:
    """Position, velocity, acceleration, attitude, angular rate and specific force of the point
    ``l_v`` (m, vehicle frame, from the rear-axle point) at times ``t``.

    ECEF kinematics (Groves 5.36): ``f = C_e^v (a_e - g_e + 2 omega_ie x v_e)`` with the normal
    gravity of :mod:`odonetd.nav.earth` along the point's local down; the inertial rate is
    ``omega_iv = omega_nv + C_nv (omega_ie_n + omega_en_n)`` with n the rear axle's local NED.
    """
    t = np.asarray(t, dtype=float)
    l_v = np.asarray(l_v, dtype=float)
    kin = kinematics(traj, t)
    llh_a = axle_llh(traj, t)
    C_ne_a = C_ne_many(llh_a[:, 0], llh_a[:, 1])
    C_vn = kin.C_vn
    C_nv = np.transpose(C_vn, (0, 2, 1))
    w_en = omega_en_n_many(llh_a, kin.v_n)
    # rate of the transport rate (radius derivatives neglected: relative 1e-6)
    lat, h = llh_a[:, 0], llh_a[:, 2]
    R_M, R_N = earth.radii(lat)
    lat_dot = kin.v_n[:, 0] / (R_M + h)
    w_en_dot = np.column_stack(
        [
            kin.v_n_dot[:, 1] / (R_N + h),
            -kin.v_n_dot[:, 0] / (R_M + h),
            -(kin.v_n_dot[:, 1] * np.tan(lat) + kin.v_n[:, 1] * lat_dot / np.cos(lat) ** 2) / (R_N + h),
        ]
    )
    w_en_v = np.einsum("nij,nj->ni", C_nv, w_en)
    w_ev = kin.omega_nv_v + w_en_v
    # d/dt (C_nv w_en) = -omega_nv x (C_nv w_en) + C_nv w_en_dot
    w_ev_dot = kin.omega_nv_v_dot - np.cross(kin.omega_nv_v, w_en_v) + np.einsum("nij,nj->ni", C_nv, w_en_dot)
    wl = np.cross(w_ev, l_v[None, :])
    u = kin.v_n + np.einsum("nij,nj->ni", C_vn, wl)  # point velocity in the axle's NED
    u_dot = kin.v_n_dot + np.einsum(
        "nij,nj->ni", C_vn, np.cross(kin.omega_nv_v, wl) + np.cross(w_ev_dot, l_v[None, :])
    )
    r_e = llh_to_ecef_many(llh_a) + np.einsum("nij,nj->ni", C_ne_a, np.einsum("nij,j->ni", C_vn, l_v))
    v_e = np.einsum("nij,nj->ni", C_ne_a, u)
    a_e = np.einsum("nij,nj->ni", C_ne_a, np.cross(w_en, u) + u_dot)
    llh_p = ecef_to_llh_many(r_e)
    C_ne_p = C_ne_many(llh_p[:, 0], llh_p[:, 1])
    C_en_p = np.transpose(C_ne_p, (0, 2, 1))
    g_e = np.einsum("nij,nj->ni", C_ne_p, np.column_stack([np.zeros_like(t), np.zeros_like(t), earth.normal_gravity(llh_p[:, 0], llh_p[:, 2])]))
    w_ie_e = np.array([0.0, 0.0, earth.OMEGA_IE])
    f_e = a_e - g_e + 2.0 * np.cross(w_ie_e[None, :], v_e)
    C_ev = np.einsum("nij,njk->nik", C_nv, np.transpose(C_ne_a, (0, 2, 1)))
    f_v = np.einsum("nij,nj->ni", C_ev, f_e)
    w_iv = kin.omega_nv_v + np.einsum("nij,nj->ni", C_nv, omega_ie_n_many(lat) + w_en)
    v_n_p = np.einsum("nij,nj->ni", C_en_p, v_e)
    C_vn_p = np.einsum("nij,njk,nkl->nil", C_en_p, C_ne_a, C_vn)
    return PointState(t, llh_p, v_n_p, C_vn_p, r_e, v_e, a_e, w_iv, f_v, kin.speed_mps, C_vn)


# --------------------------------------------------------------------------------------------
# named scenarios
# --------------------------------------------------------------------------------------------
def stationary(duration_s: float, heading_deg: float = 30.0, grade_deg: float = 0.0) -> Scenario:
    """A parked vehicle for ``duration_s``."""
    return Scenario(
        f"stationary_{duration_s:g}s",
        (stop(duration_s),),
        heading0_rad=float(np.radians(heading_deg)),
        grade0_rad=float(np.radians(grade_deg)),
    )


def urban_loop() -> Scenario:
    """About 4 minutes of city driving, 0-15 m/s: four right turns around a block, stops, a left
    turn, a short climb; ends stopped."""
    segs: list[Segment] = [stop(10.0)]
    segs += [accelerate(12.0, 2.0), cruise(12.0), brake(6.0, 2.0), turn(90, radius_m=15.0)]
    segs += [accelerate(15.0, 1.8), cruise(10.0), brake(0.0, 2.5), stop(8.0)]
    segs += [accelerate(6.0, 2.0), turn(90, radius_m=12.0), accelerate(13.0, 1.5)]
    segs += [grade(3.0, 4.0), cruise(8.0), grade(0.0, 4.0), brake(5.0, 2.0), turn(-90, radius_m=10.0)]
    segs += [accelerate(11.0, 1.5), cruise(6.0), brake(5.0, 2.0), turn(90, radius_m=12.0)]
    segs += [accelerate(10.0, 1.5), cruise(5.0), brake(5.0, 2.0), turn(90, radius_m=12.0)]
    segs += [accelerate(12.0, 1.5), cruise(6.0), brake(0.0, 2.5), stop(10.0)]
    return Scenario("urban_loop", tuple(segs), heading0_rad=float(np.radians(20.0)))


def highway() -> Scenario:
    """About 4 minutes on a highway: on-ramp curve, accelerate to 30 m/s, gentle curves and
    lane-change-like heading wiggles, a slow-down, an off-ramp; ends stopped."""
    segs: list[Segment] = [stop(5.0), accelerate(10.0, 2.0), turn(60, radius_m=60.0)]
    segs += [accelerate(27.0, 2.0), cruise(15.0), turn(-15, radius_m=800.0), accelerate(30.0, 0.8)]
    segs += [cruise(20.0), turn(3, duration_s=3.0), turn(-3, duration_s=3.0), turn(20, radius_m=1000.0)]
    segs += [grade(1.5, 8.0), cruise(15.0), grade(-1.0, 10.0), cruise(10.0), grade(0.0, 8.0)]
    segs += [brake(22.0, 1.0), cruise(20.0), turn(-3, duration_s=3.0), turn(3, duration_s=3.0)]
    segs += [brake(12.0, 1.5), turn(-70, radius_m=50.0), brake(0.0, 2.5), stop(5.0)]
    return Scenario("highway", tuple(segs), heading0_rad=float(np.radians(-100.0)))


def hills() -> Scenario:
    """About 4 minutes of hilly roads: climbs and descents of up to 8 %, turns on slopes, a stop
    on a hill."""
    segs: list[Segment] = [stop(5.0), accelerate(10.0, 1.5), grade(4.5, 6.0), cruise(15.0)]
    segs += [turn(45, radius_m=30.0), cruise(5.0), brake(0.0, 2.0), stop(6.0)]
    segs += [accelerate(9.0, 1.5), grade(-3.0, 10.0), cruise(10.0), turn(-60, radius_m=25.0)]
    segs += [grade(-4.5, 5.0), accelerate(14.0, 1.0), cruise(10.0), grade(2.0, 8.0), turn(30, radius_m=80.0)]
    segs += [cruise(10.0), grade(0.0, 6.0), brake(6.0, 2.0), turn(-90, radius_m=12.0)]
    segs += [grade(6.0, 5.0), cruise(8.0), grade(0.0, 5.0), brake(0.0, 2.0), stop(5.0)]
    return Scenario("hills", tuple(segs), heading0_rad=float(np.radians(135.0)))


def random_drive(seed: int, duration_s: float, max_speed_mps: float = 25.0) -> Scenario:
    """A random but plausible drive of about ``duration_s`` (at least that long; it ends with a
    brake to a stop): speed changes, turns left and right, grade changes, stops."""
    rng = np.random.default_rng(seed)
    segs: list[Segment] = [stop(float(rng.uniform(2.0, 10.0)))]
    v = 0.0
    th = 0.0
    t = segs[0].duration_s
    while t < duration_s:
        r = rng.uniform()
        if v == 0.0:
            seg = accelerate(float(rng.uniform(4.0, max_speed_mps)), float(rng.uniform(1.0, 2.5)))
            dur = PEAK_RATE * seg.target / seg.rate
            v = seg.target
        elif r < 0.25:
            v_new = float(np.clip(v + rng.normal(0.0, 5.0), 3.0, max_speed_mps))
            seg = accelerate(v_new, float(rng.uniform(0.8, 2.5)))
            dur = PEAK_RATE * abs(v_new - v) / seg.rate
            v = v_new
        elif r < 0.5:
            angle = float(rng.choice([-1, 1]) * rng.uniform(10.0, 100.0))
            # a plausible radius: lateral acceleration at most 3 m/s^2
            r_min = max(8.0, v * v / 3.0)
            seg = turn(angle, radius_m=float(rng.uniform(r_min, 3 * r_min)))
            rate = v / seg.rate
            dur = max(abs(np.radians(angle)) / rate, seg.ramp_s) + seg.ramp_s
        elif r < 0.62:
            th_new = float(np.clip(rng.normal(0.0, 3.0), -7.0, 7.0))
            seg = grade(th_new, float(rng.uniform(4.0, 10.0)))
            dur = seg.duration_s
            th = th_new
        elif r < 0.72:
            seg = brake(0.0, float(rng.uniform(1.5, 3.0)))
            dur = PEAK_RATE * v / seg.rate
            segs.append(seg)
            t += dur
            v = 0.0
            seg = stop(float(rng.uniform(2.0, 20.0)))
            dur = seg.duration_s
        else:
            seg = cruise(float(rng.uniform(2.0, 20.0)))
            dur = seg.duration_s
        segs.append(seg)
        t += dur
    if v == 0.0 and th != 0.0:  # leave the hill before parking level
        segs.append(accelerate(5.0, 1.5))
        v = 5.0
    if th != 0.0:
        segs.append(grade(0.0, 3.0))
    if v > 0.0:
        segs.append(brake(0.0, 2.0))
    segs.append(stop(3.0))
    lat0 = float(np.radians(rng.uniform(-60.0, 60.0)))
    lon0 = float(np.radians(rng.uniform(-180.0, 180.0)))
    return Scenario(
        f"random_drive_{seed}",
        tuple(segs),
        origin_llh=(lat0, lon0, float(rng.uniform(0.0, 1500.0))),
        heading0_rad=float(rng.uniform(-np.pi, np.pi)),
    )


SCENARIOS = {"urban_loop": urban_loop, "highway": highway, "hills": hills}
