"""The processing core: input bytes in, CAN frames out. Synchronous, deterministic, no asyncio.

One object shared by the daemon, ``odonetd replay``, the evaluation and the benchmarks::

    core = ProcessingCore(cfg, model, saved=persisted_nav_state)
    outputs = core.feed("imu", chunk, t_rx)      # or "gnss"; -> list[OutFrame | SerialOut]
    outputs += core.tick(t_rx)                   # timeouts while an input is silent

Pipeline, per input (the numbers are the order of the steps):

IMU bytes -> (1) :class:`firmware_protocol.imu_link.FrameDecoder` -> IMU_SAMPLE / PPS_SYNC /
DEVICE_INFO -> (2) :class:`odonetd.timesync.TimeSync` maps the firmware clock to GPS time ->
(3) the navigator (:class:`odonetd.nav.navigator.Navigator`) propagates the INS at the IMU rate
and applies what is due (GNSS, NHC, pseudo-odometer, ZUPT/ZARU, with gating) -> (3b) the raw sample
and the navigator's speed track go to the wheel-rotation line (:class:`odonetd.speed.wheel_line.WheelLine`),
whose speed, when it makes one (GNSS out, the line found), goes to the navigator -> (4) the sample is
cleaned with the filter's current biases and mounting (:func:`odonetd.speed.cleaning.compensate`)
-> (4b) with ``speed.label_store`` on, the cleaned sample goes to the label store with the
filter's forward speed as label while it is GNSS-aided (:meth:`ProcessingCore._offer_label`)
-> (5) the ring window + OdoNet + post-filter + zero-velocity test
(:class:`odonetd.speed.pseudo_odometer.PseudoOdometer`) -> (6) the filtered network speed goes
to the navigator as the pseudo-odometer measurement and the standstill flag as its ZUPT/ZARU
switch; until the navigator knows the forward axis, the network reads body axes and the switch is
the IMU-only detector's instead (:mod:`odonetd.nav.standstill_detector`), as it is in an outage
where the navigator refuses the network (``Navigator.network_refused``) -> (7) at the configured
rates: the speed frame (the filter's forward speed at the wheel point, its std from the covariance,
flags), the status and pseudo-odometer frames, or CCVS1, encoded by
:mod:`firmware_protocol.can_frames`; optionally UBX-ESF-MEAS.

GNSS bytes -> :class:`odonetd.gnss.ubx_stream.UbxFramer` -> pyubx2 (NAV and ACK classes only) ->
:class:`odonetd.gnss.ubx_fix.UbxFixAssembler`
-> GnssFix on GPS time -> time sync (receiver time) and the navigator.

Time base: every output is stamped with navigation time (GPS seconds once synchronised) and
nothing inside reads a clock: the same input bytes with the same receive times give the same
output bits. The navigator only starts once time is synchronised to PPS, or after
``core.sync_wait_s`` of coarse time (flagged degraded); when the time mapping is re-based (a
clock jump, PPS arriving after coarse time) it restarts from its own persisted state.

Flags of the speed frame:

- ``valid``: the filter is aligned, its speed std is under ``core.invalid_sd_mps``, its
  consistency monitor has not failed (``nav.integrity``) and the IMU is fresh; before the filter
  is up (``core.output_before_nav``), the network speed is sent valid and degraded when a mounting
  is known, else the receiver's ground speed of a usable fix (a fix type of ``nav.gnss.fix_types``,
  its speed accuracy, or ``nav.gnss.velocity_fallback_sd_mps`` where it reports none, under
  ``core.invalid_sd_mps``, within ``core.gnss_aided_within_s``) valid, GNSS-aided, degraded and
  direction unknown: each is then the best speed there is.
- ``gnss_aided``: a fix was used within ``core.gnss_aided_within_s``.
- ``zero_velocity``: the standstill switch the navigator is using for ZUPT/ZARU (the network's
  zero-velocity test, or the IMU detector's before the forward axis is known and where the network
  is refused in an outage) AND the filter's
  forward speed not clearly above the detector's threshold: ``|speed| <= speed.zero_velocity_mps +
  2 sd``. A false standstill of the network while the filter knows the vehicle is moving is thus
  not claimed on the bus.
- ``degraded``: time not synchronised to PPS (coarse or unsynced), std above
  ``core.degraded_sd_mps``, an IMU fault (status bits, NaN, gap, clock jump) or a filter restart
  within ``core.fault_hold_s``, or an IMU whose reported rate is not the model's, or the
  navigator's consistency monitor finds its innovations persistently outside their covariance
  (``nav.integrity``; "failed", grossly so, also clears ``valid``).
- ``latency_ms``: receive-path latency of the IMU sample above its lower envelope (see
  :meth:`odonetd.timesync.TimeSync.rx_latency_s`); the fixed part of the serial latency is not
  observable and is not included.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from firmware_protocol import can_frames as cf
from firmware_protocol.imu_link import DeviceInfo, FrameDecoder, ImuSample, ImuStatus, PpsSync
from firmware_protocol.ubx_esf import encode_esf_meas_speed
from odonetd.config import Config, check_private_file
from odonetd.gnss.fix import FixType, GnssFix
from odonetd.gnss.ubx_fix import UbxFixAssembler
from odonetd.gnss.ubx_stream import UbxFramer, UbxParseError, parse_frame
from odonetd.health import Health
from odonetd.io.can_output import OutFrame
from odonetd.nav.navigator import FusionMode, Navigator, NavSolution, PersistedNavState, SpeedSolution
from odonetd.nav.standstill_detector import ImuStandstillDetector
from odonetd.speed.cleaning import compensate_sample, strip_roll
from odonetd.speed.pseudo_odometer import PseudoOdoOutput, PseudoOdometer, SpeedPredictor
from odonetd.speed.wheel_line import WheelLine
from odonetd.timesync import COARSE, GOOD_STATES, SYNCED, TimeSync

log = logging.getLogger("odonetd.core")

_SAT_BITS = (
    ImuStatus.GYRO_SAT_X | ImuStatus.GYRO_SAT_Y | ImuStatus.GYRO_SAT_Z
    | ImuStatus.ACCEL_SAT_X | ImuStatus.ACCEL_SAT_Y | ImuStatus.ACCEL_SAT_Z
)
_FAULT_BITS = ImuStatus.GYRO_SELF_TEST_FAIL | ImuStatus.ACCEL_SELF_TEST_FAIL | ImuStatus.SENSOR_ERROR
# the status bits as plain ints: tested on every sample, where enum.Flag arithmetic is slow
_SAT_MASK = int(_SAT_BITS)
_FAULT_MASK = int(_FAULT_BITS)
_DROPPED_MASK = int(ImuStatus.SAMPLES_DROPPED)
# Beyond the range of any MEMS IMU (gyros reach +-4000 deg/s = 70 rad/s, accelerometers +-32 g):
# a sample past these is no measurement (a firmware fault, values at the link's int32 limits) and
# is handled as a saturated one: counted (imu.out_of_range), the frames flagged, still integrated
# (skipping it leaves the filter to bridge a gap, which reads worse than the gated garbage)
_GYRO_LIMIT_RAD_S = 70.0
_ACCEL_LIMIT_MPS2 = 400.0

# Decoder counters that are input errors (the rest are informational).
_IMU_ERRORS = ("bad_checksum", "bad_length", "unknown_type", "bad_version", "duplicate", "out_of_order",
               "time_backwards", "sequence_gap")
_UBX_ERRORS = ("bad_checksum", "bad_length", "parse_errors")
_UBX_PARSED_CLASSES = (0x01, 0x05)  # NAV, ACK


@dataclass(frozen=True)
class SerialOut:
    """Bytes for a serial output (UBX-ESF-MEAS to a dead-reckoning receiver)."""

    t_s: float
    data: bytes
    name: str = "esf-meas"


Output = OutFrame | SerialOut


class LabelSink(Protocol):
    """Where labelled samples go (:class:`odonetd.speed.labels.LabelStore`)."""

    def add(self, t_s: float, omega_v, f_v, label_mps: float, label_sd_mps: float, good_fix: bool) -> None: ...


@dataclass(frozen=True)
class CoreSample:
    """What the core did with one IMU sample (for the evaluation and the tests)."""

    t_s: float
    time_state: str
    solution: NavSolution | None
    pseudo: PseudoOdoOutput | None  # the network output of this sample, if any
    speed: cf.SpeedFrame | None  # the speed frame sent at this sample, if any
    C_bv: np.ndarray


def load_model(cfg: Config, config_dir: Path | None = None):
    """Load and verify the OdoNet model named by ``cfg.speed.model`` (ModelError / ConfigError).

    Relative paths are tried next to the config file, then in the source tree (the repository
    root of an editable install), then in the installed package (the model a wheel ships as
    ``odonetd/models/``), then in the working folder. The files must not be writable by other users.
    """
    from odonetd.speed.model import OdoNetModel

    mc = cfg.speed.model
    onnx = resolve_path(mc.onnx_path, config_dir)
    card = resolve_path(mc.card_path, config_dir)
    for p, what in ((onnx, "model file"), (card, "model card")):
        if p.exists():
            check_private_file(p, what)
    return OdoNetModel.load(onnx, card, mc)


def resolve_path(path: Path, config_dir: Path | None = None) -> Path:
    path = Path(path)
    if path.is_absolute():
        return path
    candidates = []
    if config_dir is not None:
        candidates.append(Path(config_dir) / path)
    candidates.append(Path(__file__).resolve().parents[1] / path)
    candidates.append(Path(str(resources.files("odonetd"))) / path)  # a wheel's models/ (setup.py)
    candidates.append(Path.cwd() / path)
    for c in candidates:
        if c.exists():
            return c
    return candidates[0]


def saved_nav_state(state: dict | None, source: str = "<state>") -> tuple[PersistedNavState | None, str | None]:
    """A persisted-state mapping (from :mod:`odonetd.persist`) as the navigator's initial state."""
    if not state:
        return None, None
    try:
        return PersistedNavState.from_dict(dict(state), source), None
    except (ValueError, TypeError) as exc:
        return None, f"{source}: refused: {exc}"


