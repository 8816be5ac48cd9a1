"""One drive through the daemon's own processing core, in one aiding mode: what the vehicle would get.

    trace = run_drive(drive, "pseudo_odo", keep_fix=mask, model_path=Path("models/odonet.onnx"))

The drive becomes the bytes of its two serial ports (:func:`odonetd.io.drive_stream.drive_stream`:
IMU frames of the firmware protocol at 50 Hz with PPS, UBX NAV-PVT + NAV-HPPOSLLH, exactly what
``tools/drive_to_recording.py`` writes), leaving out the fixes where ``keep_fix`` is False, and its
records are fed to :class:`odonetd.core.ProcessingCore` (``feed`` + ``tick``, as ``odonetd replay``
does). The trace holds, per IMU sample, the filter's solution (:class:`odonetd.core.CoreSample`),
the speed frames the core put on CAN decoded from their bytes, and the network's raw and filtered
speed and standstill flag; times are mapped back to the drive's time base (``t_drive = t_gps -
gps0_s``, with ``gps0_s`` from the recording's first note record, the converter's convention).

Aiding modes, all configuration of the same core:

- ``pseudo_odo``: the daemon as shipped: the core with the OdoNet model (NHC + the network speed as
  pseudo-odometer + ZUPT/ZARU from the network's zero-velocity detector), and the wheel-rotation line
  (``speed.wheel_line``) where it is enabled.
- ``nhc``: the core without a model (``ProcessingCore(cfg, None)``: no pseudo-odometer) and without the
  wheel line; ZUPT/ZARU
  from the IMU-only detector :func:`odonetlab.nav.mounting.stationary_mask` on the 50 Hz samples,
  given through :meth:`ProcessingCore.set_stationary` (the detector is the offline, centred-window
  one: half a second of look-ahead, which if anything favours this baseline).
- ``ref_odo``: as ``nhc``, plus the drive's reference speed at its own sample times as a wheel
  odometer (``nav.odometer.wheel_sigma_mps``, 0.1 m/s) through :meth:`ProcessingCore.add_wheel_speed`.

The installation (what an installer would configure, :func:`installation_for`): the mounting from
the offline estimator on the drive (:func:`odonetlab.speed.dataset.drive_mounting`, the one the
training data are cleaned with), status ``coarse`` with the online refinement on; the lever arms
from meta.yaml where it states them (the simulator's ``sim:`` block, or a publisher's "lever arms
(forward, right, down) IMU [..] m, GNSS antenna [..] m"), else zero.

The calibrated installation (:func:`calibrated_installation`, what the evaluation's experiments
use by default): the same, with the mounting the core's own navigator holds at the end of a first
replay of the drive in the ``nhc`` mode with the fixes the scored run gets (the mounting a box has
in its state file after one drive with GNSS, :mod:`odonetd.persist`), with its std and the status
the navigator gives it (the online refinement starts from them, ``nav.mounting.sd_deg``). The
offline estimator finds the heading mounting only from braking, accelerating and turning: on the
WID drives its yaw sigma is 1.5-4.3 deg and its yaws spread over 94.8-103.3 deg, where the
navigator's (GNSS velocity against NHC) end at 95.9-98.8 deg.
"""

from __future__ import annotations

import copy
import hashlib
import math
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from odonetd.data.drive import Drive

if TYPE_CHECKING:
    from odonetd.nav.navigator import PersistedNavState

Array = np.ndarray

MODES: tuple[str, ...] = ("nhc", "pseudo_odo", "ref_odo")
WHEEL_LOOKAHEAD_S = 0.1  # wheel speeds are queued this far ahead of the IMU (applied at their own time)


class EvaluationError(RuntimeError):
    """The evaluation cannot run (drive unusable, core failure): one line for the user."""

    exit_code = 1


class InputRefused(EvaluationError):
    """An input the user named was refused (the model and its card): a usage error."""

    exit_code = 2


