"""The daemon's configuration: the root :class:`Config` composing every section, and its loader.

Each subsystem declares its section as a frozen dataclass with :func:`odonetd.params.param`
fields (see :mod:`odonetd.params`); this module composes them:

    inputs.imu / inputs.gnss   serial ports (path, baud, reopen backoff, receiver rate config)
    output                     CAN interface and frames, ESF-MEAS to a u-blox DR receiver
    time                       firmware clock -> GPS time (odonetd.timesync)
    nav                        the navigation filter (odonetd.nav.config.NavConfig)
    speed                      OdoNet and its post-processing (odonetd.speed.config.SpeedConfig)
    recorder, persistence, health, logging

:func:`load_config` reads YAML and refuses, with one line naming the file, the key and the
value, anything wrong: a missing or unreadable file, a YAML syntax error (with its line), an
unknown key, a wrong type, a value out of range, and a config file (or model file) that users
other than its owner and root could modify (:func:`check_private_file`), since whoever writes
it controls the daemon. ``systemd/odonetd.yaml`` is the complete default, generated from this
module's documentation by ``tools/gen_default_config.py``.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from odonetd.params import ConfigError, build, param, section
from odonetd.speed.config import SpeedConfig
from odonetd.timesync import TimeSyncConfig

try:  # the navigation filter's section, once odonetd.nav.config exists
    from odonetd.nav.config import NavConfig  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - only before the nav core lands

    @dataclass(frozen=True)
    class NavConfig:  # type: ignore[no-redef]
        """Placeholder: odonetd.nav.config is not available in this build."""


DEFAULT_CONFIG_PATH = Path("/etc/odonetd/odonetd.yaml")


@dataclass(frozen=True)
class ImuInputConfig:
    port: Path = param(Path("/dev/ttyIMU"), doc="serial device of the IMU board (a udev symlink is best)", user=True)
    baud: int = param(921600, lo=1200, hi=12_000_000, unit="Bd", doc="baud rate of the IMU link", user=True)
    backoff_min_s: float = param(0.2, lo=0.01, hi=60.0, unit="s", doc="first wait before reopening a lost port")
    backoff_max_s: float = param(5.0, lo=0.01, hi=600.0, unit="s", doc="longest wait between reopen attempts")
    idle_reopen_s: float = param(
        5.0, lo=0.0, hi=3600.0, unit="s", doc="reopen the port after this long without a byte (0: never)"
    )


@dataclass(frozen=True)
class GnssInputConfig:
    port: Path = param(Path("/dev/ttyGNSS"), doc="serial device of the u-blox receiver (ZED-F9P)", user=True)
    baud: int = param(460800, lo=1200, hi=12_000_000, unit="Bd", doc="baud rate of the receiver's port", user=True)
    backoff_min_s: float = param(0.2, lo=0.01, hi=60.0, unit="s", doc="first wait before reopening a lost port")
    backoff_max_s: float = param(5.0, lo=0.01, hi=600.0, unit="s", doc="longest wait between reopen attempts")
    idle_reopen_s: float = param(
        5.0, lo=0.0, hi=3600.0, unit="s", doc="reopen the port after this long without a byte (0: never)"
    )
    configure_rates: bool = param(
        False, doc="send UBX CFG-VALSET at start to set the solution and message rates (meas_rate_ms, nav_pvt_rate, nav_hpposllh_rate; RAM layer only)", user=True,
    )
    receiver_port: Literal["UART1", "UART2", "USB"] = param(
        "UART1", doc="which receiver port the daemon is connected to (for the CFG-MSGOUT keys)", user=True,
    )
    meas_rate_ms: int = param(200, lo=25, hi=10000, unit="ms", doc="CFG-RATE-MEAS: navigation solution period")
    nav_pvt_rate: int = param(1, lo=0, hi=255, unit="epochs", doc="NAV-PVT output every this many solutions (0: off)")
    nav_hpposllh_rate: int = param(
        1, lo=0, hi=255, unit="epochs", doc="NAV-HPPOSLLH output every this many solutions (0: off)"
    )


@dataclass(frozen=True)
class InputsConfig:
    imu: ImuInputConfig = section(ImuInputConfig, doc="the IMU board (firmware protocol)")
    gnss: GnssInputConfig = section(GnssInputConfig, doc="the GNSS receiver (UBX)")


@dataclass(frozen=True)
class EsfMeasConfig:
    enabled: bool = param(False, doc="also send the speed as UBX-ESF-MEAS to a u-blox dead-reckoning receiver", user=True)
    port: Path = param(Path("/dev/ttyDR"), doc="serial device of that receiver (ZED-F9R)", user=True)
    baud: int = param(115200, lo=1200, hi=12_000_000, unit="Bd", doc="its baud rate", user=True)
    rate_hz: float = param(10.0, lo=1.0, hi=50.0, unit="Hz", doc="ESF-MEAS rate (u-blox suggests 10 Hz, steady)")


@dataclass(frozen=True)
class OutputConfig:
    interface: Literal["socketcan", "virtual", "candump-log"] = param(
        "socketcan", doc="python-can 'socketcan' or 'virtual' bus, or a candump .log file", user=True,
    )
    channel: str = param("can0", doc="CAN interface (socketcan), virtual channel name, or the channel name in the log", user=True)
    log_path: Path = param(Path("/var/log/odonetd/can.log"), doc="the candump .log file (interface candump-log)", user=True)
    log_rotate_mb: float = param(
        64.0, lo=0.0, hi=1e6, unit="MiB",
        doc="candump-log: the file is appended to across restarts and renamed with a time stamp beyond this size (0: never)",
    )
    log_keep: int = param(8, lo=0, hi=100000, unit="files", doc="candump-log: rotated files kept, the oldest deleted (0: all kept)")
    frame_format: Literal["odonetd", "j1939-ccvs1"] = param(
        "odonetd", doc="odonetd speed+status frames (firmware_protocol/odonetd.dbc) or J1939 CCVS1 (PGN 65265)", user=True,
    )
    can_base_id: int = param(
        0x2A0, lo=0, hi=0x7FD, doc="11-bit ID of the speed frame; status and pseudo-odometer frames use base+1, base+2", user=True,
    )
    j1939_source_address: int = param(0x80, lo=0, hi=253, doc="J1939 source address of this box (CCVS1 only)", user=True)
    j1939_priority: int = param(6, lo=0, hi=7, doc="J1939 priority of CCVS1")
    speed_rate_hz: float = param(50.0, lo=1.0, hi=50.0, unit="Hz", doc="speed (or CCVS1) frame rate, at most the IMU rate")
    status_rate_hz: float = param(1.0, lo=0.1, hi=10.0, unit="Hz", doc="status frame rate (odonetd format)")
    queue_max: int = param(64, lo=1, hi=100000, unit="frames", doc="frames held while the bus refuses (oldest dropped)")
    max_age_s: float = param(0.5, lo=0.01, hi=60.0, unit="s", doc="a queued frame older than this is dropped as stale")
    retry_period_s: float = param(0.1, lo=0.001, hi=10.0, unit="s", doc="retry period while the bus is down or full")
    reopen_period_s: float = param(1.0, lo=0.01, hi=600.0, unit="s", doc="retry period for opening a missing interface")
    esf_meas: EsfMeasConfig = section(EsfMeasConfig, doc="UBX-ESF-MEAS speed output")


@dataclass(frozen=True)
class RecorderConfig:
    enabled: bool = param(True, doc="record every byte received on each input (for replay and diagnosis)", user=True)
    directory: Path = param(Path("/var/log/odonetd/recordings"), doc="where the recording files go", user=True)
    rotate_mb: float = param(16.0, lo=0.01, hi=4096.0, unit="MiB", doc="start a new file beyond this size")
    max_total_mb: float = param(512.0, lo=0.1, hi=1e6, unit="MiB", doc="delete the oldest files beyond this total", user=True)
    flush_period_s: float = param(0.5, lo=0.05, hi=1.0, unit="s", doc="write + fsync at least this often (a power cut loses at most this plus one flush)")


@dataclass(frozen=True)
class PersistenceConfig:
    state_file: Path = param(Path("/var/lib/odonetd/state.json"), doc="biases, mounting, odometer scale/offset", user=True)
    save_period_s: float = param(300.0, lo=1.0, hi=86400.0, unit="s", doc="save this often (and on stop)")
    load_at_start: bool = param(True, doc="start from the saved state (a corrupt file is refused and ignored)")


@dataclass(frozen=True)
class HealthConfig:
    metrics_file: Path = param(Path("/run/odonetd/metrics.json"), doc="JSON snapshot read by 'odonetd status'", user=True)
    metrics_period_s: float = param(1.0, lo=0.1, hi=3600.0, unit="s", doc="how often the metrics file is rewritten")
    prometheus_textfile: Path | None = param(
        None,
        doc="also write the metrics here in Prometheus text format, for node_exporter's textfile collector "
        "(a .prom file, replaced atomically, labelled with the version and the model's sha256); unset: not written", user=True,
    )
    overrun_ms: float = param(
        20.0, lo=0.1, hi=10000.0, unit="ms", doc="processing one input chunk longer than this is a timing overrun"
    )


@dataclass(frozen=True)
class LoggingConfig:
    level: Literal["debug", "info", "warning", "error"] = param("info", doc="log level (to stderr: the journal)", user=True)


@dataclass(frozen=True)
class CoreConfig:
    sync_wait_s: float = param(
        10.0, lo=0.0, hi=600.0, unit="s", doc="wait this long for PPS sync before navigating on coarse time"
    )
    max_imu_gap_s: float = param(
        0.5, lo=0.03, hi=60.0, unit="s",
        doc="an IMU gap longer than this flags the speed degraded for core.fault_hold_s (counted imu.gaps; "
        "the filter bridges it, nav.imu.max_gap_s)",
    )
    max_fix_age_s: float = param(
        1.0, lo=0.05, hi=60.0, unit="s", doc="a fix older (or newer) than this against IMU time is dropped"
    )
    output_before_nav: bool = param(
        True,
        doc="before the filter is up, send the network speed flagged degraded when a mounting is known (saved or "
        "configured), else the receiver's ground speed (a usable fix's, flagged GNSS-aided, degraded and direction "
        "unknown), else 'not available'",
    )
    degraded_sd_mps: float = param(0.5, lo=0.01, hi=100.0, unit="m/s", doc="speed std above this sets the degraded flag")
    invalid_sd_mps: float = param(3.0, lo=0.01, hi=100.0, unit="m/s", doc="speed std above this clears the valid flag")
    fault_hold_s: float = param(
        2.0, lo=0.0, hi=600.0, unit="s", doc="an input fault (IMU status, NaN, gap, clock jump) flags degraded this long"
    )
    stuck_samples: int = param(
        25, lo=3, hi=10000,
        doc="an IMU axis repeating its raw value bit for bit this many samples in a row is stuck: "
        "counted (imu.stuck_axis) and flagged degraded (a live MEMS axis never repeats that long)",
    )
    imu_timeout_s: float = param(
        0.2, lo=0.05, hi=10.0, unit="s", doc="no IMU sample for this long: speed frames 'not available', IMU stale"
    )
    gnss_timeout_s: float = param(2.0, lo=0.2, hi=60.0, unit="s", doc="no UBX message for this long: GNSS stale")
    gnss_aided_within_s: float = param(1.0, lo=0.1, hi=60.0, unit="s", doc="gnss_aided flag: a fix used within this")
    gnss_disagree_s: float = param(
        3.0, lo=0.2, hi=600.0, unit="s",
        doc="usable fixes arriving but none taken by the filter for this long: the speed is flagged degraded",
    )


@dataclass(frozen=True)
class Config:
    inputs: InputsConfig = section(InputsConfig, doc="serial inputs")
    output: OutputConfig = section(OutputConfig, doc="CAN output")
    time: TimeSyncConfig = section(TimeSyncConfig, doc="firmware clock to GPS time")
    core: CoreConfig = section(CoreConfig, doc="processing core")
    nav: NavConfig = section(NavConfig, doc="navigation filter (INS/GNSS EKF)")
    speed: SpeedConfig = section(SpeedConfig, doc="OdoNet pseudo-odometer")
    recorder: RecorderConfig = section(RecorderConfig, doc="input recorder")
    persistence: PersistenceConfig = section(PersistenceConfig, doc="saved estimator state")
    health: HealthConfig = section(HealthConfig, doc="health metrics")
    logging: LoggingConfig = section(LoggingConfig, doc="logging")


# Defaults of the daemon that differ from a section's own defaults, because the daemon's inputs
# fix them: an IMU_SAMPLE of the firmware link is the mean over the interval ending at its stamp
# (firmware_protocol/SPEC.md), so the filter integrates it as such. A config file's own values
# take precedence.
DAEMON_DEFAULTS: dict[str, Any] = {"nav": {"imu": {"sample_convention": "average"}}}


def _merge(base: Any, over: Any) -> Any:
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base.get(k), v) if k in base else v
        return out
    return over


def default_config() -> Config:
    """The daemon's configuration when the file sets nothing (``Config()`` + :data:`DAEMON_DEFAULTS`)."""
    return build(Config, DAEMON_DEFAULTS, source="<defaults>")