@dataclass
class _Schedule:
    """Slots at multiples of ``period`` on the navigation time base."""

    period: float
    next_t: float | None = None

    def due(self, t: float) -> bool:
        if self.next_t is None:
            self.next_t = math.ceil(t / self.period - 0.25) * self.period
        if t + 0.25 * self.period >= self.next_t:
            self.next_t += self.period
            if self.next_t < t:  # jumped far ahead (gap): realign
                self.next_t = math.ceil(t / self.period + 0.75) * self.period
            return True
        return False

    def reset(self) -> None:
        self.next_t = None


@dataclass
class _Counters:
    fault_until: float = -math.inf
    last_imu_t: float | None = None
    last_imu_rx: float | None = None
    last_gnss_rx: float | None = None
    last_fix: GnssFix | None = None
    coarse_since_rx: float | None = None
    rate_mismatch: bool = False
    latency_s: float | None = None
    pvt_rx: dict = field(default_factory=dict)
    prev_raw: tuple[float, ...] | None = None  # last IMU sample (6 values), for the stuck-axis test
    same_run: list[int] = field(default_factory=lambda: [0] * 6)  # repeats per axis
    wheel_line_t: float = -math.inf  # time of the wheel line's last measurement
    fix_refused_t: float | None = None  # time of the last fix refused as implausible or for its time label