@dataclass(frozen=True)
class RunTrace:
    """What the processing core produced on one drive, on the drive's time base."""

    drive: str
    mode: str
    # per IMU sample (nan where the filter had no initialised solution)
    t_s: Array  # (N,)
    llh: Array  # (N, 3) IMU position, rad, rad, m
    C_bn: Array  # (N, 3, 3)
    C_bv: Array  # (N, 3, 3) mounting estimate in use
    lever_gnss_v: Array  # (3,) IMU to antenna, vehicle frame, as configured
    # the speed frames put on CAN, decoded from their bytes (nan where not available or not valid)
    t_bus_s: Array  # (M,)
    bus_speed_mps: Array  # (M,)
    bus_gnss_aided: Array = field(default_factory=lambda: np.zeros(0, dtype=bool))  # (M,) the frame's gnss_aided flag
    # the network (empty in modes without the model)
    t_net_s: Array = field(default_factory=lambda: np.zeros(0))
    speed_raw_mps: Array = field(default_factory=lambda: np.zeros(0))
    speed_filtered_mps: Array = field(default_factory=lambda: np.zeros(0))
    zero_velocity: Array = field(default_factory=lambda: np.zeros(0, dtype=bool))
    filter_delay_s: float = 0.0
    wall_s: float = 0.0  # time the core took on this drive
    samples: int = 0  # IMU samples fed
    counters: dict = field(default_factory=dict)
    installation: dict = field(default_factory=dict)
    # per IMU sample, the filter's forward speed and pseudo-odometer calibration (nan without a solution)
    speed_mps: Array = field(default_factory=lambda: np.zeros(0))
    odo_scale: Array = field(default_factory=lambda: np.zeros(0))
    odo_offset_mps: Array = field(default_factory=lambda: np.zeros(0))
    stationary: Array = field(default_factory=lambda: np.zeros(0, dtype=bool))  # the ZUPT switch in use
    model_path: str | None = None  # the model this run used (pseudo_odo), as given
    # what the core would save at the end (odonetd.persist: biases, mounting, odometer calibration, wheel line)
    persisted_end: PersistedNavState | None = None
    # drive time the navigator was first levelled, headed, its mounting coarse, fine (Navigator.milestones)
    milestones: dict = field(default_factory=dict)


ProgressFn = Callable[[str], None]


# --------------------------------------------------------------------------- installation

_TRIPLE = r"\[\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*\]"


@dataclass(frozen=True)
class Installation:
    """What the installer configures for a drive's box: mounting and lever arms (vehicle frame)."""

    C_bv: Array
    mounting_status: str
    lever_gnss_v: Array  # IMU -> antenna
    lever_wheel_v: Array  # IMU -> wheel (NHC / speed) point
    source: dict
    arw_deg_per_sqrt_h: float | None = None  # in-vehicle IMU noise measured at a standstill (None: defaults)
    vrw_mps_per_sqrt_h: float | None = None
    mounting_sd_deg: tuple[float, float] | None = None  # std of the mounting's (pitch, yaw) where known (None: the status's)

    def describe(self) -> dict:
        from odonetd.nav.rotation import dcm_to_euler

        return {
            "mounting_rpy_deg": [round(float(v), 3) for v in np.degrees(dcm_to_euler(self.C_bv))],
            "mounting_status": self.mounting_status,
            "lever_gnss_v_m": [round(float(v), 4) for v in self.lever_gnss_v],
            "lever_wheel_v_m": [round(float(v), 4) for v in self.lever_wheel_v],
            "arw_deg_per_sqrt_h": None if self.arw_deg_per_sqrt_h is None else round(self.arw_deg_per_sqrt_h, 3),
            "vrw_mps_per_sqrt_h": None if self.vrw_mps_per_sqrt_h is None else round(self.vrw_mps_per_sqrt_h, 3),
            "mounting_sd_deg": None if self.mounting_sd_deg is None else [round(float(v), 3) for v in self.mounting_sd_deg],
            **self.source,
        }