def check_private_file(path: str | Path, what: str = "file") -> None:
    """Refuse a file that users other than its owner and root could modify.

    Refused: a file writable by others (``o+w``), writable by its group unless that group is
    root's, owned by a user other than root and the running user, or in a folder that others can
    write to without the sticky bit (they could replace it). Raises ConfigError (one line).
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"{path}: {what} cannot be read: {exc.strerror}") from None
    mode = st.st_mode
    perms = stat.filemode(mode)
    if mode & stat.S_IWOTH:
        raise ConfigError(f"{path}: {what} is writable by any user (mode {perms}); refusing it (chmod o-w)")
    if mode & stat.S_IWGRP and st.st_gid != 0:
        raise ConfigError(f"{path}: {what} is writable by group {st.st_gid} (mode {perms}); refusing it (chmod g-w)")
    if st.st_uid not in (0, os.geteuid()):
        raise ConfigError(f"{path}: {what} is owned by user {st.st_uid}, not root or this user; refusing it")
    parent = path.resolve().parent
    try:
        pst = parent.stat()
    except OSError:
        return
    if pst.st_mode & stat.S_IWOTH and not pst.st_mode & stat.S_ISVTX:
        raise ConfigError(f"{path}: {what} is in folder {parent} that any user can write to; refusing it")


def load_config(path: str | Path, *, check_permissions: bool = True) -> Config:
    """Read, validate and return the configuration in ``path`` (ConfigError: one line)."""
    path = Path(path)
    source = str(path)
    if check_permissions:
        check_private_file(path, "config file")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: config file does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{source}: config file cannot be read: {exc}") from None
    data = parse_yaml(text, source)
    return config_from_mapping(data, source)


def parse_yaml(text: str, source: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        if mark is not None:
            raise ConfigError(
                f"{source}:{mark.line + 1}:{mark.column + 1}: YAML syntax error: {problem}"
            ) from None
        raise ConfigError(f"{source}: YAML syntax error: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{source}: YAML refused: nested too deep") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"{source}: YAML value refused: {str(exc).splitlines()[0]}") from None


def config_from_mapping(data: Any, source: str = "<config>") -> Config:
    """Validate a parsed mapping into the daemon's Config (with :data:`DAEMON_DEFAULTS` under it)."""
    if data is None:
        data = {}
    if isinstance(data, dict):
        data = _merge(DAEMON_DEFAULTS, data)
    return build(Config, data, source=source)