class ProcessingCore:
    """Bytes in, frames out (module docstring)."""

    def __init__(
        self,
        cfg: Config,
        model: SpeedPredictor | None,
        *,
        saved: PersistedNavState | None = None,
        health: Health | None = None,
        on_sample: Callable[[CoreSample], None] | None = None,
        labels: LabelSink | None = None,
        on_error: Callable[[str, Exception], None] | None = None,
    ) -> None:
        """``on_error(source, exc)``: where an exception raised while processing one message of
        a chunk goes (the daemon counts and logs it); the rest of the chunk is processed and the
        outputs already made are returned. None: it propagates (replay, evaluation, tests)."""
        self.cfg = cfg
        self.on_error = on_error
        self.model = model
        self.health = health if health is not None else Health(log)
        self.on_sample = on_sample
        self.labels = labels  # the on-box label store (speed.label_store), or None
        self._saved = saved
        self.output_errors = 0  # set by the daemon (CAN / serial output failures)
        o = cfg.output
        ids = cf.frame_ids(o.can_base_id)
        self._id_speed = ids["ODONETD_SPEED"]
        self._id_status = ids["ODONETD_STATUS"]
        self._id_odo = ids["ODONETD_PSEUDO_ODO"]
        self._id_ccvs1 = cf.ccvs1_can_id(o.j1939_source_address, o.j1939_priority)
        self._j1939 = o.frame_format == "j1939-ccvs1"
        self.nav_restarts = 0
        self.reset()

    # ------------------------------------------------------------------ life cycle

    def reset(self) -> None:
        """Forget every input (a new recording session, a restart): keeps the learned state."""
        saved = self.persisted_state() if getattr(self, "nav", None) is not None else self._saved
        self._saved = saved
        cfg = self.cfg
        self.imu_decoder = FrameDecoder()
        self.ubx = UbxFramer()
        self.fixes = UbxFixAssembler()
        self.time = TimeSync(cfg.time)
        self.pseudo = PseudoOdometer(self.model, cfg.speed) if self.model is not None else None
        # the standstill flag while the network reads body axes (the forward axis not known yet)
        self.standstill = ImuStandstillDetector(cfg.speed.model.sample_rate_hz) if self.pseudo is not None else None
        wl = cfg.speed.wheel_line
        # k and the channel weights learned on earlier drives of this car
        k0, w0 = (saved.wheel_line_k_hz_per_mps, saved.wheel_line_channel_weights) if saved is not None else (0.0, ())
        self.wheel_line = WheelLine(wl, cfg.speed.model.sample_rate_hz, k0, w0 if k0 > 0.0 else ()) if wl.enabled else None
        self.nav = Navigator(cfg.nav, initial=saved)
        self.nav_running = False
        self._c = _Counters()
        self._speed_sched = _Schedule(1.0 / cfg.output.speed_rate_hz)
        self._status_sched = _Schedule(1.0 / cfg.output.status_rate_hz)
        esf = cfg.output.esf_meas
        self._esf_sched = _Schedule(1.0 / esf.rate_hz) if esf.enabled else None
        self._alive = {k: cf.AliveCounter() for k in ("speed", "status", "odo")}
        self._last_pseudo: PseudoOdoOutput | None = None
        # before the filter runs, the network's last speed goes on the bus while it is at most this old
        # (its period, speed.network_stride samples, and a half; at least 0.1 s)
        self._pseudo_fresh_s = max(0.1, 1.5 * cfg.speed.network_stride / cfg.speed.model.sample_rate_hz)
        self._mount_known = (saved is not None and saved.mounting_status != "none") or cfg.nav.mounting.status != "none"
        self._fusion_can = cf.FusionMode.INITIALISING
        self._epoch = 0
        self._gb = np.zeros(3) if saved is None else np.array(saved.gyro_bias_rad_s)
        self._ab = np.zeros(3) if saved is None else np.array(saved.accel_bias_mps2)
        if saved is None:
            self._gb = np.radians(np.array(cfg.nav.init.gyro_bias_deg_per_s, dtype=float))
            self._ab = np.array(cfg.nav.init.accel_bias_mps2, dtype=float)
        self._mount_rows: list[list[float]] | None = None  # see _network_rows
        self._net_rows: list[list[float]] = []
        self.health.set_state("nav", "waiting for time sync")

    def persisted_state(self) -> PersistedNavState:
        """What to save now: the running filter's estimate, else what it started from; with the
        wheel line's k and channel weights, where it knows them."""
        state = self.nav.persisted() if self.nav_running or self._saved is None else self._saved
        wl = self.wheel_line
        if wl is not None and wl.k_known:
            w = tuple(float(x) for x in wl.channel_weights) if wl.weights_learned else state.wheel_line_channel_weights
            state = replace(state, wheel_line_k_hz_per_mps=wl.k_hz_per_mps, wheel_line_channel_weights=w)
        return state

    def persisted(self) -> dict:
        return self.persisted_state().to_dict()

    def _rebase(self, reason: str) -> None:
        """The time mapping moved: everything that holds times restarts (the filter from its own
        persisted state, so nothing learned is lost)."""
        if self.nav_running:
            saved = self.persisted_state()
            self._saved = saved
            self.nav = Navigator(self.cfg.nav, initial=saved)
            self.nav_running = False
            self.nav_restarts += 1
            self.health.count("nav.restarts")
            self.health.set_state("nav", "restarting", reason, level=logging.WARNING)
        if self.pseudo is not None:
            self.pseudo.reset()
        if self.wheel_line is not None:
            self.wheel_line.restart()
        self._speed_sched.reset()
        self._status_sched.reset()
        if self._esf_sched is not None:
            self._esf_sched.reset()
        self._c.last_imu_t = None
        self._c.last_fix = None  # after a confirmed time jump, fixes on the new time base are welcome

    # ------------------------------------------------------------------ inputs

    def feed(self, source: str, data: bytes, t_rx: float) -> list[Output]:
        """Bytes received on ``source`` ("imu" or "gnss") at receive time ``t_rx``."""
        out: list[Output] = []
        if source == "imu":
            for msg in self.imu_decoder.feed(data):
                try:
                    if isinstance(msg, ImuSample):
                        out.extend(self.feed_imu_sample(msg, t_rx))
                    elif isinstance(msg, PpsSync):
                        self._on_pps(msg, t_rx)
                    elif isinstance(msg, DeviceInfo):
                        self._on_device_info(msg)
                except Exception as exc:
                    if self.on_error is None:
                        raise
                    self.on_error(source, exc)
        elif source == "gnss":
            self._c.last_gnss_rx = t_rx
            for raw in self.ubx.feed(data):
                try:
                    self._feed_ubx_frame(raw, t_rx)
                except Exception as exc:
                    if self.on_error is None:
                        raise
                    self.on_error(source, exc)
        else:
            raise ValueError(f"ProcessingCore.feed: unknown source {source!r}")
        return out

    def _feed_ubx_frame(self, raw: bytes, t_rx: float) -> None:
        """One framed UBX message of the receiver's stream."""
        # Parse only what the core uses (NAV, ACK): pyubx2 takes milliseconds for an
        # RXM-RAWX, which would delay the IMU samples queued behind it.
        if raw[2] not in _UBX_PARSED_CLASSES:
            self.health.count("gnss.ubx_not_parsed")
            return
        try:
            msg = parse_frame(raw)
        except UbxParseError:
            self.ubx.counters.parse_errors += 1
            return
        ident = getattr(msg, "identity", "")
        if ident in ("ACK-ACK", "ACK-NAK"):
            self.health.count("gnss.cfg_ack" if ident == "ACK-ACK" else "gnss.cfg_nak")
            return
        if ident == "NAV-PVT":
            self._c.pvt_rx[msg.iTOW] = (t_rx, bool(msg.validTime and msg.fullyResolved))
            if len(self._c.pvt_rx) > 16:
                self._c.pvt_rx.pop(next(iter(self._c.pvt_rx)))
        n_refused = self.fixes.counters.implausible
        fix = self.fixes.push(msg)
        if self.fixes.counters.implausible != n_refused:
            self._c.fix_refused_t = self._c.last_imu_t  # the receiver sends fixes no car can have
        if fix is not None:
            self.feed_fix(fix, t_rx)

    def _on_pps(self, msg: PpsSync, t_rx: float) -> None:
        self.time.on_pps(msg.t_pps_us, t_rx)
        self._time_events(t_rx)

    def _on_device_info(self, msg: DeviceInfo) -> None:
        want = self.cfg.speed.model.sample_rate_hz
        mismatch = abs(msg.output_rate_hz - want) > 0.01 * want
        if mismatch and not self._c.rate_mismatch:
            self.health.count("imu.rate_mismatch")
        self._c.rate_mismatch = mismatch
        self.health.set_state(
            "imu.device", "rate mismatch" if mismatch else "ok",
            f"{msg.sensor_model} s/n {msg.serial_number} fw {'.'.join(map(str, msg.fw_version))} "
            f"at {msg.output_rate_hz:g} Hz" + (f", the model needs {want:g} Hz" if mismatch else ""),
            level=logging.WARNING if mismatch else logging.INFO,
        )

    def feed_fix(self, fix: GnssFix, t_rx: float) -> None:
        """A GNSS fix (decoded from UBX, or injected by a test) received at ``t_rx``."""
        c = self._c
        if c.last_fix is not None and fix.t_s <= c.last_fix.t_s:
            # a repeated epoch (a flooded or looping port) or one from the past: never to the filter twice
            self.health.count("gnss.fix_duplicate" if fix.t_s == c.last_fix.t_s else "gnss.fix_time_backwards")
            return
        itow = int(round((fix.t_s % 604800) * 1000))
        rx, time_ok = c.pvt_rx.get(itow, (t_rx, True))
        if time_ok:
            label_ok = self.time.on_gnss_time(fix.t_s, rx)
            self._time_events(t_rx)
            if not label_ok:  # its time disagrees with the PPS-disciplined clock (time.gnss_label_rejected)
                self.health.count("gnss.fix_time_mismatch")
                c.fix_refused_t = c.last_imu_t  # a receiver with a wrong clock: flagged as implausible fixes are
                return
        c.last_fix = fix
        if not self.nav_running:
            self.health.count("gnss.fix_before_nav")
            return
        if c.last_imu_t is None or abs(fix.t_s - c.last_imu_t) > self.cfg.core.max_fix_age_s:
            self.health.count("gnss.fix_time_mismatch")
            return
        if not (fix.has_sd and np.all(np.asarray(fix.sd_ned_m) > 0)):
            self.health.count("gnss.fix_without_sd")
        self.nav.add_gnss(fix)

    def add_wheel_speed(self, t_s: float, speed_mps: float, sigma_mps: float | None = None) -> None:
        """An external wheel odometer speed (the evaluation's reference-odometer mode)."""
        if self.nav_running:
            self.nav.add_speed(t_s, speed_mps, sigma_mps, "wheel")

    def set_stationary(self, t_s: float, flag: bool) -> None:
        """An external standstill flag (the evaluation's IMU-only detector when there is no model)."""
        if self.nav_running:
            self.nav.set_stationary(t_s, flag)

    def _time_events(self, t_rx: float) -> None:
        for ev in self.time.pop_events():
            kind = ev.kind
            if kind in ("fw_reset", "pps_jump", "gnss_jump"):
                self.health.count(f"time.{kind}")
                self._c.fault_until = math.inf  # set on the next sample's time
            self.health.set_state("time", self.time.state, ev.detail,
                                  level=logging.INFO if self.time.state == SYNCED else logging.WARNING)
            if self.time.state == COARSE and self._c.coarse_since_rx is None:
                self._c.coarse_since_rx = t_rx
            if self.time.state != COARSE:
                self._c.coarse_since_rx = None
            if ev.epoch != self._epoch:
                self._epoch = ev.epoch
                self._rebase(f"time base re-based: {ev.detail}")

    def _nav_allowed(self, tstate: str, t_rx: float) -> bool:
        if tstate in GOOD_STATES:
            return True
        if tstate == COARSE:
            since = self._c.coarse_since_rx
            return since is not None and t_rx - since >= self.cfg.core.sync_wait_s
        return False

    def feed_imu_sample(self, msg: ImuSample, t_rx: float) -> list[Output]:
        """One decoded IMU sample (the seam where tests inject NaN or faults)."""
        cfg = self.cfg
        c = self._c
        t, tstate = self.time.on_imu(msg.t_fw_us, t_rx, msg.seq)
        self._time_events(t_rx)
        if t is None:  # a wrong firmware timestamp, skipped (time.fw_time_backwards / fw_time_leaps)
            return []
        if c.fault_until == math.inf:
            c.fault_until = t + cfg.core.fault_hold_s
        c.latency_s = self.time.rx_latency_s(t_rx)
        if c.last_imu_rx is not None and t_rx - c.last_imu_rx > cfg.core.imu_timeout_s:
            self.health.set_state("imu.stream", "streaming", f"after {t_rx - c.last_imu_rx:.1f} s of silence")
        c.last_imu_rx = t_rx
        status = int(msg.status)
        if status & _SAT_MASK:
            self.health.count("imu.saturated")
            c.fault_until = t + cfg.core.fault_hold_s
        if status & _FAULT_MASK:
            self.health.count("imu.sensor_fault")
            c.fault_until = t + cfg.core.fault_hold_s
        if status & _DROPPED_MASK:
            self.health.count("imu.samples_dropped")
        # the checks on Python floats (six values: numpy's per-call cost would dominate)
        w0, w1, w2 = msg.omega_ib_b
        a0, a1, a2 = msg.f_ib_b
        raw = (float(w0), float(w1), float(w2), float(a0), float(a1), float(a2))
        omega, f = raw[0:3], raw[3:6]
        if not all(map(math.isfinite, raw)):
            self.health.count("imu.non_finite")
            c.fault_until = t + cfg.core.fault_hold_s
            if self.pseudo is not None:
                self.pseudo.push(t, omega, f)  # counted and resets its window
            return self._outputs(t, tstate, None)
        if max(abs(raw[0]), abs(raw[1]), abs(raw[2])) > _GYRO_LIMIT_RAD_S or max(abs(raw[3]), abs(raw[4]), abs(raw[5])) > _ACCEL_LIMIT_MPS2:
            self.health.count("imu.out_of_range")
            c.fault_until = t + cfg.core.fault_hold_s
        prev, run = c.prev_raw, c.same_run
        if prev is not None:
            for i in range(6):
                run[i] = run[i] + 1 if raw[i] == prev[i] else 0
        c.prev_raw = raw
        stuck = cfg.core.stuck_samples
        if max(run) >= stuck:
            if stuck in run:
                self.health.count("imu.stuck_axis")  # once per episode and axis
            c.fault_until = t + cfg.core.fault_hold_s
        if c.last_imu_t is not None:
            dt = t - c.last_imu_t
            if dt <= 0:
                self.health.count("imu.time_not_increasing")
                return []
            if dt > cfg.core.max_imu_gap_s:
                self.health.count("imu.gaps")
                c.fault_until = t + cfg.core.fault_hold_s
        c.last_imu_t = t

        if not self.nav_running and self._nav_allowed(tstate, t_rx):
            self.nav_running = True
            self.health.set_state("nav", "running", f"time {tstate}")
        if self.nav_running:
            fixes = self.nav.fixes_applied
            self.nav.add_imu(t, omega, f)
            st = self.nav.state
            if st is not None:
                self._gb, self._ab = st.b_g, st.b_a
            if self.wheel_line is not None:
                self._wheel_line(t, omega, f, busy=self.nav.fixes_applied != fixes)
            network_flag = self.nav.forward_axis_known and not self.nav.network_refused
            if self.standstill is not None and not network_flag:
                still = self.standstill.push(t, raw[0:3], raw[3:6])
                if still is not None:
                    self.nav.set_stationary(t, still, "imu")

        pseudo = None
        if self.pseudo is not None:
            omega_v, f_v = compensate_sample(omega, f, self._gb.tolist(), self._ab.tolist(), self._network_rows())
            if self.labels is not None:
                self._offer_label(t, tstate, omega_v, f_v)
            pseudo = self.pseudo.push(t, omega_v, f_v)
            if pseudo is not None:
                self._last_pseudo = pseudo
                if self.nav_running and self.nav.state is not None:
                    if not self._wheel_line_live(t):
                        self.nav.add_speed(pseudo.measurement_t_s, pseudo.measurement_mps, pseudo.sigma_mps, "pseudo",
                                           self.pseudo.stride)  # fmt: skip
                    if self.nav.forward_axis_known and not self.nav.network_refused:
                        self.nav.set_stationary(pseudo.t_s, pseudo.zero_velocity, "pseudo")
        return self._outputs(t, tstate, pseudo)

    def _network_rows(self) -> list[list[float]]:
        """The rows of the mounting the network's input is rotated by: the navigator's ``C_bv``, its
        roll removed unless ``speed.apply_mounting_roll`` (:func:`odonetd.speed.cleaning.strip_roll`);
        made again only when the mounting changed."""
        rows = self.nav.C_bv_rows
        if rows != self._mount_rows:
            self._mount_rows = rows
            self._net_rows = rows if self.cfg.speed.apply_mounting_roll else strip_roll(np.array(rows)).tolist()
        return self._net_rows

    def _wheel_line(self, t: float, omega, f, busy: bool) -> None:
        """(3b) the wheel-rotation line (:mod:`odonetd.speed.wheel_line`): the raw sample and the
        navigator's speed track in, a wheel-speed measurement to the navigator when one is made;
        ``busy``: the sample carried a GNSS fix (the line's own work then waits a sample)."""
        track = self.nav.speed_track()
        if track is None:
            return
        m = self.wheel_line.push(t, omega, f, track, busy)
        if m is not None:
            self.nav.add_speed(m.t_s, m.speed_mps, m.sigma_mps, "wheel_line")
            self._c.wheel_line_t = t

    def _wheel_line_live(self, t: float) -> bool:
        """The wheel line measures the speed now: it then stands in for the network's speed."""
        hold = self.cfg.speed.wheel_line.supersedes_network_s
        return self.wheel_line is not None and hold > 0.0 and t - self._c.wheel_line_t <= hold

    def _offer_label(self, t: float, tstate: str, omega_v: np.ndarray, f_v: np.ndarray) -> None:
        """Offer the compensated sample (what the network sees) to the label store, labelled with the
        filter's forward speed at the wheel point; "good" only while that speed is GNSS-aided, time is
        synchronised, the mounting is known, and no IMU fault or filter/GNSS disagreement is flagged."""
        sol = self.nav.solution if self.nav_running else None
        if sol is None or not sol.initialised:
            self.labels.add(t, omega_v, f_v, math.nan, math.nan, False)
            return
        c = self._c
        good = bool(
            sol.time_since_gnss_s <= self.cfg.core.gnss_aided_within_s
            and tstate in GOOD_STATES
            and sol.mounting_status != "none"
            and t >= c.fault_until
            and not c.rate_mismatch
            and not self._gnss_disagrees(t, sol)
        )
        self.labels.add(t, omega_v, f_v, sol.speed_mps, sol.speed_sd_mps, good)

    # ------------------------------------------------------------------ outputs

    def _outputs(self, t: float, tstate: str, pseudo: PseudoOdoOutput | None) -> list[Output]:
        out: list[Output] = []
        speed_due = self._speed_sched.due(t)
        status_due = self._status_sched.due(t)
        esf_due = self._esf_sched is not None and self._esf_sched.due(t)
        sol: NavSolution | SpeedSolution | None = None
        if self.nav_running:
            # the whole solution where the status frames or the sample's observer need it; the speed
            # frames alone need its speed part
            sol = self.nav.solution if status_due or self.on_sample is not None else self.nav.speed_solution
        speed_frame = None
        if speed_due:
            speed_frame = self._speed_frame(t, tstate, sol)
            out.append(self._emit_speed(t, speed_frame))
        if status_due:
            out.extend(self._status_frames(t, sol, imu_stale=False))
        if esf_due:
            if speed_frame is None:
                speed_frame = self._speed_frame(t, tstate, sol)
            # the receiver's own ground speed is not sent back to it as a wheel speed (it would count it twice)
            if speed_frame.valid and speed_frame.speed_mps is not None and not _is_receiver_speed(speed_frame):
                tag = int(round(t * 1000)) % (1 << 32)
                out.append(SerialOut(t, encode_esf_meas_speed(tag, speed_frame.speed_mps)))
        if self.on_sample is not None:
            self.on_sample(CoreSample(t, tstate, sol, pseudo, speed_frame, self.nav.C_bv))
        return out

    def _speed_frame(self, t: float, tstate: str, sol: NavSolution | SpeedSolution | None) -> cf.SpeedFrame:
        cfg = self.cfg.core
        c = self._c
        fault = bool(t < c.fault_until or c.rate_mismatch)
        time_bad = tstate not in GOOD_STATES
        latency = None if c.latency_s is None else int(min(max(round(c.latency_s * 1000), 0), 254))
        counter = self._alive["speed"].next() if not self._j1939 else 0
        if sol is not None and sol.initialised and math.isfinite(sol.speed_mps) and math.isfinite(sol.speed_sd_mps):
            sd = sol.speed_sd_mps
            return cf.SpeedFrame(
                speed_mps=_clamp(sol.speed_mps, 327.0),
                speed_sd_mps=sd,
                valid=bool(sd <= cfg.invalid_sd_mps and sol.integrity != "failed"),
                zero_velocity=self._standstill(sol),
                gnss_aided=bool(sol.time_since_gnss_s <= cfg.gnss_aided_within_s),
                degraded=bool(fault or time_bad or sd > cfg.degraded_sd_mps or sol.integrity != "ok"
                              or self._gnss_disagrees(t, sol)),
                direction_unknown=False,
                latency_ms=latency,
                counter=counter,
            )
        po = self._last_pseudo
        if cfg.output_before_nav and self._mount_known and po is not None and t - po.t_s < self._pseudo_fresh_s:
            return cf.SpeedFrame(
                speed_mps=_clamp(po.speed_filtered_mps, 327.0),
                speed_sd_mps=po.sigma_mps,
                valid=True,
                zero_velocity=bool(po.zero_velocity),
                gnss_aided=False,
                degraded=True,
                direction_unknown=True,
                latency_ms=latency,
                counter=counter,
            )
        receiver = self._receiver_speed_frame(t, latency, counter) if cfg.output_before_nav else None
        if receiver is not None:
            return receiver
        return cf.SpeedFrame.not_available(counter)

    def _receiver_speed_frame(self, t: float, latency: int | None, counter: int) -> cf.SpeedFrame | None:
        """No mounting known and the filter not up: the ground speed of the last fix, if it is usable
        (a type of ``nav.gnss.fix_types``, within ``core.gnss_aided_within_s``, its sAcc or
        ``nav.gnss.velocity_fallback_sd_mps`` under ``core.invalid_sd_mps``), as the best speed there is."""
        fix = self._c.last_fix
        g = self.cfg.nav.gnss
        if (fix is None or not fix.has_velocity or not 0.0 <= t - fix.t_s <= self.cfg.core.gnss_aided_within_s
                or fix.fix_type.name.lower() not in g.fix_types):  # fmt: skip
            return None
        sd = max(fix.sd_v_mps if math.isfinite(fix.sd_v_mps) else g.velocity_fallback_sd_mps, g.velocity_min_sd_mps)
        if sd > self.cfg.core.invalid_sd_mps:
            return None
        return cf.SpeedFrame(
            speed_mps=_clamp(math.hypot(float(fix.v_n[0]), float(fix.v_n[1])), 327.0),
            speed_sd_mps=sd,
            valid=True,
            zero_velocity=False,
            gnss_aided=True,
            degraded=True,
            direction_unknown=True,
            latency_ms=latency,
            counter=counter,
        )

    def _gnss_disagrees(self, t: float, sol: NavSolution | SpeedSolution) -> bool:
        """Usable fixes keep arriving but the filter has taken none for a while: the filter and GNSS
        disagree (an IMU fault, a GNSS jump), which is not an outage: the speed is flagged degraded.
        So is a receiver whose fixes were refused within the last second as implausible
        (gnss.fix.implausible) or for a time label the PPS-disciplined clock contradicts."""
        refused = self._c.fix_refused_t
        if refused is not None and 0.0 <= t - refused <= 1.0:
            return True
        fix = self._c.last_fix
        if fix is None or t - fix.t_s > 1.0 or sol.time_since_gnss_s <= self.cfg.core.gnss_disagree_s:
            return False
        sd = np.asarray(fix.sd_ned_m, dtype=float)
        return bool(not fix.has_sd or max(sd[0], sd[1]) <= self.cfg.nav.gnss.max_sd_m)

    def _standstill(self, sol: NavSolution | SpeedSolution) -> bool:
        """The speed frame's zero-velocity flag (module docstring)."""
        thr = self.cfg.speed.zero_velocity_mps + 2.0 * sol.speed_sd_mps
        return bool(sol.stationary and abs(sol.speed_mps) <= thr)

    def _emit_speed(self, t: float, frame: cf.SpeedFrame) -> OutFrame:
        self.health.count("out.speed_frames")
        if frame.valid:
            self.health.count("out.speed_valid")
            if frame.degraded:
                self.health.count("out.speed_degraded")
        if self._j1939:
            ccvs1 = cf.Ccvs1Frame.from_speed_mps(frame.speed_mps, frame.valid)
            return OutFrame(t, self._id_ccvs1, cf.encode_ccvs1(ccvs1), True, "ccvs1")
        return OutFrame(t, self._id_speed, cf.encode_speed(frame), False, "speed")

    def _fusion_mode(self, sol: NavSolution | None) -> cf.FusionMode:
        if sol is None or sol.mode in (FusionMode.INITIALISING, FusionMode.ALIGNING):
            return cf.FusionMode.INITIALISING
        if sol.mode == FusionMode.GNSS_AIDED:
            return cf.FusionMode.GNSS_AIDED
        # PSEUDO_ODO: a speed from the IMU aids the filter, the network's (within the last second) or
        # the wheel line's, which measures every few seconds and meanwhile holds the network's out
        # (_wheel_line_live)
        last = self.nav.health.updates["pseudo_odo"].last_t_s
        if (math.isfinite(last) and sol.t_s - last <= 1.0) or self._wheel_line_live(sol.t_s):
            return cf.FusionMode.PSEUDO_ODO
        return cf.FusionMode.DEAD_RECKONING

    def input_errors(self) -> int:
        lc = self.imu_decoder.counters
        uc = self.ubx.counters
        n = sum(getattr(lc, k) for k in _IMU_ERRORS) + sum(getattr(uc, k) for k in _UBX_ERRORS)
        tc = self.time.counters
        n += tc["fw_time_backwards"] + tc["fw_time_leaps"]
        return (n + self.health.get("imu.non_finite") + self.health.get("imu.out_of_range")
                + self.health.get("imu.time_not_increasing")
                + self.health.get("imu.stuck_axis") + self.health.get("gnss.fix_duplicate")
                + self.health.get("gnss.fix_time_backwards"))

    def _sync_health(self) -> None:
        h = self.health
        h.add_counts("imu.link", self.imu_decoder.counters.as_dict())
        h.add_counts("gnss.ubx", self.ubx.counters.as_dict())
        h.add_counts("gnss.fix", self.fixes.counters.as_dict())
        h.add_counts("time", self.time.counters)
        nh = self.nav.health
        h.add_counts("nav", {k: v for k, v in nh.counters.items()})
        h.add_counts("nav.gated", {k: u.rejected_components for k, u in nh.updates.items()})
        h.add_counts("nav.accepted", {k: u.accepted for k, u in nh.updates.items()})
        if self.pseudo is not None:
            pc = self.pseudo.counters
            h.add_counts("speed", {"outputs": pc.outputs, "gaps": pc.gaps, "bad_samples": pc.bad_samples})
        if self.wheel_line is not None:
            h.add_counts("speed.wheel_line", asdict(self.wheel_line.counters))

    def _status_frames(self, t: float, sol: NavSolution | None, imu_stale: bool) -> list[OutFrame]:
        if self._j1939:
            return []
        self._sync_health()
        c = self._c
        mode = self._fusion_mode(sol)
        if mode != self._fusion_can:
            self._fusion_can = mode
            self.health.set_state("fusion", mode.name.lower())
        fix = c.last_fix
        gnss_stale = c.last_gnss_rx is None or (c.last_imu_rx is not None and
                                               c.last_imu_rx - c.last_gnss_rx > self.cfg.core.gnss_timeout_s)
        align = {"none": cf.AlignmentStatus.NONE, "coarse": cf.AlignmentStatus.COARSE, "fine": cf.AlignmentStatus.FINE}
        mstat = sol.mounting_status if sol is not None else (self._saved.mounting_status if self._saved else "none")
        age = None
        if sol is not None and math.isfinite(sol.time_since_gnss_s):
            age = int(min(max(sol.time_since_gnss_s, 0), 254))
        status = cf.StatusFrame(
            fusion_mode=mode,
            gnss_fix_type=FixType(fix.fix_type) if fix is not None else None,
            alignment=align[mstat],
            imu_stale=imu_stale,
            gnss_stale=gnss_stale,
            input_errors=min(self.input_errors(), 65535),
            output_errors=min(self.output_errors, 65535),
            gnss_age_s=age,
            counter=self._alive["status"].next(),
        )
        po = self._last_pseudo
        fresh = po is not None and t - po.t_s < 1.0
        odo = cf.PseudoOdoFrame(
            net_speed_raw_mps=_clamp(po.speed_raw_mps, 327.0) if fresh else None,
            net_speed_filtered_mps=_clamp(po.speed_filtered_mps, 327.0) if fresh else None,
            odo_scale=_clamp(1.0 + sol.odo_scale, 0.254, 1.0) if sol is not None else None,
            odo_offset_mps=_clamp(sol.odo_offset_mps, 1.27) if sol is not None else None,
            counter=self._alive["odo"].next(),
        )
        self.health.count("out.status_frames")
        return [
            OutFrame(t, self._id_status, cf.encode_status(status), False, "status"),
            OutFrame(t, self._id_odo, cf.encode_pseudo_odo(odo), False, "pseudo_odo"),
        ]

    def silent_in_s(self, t_rx: float) -> float:
        """Seconds from ``t_rx`` until the IMU counts as silent (``core.imu_timeout_s`` after its
        last sample), when :meth:`tick` starts to have work; 0 once it is; inf before the first sample."""
        c = self._c
        if c.last_imu_rx is None or c.last_imu_t is None:
            return math.inf
        return max(0.0, c.last_imu_rx + self.cfg.core.imu_timeout_s - t_rx)

    def tick(self, t_rx: float) -> list[Output]:
        """Call periodically (and at every replayed record): while the IMU is silent for longer
        than ``core.imu_timeout_s``, speed frames go out 'not available' at the configured rate
        on the extrapolated navigation time, and status frames flag the IMU stale."""
        c = self._c
        if c.last_imu_rx is None or c.last_imu_t is None:
            return []
        silent = t_rx - c.last_imu_rx
        if silent <= self.cfg.core.imu_timeout_s:
            return []
        self.health.set_state("imu.stream", "silent", f"no IMU sample for {silent:.1f} s", level=logging.WARNING)
        t_now = c.last_imu_t + silent
        out: list[Output] = []
        sched = self._speed_sched
        n = 0
        while sched.next_t is not None and sched.next_t <= t_now and n < 1000:
            t = sched.next_t
            sched.due(t)
            counter = self._alive["speed"].next() if not self._j1939 else 0
            out.append(self._emit_speed(t, cf.SpeedFrame.not_available(counter)))
            self.health.count("out.speed_not_available")
            if self._status_sched.next_t is not None and t >= self._status_sched.next_t:
                self._status_sched.due(t)
                out.extend(self._status_frames(t, None, imu_stale=True))
            n += 1
        return out

    def snapshot(self) -> dict:
        """Counters and states for the metrics file."""
        self._sync_health()
        return self.health.snapshot(
            time_state=self.time.state,
            nav_running=self.nav_running,
            nav_restarts=self.nav_restarts,
            fusion_mode=self._fusion_can.name.lower(),
            input_errors=self.input_errors(),
        )


def _is_receiver_speed(frame: cf.SpeedFrame) -> bool:
    """The frame carries the receiver's ground speed sent before the filter is up: the only frame
    both GNSS-aided and of unknown direction (the filter knows the direction, the network is not GNSS)."""
    return bool(frame.gnss_aided and frame.direction_unknown)


def _clamp(x: float, lim: float, center: float = 0.0) -> float:
    return float(min(max(x, center - lim), center + lim))