def lever_arms_from_meta(meta: dict) -> tuple[Array | None, Array | None, str]:
    """(IMU->antenna, IMU->wheel point, source) in the vehicle frame, from a drive's meta.yaml; None where not stated."""
    sim = meta.get("sim") if isinstance(meta, dict) else None
    if isinstance(sim, dict) and "antenna_from_imu_v_m" in sim:
        ant = np.asarray(sim["antenna_from_imu_v_m"], dtype=float)
        wheel = -np.asarray(sim.get("imu_from_axle_v_m", (0.0, 0.0, 0.0)), dtype=float)
        return ant, wheel, "meta.yaml sim"
    text = str(meta.get("imu", "")) if isinstance(meta, dict) else ""
    m_imu = re.search(r"lever arms[^\[]*IMU\s*" + _TRIPLE, text)
    m_ant = re.search(r"GNSS antenna\s*" + _TRIPLE, text)
    if m_imu and m_ant:
        imu = np.array([float(x) for x in m_imu.groups()])
        ant = np.array([float(x) for x in m_ant.groups()])
        return ant - imu, None, "meta.yaml lever arms"
    return None, None, "none stated (zero)"


_INSTALL_CACHE: dict[tuple[str, float, str], Installation] = {}


def _fixes_key(keep_fix: Array | None) -> str:
    """A cache key for the fixes a run receives."""
    return "all" if keep_fix is None else hashlib.sha256(np.ascontiguousarray(keep_fix, dtype=bool).tobytes()).hexdigest()


def installation_for(drive: Drive, keep_fix: Array | None = None) -> Installation:
    """Mounting from the offline estimator on the fixes ``keep_fix`` leaves in (all if None: what
    the scored run receives, never the withheld ones), lever arms from meta.yaml (module
    docstring). Cached per drive and fix mask."""
    key = (str(drive.path.resolve()), float(drive.imu.t_s[0]), _fixes_key(keep_fix))
    hit = _INSTALL_CACHE.get(key)
    if hit is not None:
        return hit
    from odonetlab.speed.dataset import drive_mounting

    try:
        est = drive_mounting(drive, keep_fix)
    except ValueError as exc:
        raise EvaluationError(f"{drive.path}: the offline mounting estimate failed: {exc}") from None
    ant, wheel, src = lever_arms_from_meta(drive.meta)
    # the IMU noise in the running car (engine vibration), as nav.replay.drive_setup configures it:
    # the defaults' ARW of 1 deg/sqrt(h) is 3.5x too small on gnssimu, and the covariance collapses
    from odonetd.nav.config import ImuNoiseConfig
    from odonetlab.nav.mounting import stationary_mask
    from odonetlab.nav.replay import measured_imu_noise

    arw, vrw = measured_imu_noise(drive, stationary_mask(drive.imu.t_s, drive.imu.omega_ib_b, drive.imu.f_ib_b))
    dflt = ImuNoiseConfig()
    inst = Installation(
        C_bv=np.asarray(est.C_bv, dtype=float),
        mounting_status="coarse",
        lever_gnss_v=np.zeros(3) if ant is None else ant,
        lever_wheel_v=np.zeros(3) if wheel is None else wheel,
        source={"mounting_source": "odonetlab.speed.dataset.drive_mounting" + ("" if keep_fix is None else " (the run's fixes)"),
                "lever_source": src},
        arw_deg_per_sqrt_h=max(dflt.arw_deg_per_sqrt_h, arw),
        vrw_mps_per_sqrt_h=max(dflt.vrw_mps_per_sqrt_h, vrw),
    )
    _INSTALL_CACHE[key] = inst
    return inst


