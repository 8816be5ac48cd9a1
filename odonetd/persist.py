"""Persisted estimator state: biases, mounting angles, pseudo-odometer scale and offset.

Saved atomically so that a power cut at any moment leaves either the old file or the new one,
never a mixture (write a temporary file in the same folder, fsync it, rename it over the old
one, fsync the folder). The file is JSON with a CRC-32 of its payload; a file that is corrupt,
half-written, of another format or holding non-finite numbers is refused with a one-line
message and ignored (the daemon then starts from its configured defaults), never a crash.

    {"format": "odonetd-state", "version": 1, "t_s": 1.4e9, "crc32": 123,
     "state": {"gyro_bias_rps": [..3], "accel_bias_mps2": [..3], "mounting_rad": [..3], ...}}

What goes into ``state`` is whatever the navigator's ``persisted()`` returns, flattened to
names -> float, list of floats or short string.

The estimates it knows are range-checked on loading (:data:`STATE_RANGES`: biases, mounting,
odometer calibration, the wheel line's k and weights, their stds): a value outside its physical
range is a diverged filter, or a file another program or version wrote with a valid checksum. Out
of range, a field the navigator needs makes the whole file refused with one line naming the field,
its value and the range (the daemon starts from its configured defaults); a field the navigator
can do without (the wheel line's, learned again on the next drive) is dropped with a log line
naming it, and the rest is used.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

FORMAT = "odonetd-state"
VERSION = 1

log = logging.getLogger("odonetd.persist")

_DEG = math.pi / 180.0
# field -> (lowest, highest, unit, optional): the physical range of each value (every element of a
# list). Wide on purpose, a consumer MEMS of the worst kind and any mounting fit inside: what falls
# outside is not an estimate. ``optional``: the navigator does without it (dropped alone).
STATE_RANGES: dict[str, tuple[float, float, str, bool]] = {
    "gyro_bias_rad_s": (-10 * _DEG, 10 * _DEG, "rad/s", False),
    "accel_bias_mps2": (-2.0, 2.0, "m/s^2", False),
    "gyro_bias_sd_rad_s": (0.0, 10 * _DEG, "rad/s", False),
    "accel_bias_sd_mps2": (0.0, 2.0, "m/s^2", False),
    "mounting_euler_rad": (-2 * math.pi, 2 * math.pi, "rad", False),
    "mounting_sd_rad": (0.0, math.pi, "rad", False),
    # the pseudo-odometer reads (1 + odo_scale) x the speed + odo_offset: from 5 % to 10 times the speed
    # (a poor network on an unknown car reads 40 % of it), never of the other sign
    "odo_scale": (-0.95, 9.0, "", False),
    "odo_scale_sd": (0.0, 10.0, "", False),
    "odo_offset_mps": (-10.0, 10.0, "m/s", False),
    "odo_offset_sd_mps": (0.0, 10.0, "m/s", False),
    "wheel_line_k_hz_per_mps": (0.0, 10.0, "Hz/(m/s)", True),  # speed.wheel_line.k_hz_per_mps's range
    "wheel_line_channel_weights": (0.0, 1.0, "", True),
}


class StateFileError(ValueError):
    """The state file was refused; the message is one line naming the file and the reason."""


def atomic_write_bytes(path: str | Path, data: bytes, *, fsync: bool = True, mode: int = 0o644) -> None:
    """Replace ``path`` by ``data`` atomically (temp file + fsync + rename + fsync of the folder)."""
    path = Path(path)
    folder = path.parent
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if fsync:
        dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def _canonical(state: Mapping[str, Any]) -> bytes:
    return json.dumps(state, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _clean(state: Mapping[str, Any], where: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in state.items():
        if not isinstance(key, str):
            raise StateFileError(f"{where}: key {key!r} is not a string")
        if isinstance(value, bool):
            raise StateFileError(f"{where}: '{key}' is a boolean, expected a number")
        if isinstance(value, str):
            if len(value) > 64 or not value.isprintable():
                raise StateFileError(f"{where}: '{key}' is a string that is too long or not printable")
            out[key] = value
            continue
        if isinstance(value, (int, float)):
            seq = [float(value)]
            scalar = True
        else:
            try:
                seq = [float(v) for v in value]
            except (TypeError, ValueError):
                raise StateFileError(f"{where}: '{key}' is {value!r}, expected a number or a list of numbers") from None
            scalar = False
        if not all(math.isfinite(v) for v in seq):
            raise StateFileError(f"{where}: '{key}' holds a non-finite value {value!r}")
        out[key] = seq[0] if scalar else seq
    return out


def _out_of_range(key: str, value: Any) -> str | None:
    """Why ``value`` of ``key`` is outside :data:`STATE_RANGES`, or None."""
    rng = STATE_RANGES.get(key)
    if rng is None or isinstance(value, str):
        return None
    lo, hi, unit, _ = rng
    vals = value if isinstance(value, list) else [value]
    if all(lo <= v <= hi for v in vals):
        return None
    return f"field '{key}' is {value!r}{' ' + unit if unit else ''}, outside {lo:g}..{hi:g}"


def _range_check(state: dict[str, Any], where: str) -> tuple[dict[str, Any], list[str]]:
    """The state without its out-of-range optional fields, and a line for each dropped; raises
    :class:`StateFileError` for an out-of-range field that is not optional."""
    kept, dropped = dict(state), []
    for key, value in state.items():
        why = _out_of_range(key, value)
        if why is None:
            continue
        if not STATE_RANGES[key][3]:
            raise StateFileError(f"{where}: {why}: the saved state is ignored")
        del kept[key]
        dropped.append(f"{where}: {why}: this field is ignored, the rest of the saved state is used")
    return kept, dropped


@dataclass(frozen=True)
class SavedState:
    t_s: float  # navigation time when it was saved
    state: dict[str, Any]
    dropped: tuple[str, ...] = ()  # one line per out-of-range optional field left out of ``state``


def encode_state(state: Mapping[str, Any], t_s: float) -> bytes:
    clean = _clean(state, "state to save")
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "t_s": float(t_s) if math.isfinite(t_s) else 0.0,
        "crc32": zlib.crc32(_canonical(clean)),
        "state": clean,
    }
    return (json.dumps(doc, sort_keys=True, indent=1, allow_nan=False) + "\n").encode()


def save_state(path: str | Path, state: Mapping[str, Any], t_s: float) -> None:
    """Write the state file atomically (raises OSError when the disk refuses)."""
    atomic_write_bytes(path, encode_state(state, t_s), mode=0o600)


def load_state(path: str | Path) -> SavedState:
    """Read and verify the state file; raises :class:`StateFileError` (one line) when refused."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise StateFileError(f"{path}: no saved state (first start)") from None
    except OSError as exc:
        raise StateFileError(f"{path}: cannot be read: {exc.strerror}") from None
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StateFileError(f"{path}: corrupt or half-written ({type(exc).__name__}: {exc}), ignored") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise StateFileError(f"{path}: not an odonetd state file, ignored")
    if doc.get("version") != VERSION:
        raise StateFileError(f"{path}: state format version {doc.get('version')!r}, this daemon reads {VERSION}")
    state = doc.get("state")
    if not isinstance(state, dict):
        raise StateFileError(f"{path}: 'state' is not a mapping, ignored")
    clean = _clean(state, str(path))
    crc = doc.get("crc32")
    if crc != zlib.crc32(_canonical(clean)):
        raise StateFileError(f"{path}: checksum mismatch (stored {crc!r}), ignored")
    t_s = doc.get("t_s")
    if isinstance(t_s, bool) or not isinstance(t_s, (int, float)) or not math.isfinite(t_s):
        raise StateFileError(f"{path}: 't_s' is {t_s!r}, not a finite number")
    kept, dropped = _range_check(clean, str(path))
    for line in dropped:
        log.warning("%s", line)
    return SavedState(t_s=float(t_s), state=kept, dropped=tuple(dropped))


def try_load_state(path: str | Path) -> tuple[SavedState | None, str | None]:
    """(state, None) or (None, the one-line reason it was refused). Never raises."""
    try:
        return load_state(path), None
    except StateFileError as exc:
        return None, str(exc)