def new_installation() -> Installation:
    """A new box as it comes: the default configuration, nothing saved. Mounting unknown (status none:
    the navigator finds it while driving, odonetd.nav.mount_search), lever arms zero, the default IMU
    noise (the navigator raises it to what it measures at standstills)."""
    return Installation(
        C_bv=np.eye(3), mounting_status="none", lever_gnss_v=np.zeros(3), lever_wheel_v=np.zeros(3),
        source={"mounting_source": "none: a new box with the default configuration", "lever_source": "default (zero)"},
    )


_CALIBRATED_CACHE: dict[tuple, Installation] = {}


def calibrated_installation(
    drive: Drive, keep_fix: Array | None = None, overrides: dict | None = None, base: Installation | None = None
) -> Installation:
    """``base`` (default :func:`installation_for`) with the mounting of a calibration drive (module
    docstring): the navigator's mounting at the end of ``drive`` replayed from ``base`` in the ``nhc``
    mode with the fixes ``keep_fix`` leaves in (all if None) and the nav settings of ``overrides``.
    Cached per drive, fixes and overrides (default base only). ``base`` itself where the replay ends
    without a solution (no fix, no alignment)."""
    import json

    from odonetd.nav.rotation import euler_to_dcm

    key = (str(drive.path.resolve()), float(drive.imu.t_s[0]), _fixes_key(keep_fix), json.dumps(overrides or {}, sort_keys=True, default=str))
    hit = _CALIBRATED_CACHE.get(key) if base is None else None
    if hit is not None:
        return hit
    cache = base is None
    base = installation_for(drive, keep_fix) if base is None else base
    trace = run_drive(drive, "nhc", keep_fix=keep_fix, overrides=overrides, installation=base)
    inst = base
    end = trace.persisted_end
    if end is not None and np.isfinite(trace.llh).any():  # the filter ran: its mounting, as the box would save it
        inst = replace(
            base,
            C_bv=euler_to_dcm(np.asarray(end.mounting_euler_rad, dtype=float)),
            mounting_status=end.mounting_status,
            mounting_sd_deg=tuple(float(v) for v in np.degrees(end.mounting_sd_rad)),
            source={**base.source, "mounting_source": "calibration drive: the navigator's mounting at the end of an nhc "
                    "replay of the drive with the run's fixes"},
        )  # fmt: skip
    if cache:
        _CALIBRATED_CACHE[key] = inst
    return inst


def drive_config(inst: Installation, model_path: Path | None = None, overrides: dict | None = None):
    """The daemon's :class:`odonetd.config.Config` for this installation (built by the config loader)."""
    from odonetd.config import config_from_mapping
    from odonetd.nav.rotation import dcm_to_euler

    mounting: dict[str, Any] = {"euler_deg": [float(v) for v in np.degrees(dcm_to_euler(inst.C_bv))], "status": inst.mounting_status}
    if inst.mounting_sd_deg is not None:  # the online states start with it
        mounting["sd_deg"] = [max(float(v), 0.01) for v in inst.mounting_sd_deg]
    nav: dict[str, Any] = {
        "mounting": mounting,
        "lever_arms": {
            "gnss_antenna_v_m": [float(v) for v in inst.lever_gnss_v],
            "wheel_point_v_m": [float(v) for v in inst.lever_wheel_v],
        },
    }
    if inst.arw_deg_per_sqrt_h is not None:
        nav["imu"] = {"arw_deg_per_sqrt_h": inst.arw_deg_per_sqrt_h, "vrw_mps_per_sqrt_h": inst.vrw_mps_per_sqrt_h}
    data: dict[str, Any] = {"nav": nav, "recorder": {"enabled": False}}
    if model_path is not None:
        data["speed"] = {"model": {"onnx_path": str(model_path), "card_path": str(Path(model_path).with_suffix(".json"))}}
    if overrides:
        _merge(data, overrides)
    return config_from_mapping(data, source="<evaluation>")


def _merge(a: dict, b: dict) -> None:
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            _merge(a[k], v)
        else:
            a[k] = v


_MODEL_CACHE: dict[str, Any] = {}


def load_model_for(model_path: Path, overrides: dict | None = None):
    """The OdoNet model at ``model_path`` (card beside it, ``.json``) loaded and verified by the
    daemon's own loader (:func:`odonetd.core.load_model`) against the model contract of the config
    ``overrides`` (``speed.model``, e.g. ``window: 100`` for a 2 s model) over the defaults; cached.
    InputRefused when refused."""
    from odonetd.config import config_from_mapping
    from odonetd.core import load_model
    from odonetd.params import ConfigError
    from odonetd.speed.model import ModelError

    model_path = Path(model_path)
    contract = copy.deepcopy(((overrides or {}).get("speed") or {}).get("model") or {})
    contract.update(onnx_path=str(model_path), card_path=str(model_path.with_suffix(".json")))
    key = (str(model_path.resolve()), repr(sorted(contract.items())))
    if key not in _MODEL_CACHE:
        try:
            cfg = config_from_mapping({"speed": {"model": contract}}, source="<evaluation>")
            _MODEL_CACHE[key] = load_model(cfg)
        except (ModelError, ConfigError, ValueError, OSError) as exc:
            raise InputRefused(f"--model {model_path}: {' '.join(str(exc).split())}") from None
    return _MODEL_CACHE[key]


def per_drive_models(
    names: list[str] | tuple[str, ...], directory: Path, default: Path, prefix: str = "lodo-"
) -> dict[str, tuple[Path, str]]:
    """Per drive name: (model, source) with ``directory/<prefix><name>/odonet.onnx`` where that file
    exists (source ``"per-drive"``: e.g. a leave-one-drive-out model that never saw the drive), else
    ``default`` (source ``"default"``). ``InputRefused`` when ``directory`` is not a folder."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputRefused(f"--model-per-drive {directory}: is not a directory")
    out: dict[str, tuple[Path, str]] = {}
    for name in names:
        p = directory / f"{prefix}{name}" / "odonet.onnx"
        out[name] = (p, "per-drive") if p.is_file() else (Path(default), "default")
    return out


# ---------------------------------------------------------------------------------- replay


def imu_stationary_mask(drive: Drive) -> tuple[Array, Array]:
    """(t, flag) of the IMU-only zero-velocity detector on the drive's 50 Hz samples (drive time)."""
    from odonetlab.nav.mounting import stationary_mask
    from odonetd.speed.cleaning import resample

    t50, x = resample(drive.imu.t_s, np.column_stack([drive.imu.omega_ib_b, drive.imu.f_ib_b]))
    ok = np.all(np.isfinite(x), axis=1)
    t50, x = t50[ok], x[ok]
    return t50, stationary_mask(t50, x[:, :3], x[:, 3:])


_STREAM_CACHE: dict[tuple, list] = {}


def _records(drive: Drive, timing, keep_fix: Array | None) -> list:
    """The drive's recording records (the last few conversions are kept: the modes share them)."""
    from odonetd.io.drive_stream import drive_stream

    key = (str(drive.path.resolve()), float(drive.imu.t_s[0]), None if keep_fix is None else np.asarray(keep_fix, bool).tobytes())
    hit = _STREAM_CACHE.get(key)
    if hit is None:
        try:
            hit = drive_stream(drive, timing, keep_fix=keep_fix)
        except ValueError as exc:
            raise EvaluationError(f"{drive.path}: cannot be converted to a recording: {exc}") from None
        while len(_STREAM_CACHE) >= 2:
            _STREAM_CACHE.pop(next(iter(_STREAM_CACHE)))
        _STREAM_CACHE[key] = hit
    return hit


def _time_offsets(records: list) -> tuple[float, float]:
    """(offset of GPS time, offset of the receive clock) from the drive's time, from the converter's
    first note record: ``t_drive = t_gps - gps0_s``; before any receiver time (a drive without GNSS)
    the core's time is the receive clock of the IMU frames (odonetd.timesync, ``unsynced``):
    ``t_drive = t - (rx0_s - t_origin_s + imu_latency_s)``, within the frames' latency jitter."""
    import json

    from odonetd.io.drive_stream import StreamTiming

    for rec in records[:1]:
        if rec.source == "note":
            try:
                note = json.loads(rec.data)
                rx_off = float(note["rx0_s"]) - float(note["t_origin_s"]) + StreamTiming().imu_latency_s
                return float(note["gps0_s"]), rx_off
            except (ValueError, KeyError, TypeError):
                break
    raise EvaluationError("the drive's recording does not start with the converter's note (gps0_s): cannot map its times back")


def run_drive(
    drive: Drive,
    mode: str,
    keep_fix: Array | None = None,
    model_path: Path | None = None,
    overrides: dict | None = None,
    installation: Installation | None = None,
    saved: PersistedNavState | None = None,
) -> RunTrace:
    """Replay ``drive`` through the processing core in ``mode`` (see module docstring) with
    ``installation`` (default :func:`installation_for`), the core starting from the state file
    ``saved`` (a :class:`odonetd.nav.navigator.PersistedNavState`, e.g. an earlier run's
    ``persisted_end``; default none, a new box)."""
    from firmware_protocol import can_frames as cf
    from odonetd.core import CoreSample, ProcessingCore
    from odonetd.io.drive_stream import StreamTiming
    from odonetd.timesync import UNSYNCED

    if mode not in MODES:
        raise ValueError(f"run_drive: mode {mode!r} is not one of {', '.join(MODES)}")
    inst = installation_for(drive, keep_fix) if installation is None else installation
    use_model = mode == "pseudo_odo"
    if use_model and model_path is None:
        raise InputRefused("the pseudo_odo mode needs a model (--model)")
    if not use_model:  # the baselines use no speed learned from the IMU: neither the network nor the wheel line
        overrides = copy.deepcopy(overrides or {})  # the caller's mapping serves the other modes too
        _merge(overrides, {"speed": {"wheel_line": {"enabled": False}}})
    cfg = drive_config(inst, model_path if use_model else None, overrides)
    model = load_model_for(model_path, overrides) if use_model else None
    records = _records(drive, StreamTiming(), keep_fix)
    gps0, rx_off = _time_offsets(records)
    # the core's instants in the drive's time: GPS time once the receiver's time is known, before it
    # the receive clock (a drive without GNSS throughout); instants outside the drive's span (the
    # first ones, before the time base settles) are left out
    span_lo, span_hi = drive.imu.t_s[0] - 1.0, drive.imu.t_s[-1] + 1.0
    off_now = [gps0]  # the offset of the sample being processed (its frames share its time base)

    # inputs the core takes besides the bytes, on navigation (GPS) time
    if mode in ("nhc", "ref_odo"):
        t_still, still = imu_stationary_mask(drive)
        t_still = t_still + gps0
    if mode == "ref_odo":
        ok = np.isfinite(drive.speed_ref.speed_mps)
        t_wheel = drive.speed_ref.t_s[ok] + gps0
        v_wheel = drive.speed_ref.speed_mps[ok]
    wheel_next = 0

    ts: list[float] = []
    llh: list[Array] = []
    C_bn: list[Array] = []
    C_bv: list[Array] = []
    odo: list[tuple[float, float, float, float]] = []  # (speed, scale, offset, stationary)
    net: list[tuple[float, float, float, bool]] = []
    delay = [0.0]
    nan3 = np.full(3, np.nan)
    nan33 = np.full((3, 3), np.nan)
    core: ProcessingCore | None = None

    def on_sample(s: CoreSample) -> None:
        nonlocal wheel_next
        off_now[0] = off = rx_off if s.time_state == UNSYNCED else gps0
        if not span_lo <= s.t_s - off <= span_hi:
            return
        sol = s.solution
        ts.append(s.t_s - off)
        if sol is not None and sol.initialised:
            llh.append(sol.llh)
            C_bn.append(sol.C_bn)
            odo.append((sol.speed_mps, sol.odo_scale, sol.odo_offset_mps, float(sol.stationary)))
        else:
            llh.append(nan3)
            C_bn.append(nan33)
            odo.append((math.nan, math.nan, math.nan, 0.0))
        C_bv.append(s.C_bv)
        p = s.pseudo
        if p is not None:
            net.append((p.t_s - off, p.speed_raw_mps, p.speed_filtered_mps, p.zero_velocity))
            delay[0] = p.filter_delay_s
        if mode == "pseudo_odo" or core is None or not core.nav_running:
            return
        # the IMU-only standstill flag for the coming interval
        j = min(int(np.searchsorted(t_still, s.t_s)), t_still.size - 1)
        core.set_stationary(s.t_s, bool(still[j]) if abs(t_still[j] - s.t_s) < 0.05 else False)
        if mode == "ref_odo":
            while wheel_next < t_wheel.size and t_wheel[wheel_next] <= s.t_s + WHEEL_LOOKAHEAD_S:
                if t_wheel[wheel_next] > s.t_s - 0.1:
                    core.add_wheel_speed(float(t_wheel[wheel_next]), float(v_wheel[wheel_next]))
                wheel_next += 1

    core = ProcessingCore(cfg, model, saved=saved, on_sample=on_sample)
    t_bus: list[float] = []
    v_bus: list[float] = []
    aided_bus: list[bool] = []
    t0 = time.perf_counter()
    for rec in records:
        if rec.source == "note":
            continue
        out = core.feed(rec.source, rec.data, rec.t_rx)
        out += core.tick(rec.t_rx)
        for fr in out:
            if getattr(fr, "name", "") == "speed" and span_lo <= fr.t_s - off_now[0] <= span_hi:
                sf = cf.decode_speed(fr.data)
                t_bus.append(fr.t_s - off_now[0])
                v_bus.append(sf.speed_mps if sf.valid and sf.speed_mps is not None else math.nan)
                aided_bus.append(sf.gnss_aided)
    wall = time.perf_counter() - t0
    n = len(ts)
    netarr = np.array(net, dtype=float).reshape(-1, 4)
    odoarr = np.array(odo, dtype=float).reshape(-1, 4)
    snap = core.snapshot()
    return RunTrace(
        drive=drive.name,
        mode=mode,
        t_s=np.array(ts),
        llh=np.array(llh).reshape(n, 3),
        C_bn=np.array(C_bn).reshape(n, 3, 3),
        C_bv=np.array(C_bv).reshape(n, 3, 3),
        lever_gnss_v=np.asarray(cfg.nav.lever_arms.gnss_antenna_v_m, dtype=float),
        t_bus_s=np.array(t_bus),
        bus_speed_mps=np.array(v_bus, dtype=float),
        bus_gnss_aided=np.array(aided_bus, dtype=bool),
        t_net_s=netarr[:, 0],
        speed_raw_mps=netarr[:, 1],
        speed_filtered_mps=netarr[:, 2],
        zero_velocity=netarr[:, 3].astype(bool),
        filter_delay_s=delay[0],
        wall_s=wall,
        samples=n,
        counters=dict(snap.get("counters", {})),
        installation=inst.describe(),
        speed_mps=odoarr[:, 0],
        odo_scale=odoarr[:, 1],
        odo_offset_mps=odoarr[:, 2],
        stationary=odoarr[:, 3] > 0.5,
        model_path=str(model_path) if use_model else None,
        persisted_end=core.persisted_state(),
        milestones={**{k: v - gps0 for k, v in core.nav.milestones.items()}, "imu_noise": core.nav.imu_noise},
    )
