"""The CAN frames odonetd emits: layouts (written once, as data), encoders and decoders.

The layouts below are the single source of ``firmware_protocol/odonetd.dbc``, which
``tools/gen_dbc.py`` generates from them (a test checks that the committed DBC is up to date, and
that cantools, loading it, decodes every frame to the same values as :func:`decode`).

Frames (classic CAN, 8 data bytes, Intel/little-endian signals):

- ``ODONETD_SPEED`` (11-bit ID ``base_id + 0``, default 0x2A0, every output sample, 50 Hz):
  forward speed and its standard deviation, validity flags, alive counter, E2E CRC.
- ``ODONETD_STATUS`` (``base_id + 1``, 1 Hz): fusion mode, GNSS fix type, mounting-alignment
  status, input/output error counters (saturating), age of the last GNSS fix.
- ``ODONETD_PSEUDO_ODO`` (``base_id + 2``, 1 Hz): the network's raw and filtered speed and the
  pseudo-odometer's online scale and offset (they do not fit into STATUS's 64 bits).
- ``CCVS1`` (J1939 PGN 65265, 29-bit ID, priority 6, configurable source address): SPN 84
  wheel-based vehicle speed, 1/256 km/h; every other byte 0xFF (not available).

The default base ID 0x2A0 sits in the middle of the 11-bit range: below the diagnostic IDs
(0x7DF, 0x7E0-0x7EF), above the usual powertrain IDs. An installer on a shared bus picks a free
range; the encoders take the data only and :func:`frame_ids` gives the IDs for a base.

E2E protection (SPEED, STATUS, PSEUDO_ODO): byte 0 holds CRC-8/SAE-J1850 (AUTOSAR
``Crc_CalculateCRC8``, see crc.py) over the 16-bit data ID (low byte first) followed by bytes
1..7; bits 8-11 hold a 4-bit alive counter that the sender increments (mod 16) per frame. A
receiver refuses a frame whose CRC fails and treats a repeated or skipped counter as a lost or
stale frame. The data IDs are per frame type (:data:`DATA_IDS`), configurable.

"Not available" raw values are declared in the DBC as value tables; they decode to ``None``.
While the filter initialises, SPEED carries ``valid = False`` and speed/sd not available.

Public API::

    encode_speed(SpeedFrame, data_id=...) -> bytes;   decode_speed(data, data_id=...) -> SpeedFrame
    encode_status(StatusFrame) / decode_status(data);  encode_pseudo_odo / decode_pseudo_odo
    encode_ccvs1(Ccvs1Frame) -> bytes;                 decode_ccvs1(data) -> Ccvs1Frame
    frame_ids(base_id=0x2A0) -> dict[name, id];        ccvs1_can_id(source_address=0x80) -> int
    AliveCounter().next() -> int;                       e2e_crc(data_id, data) -> int
    decode(name, data) / encode(frame)                  # by frame name / by dataclass type
"""

from __future__ import annotations

import enum
import math
import operator
from dataclasses import dataclass
from typing import Any

from firmware_protocol.crc import crc8_sae_j1850
from odonetd.gnss.fix import FixType

__all__ = [
    "DEFAULT_BASE_ID",
    "DEFAULT_J1939_SA",
    "DATA_IDS",
    "FusionMode",
    "AlignmentStatus",
    "SpeedFrame",
    "StatusFrame",
    "PseudoOdoFrame",
    "Ccvs1Frame",
    "Signal",
    "FrameLayout",
    "LAYOUTS",
    "E2EError",
    "AliveCounter",
    "e2e_crc",
    "frame_ids",
    "ccvs1_can_id",
    "encode",
    "decode",
    "encode_speed",
    "decode_speed",
    "encode_status",
    "decode_status",
    "encode_pseudo_odo",
    "decode_pseudo_odo",
    "encode_ccvs1",
    "decode_ccvs1",
]

DEFAULT_BASE_ID = 0x2A0
DEFAULT_J1939_SA = 0x80  # 128: first of the self-configurable addresses (J1939-81); set it per vehicle
J1939_CCVS1_PGN = 65265
J1939_PRIORITY = 6
DATA_IDS = {"ODONETD_SPEED": 0x0D01, "ODONETD_STATUS": 0x0D02, "ODONETD_PSEUDO_ODO": 0x0D03}


class FusionMode(enum.IntEnum):
    INITIALISING = 0  # no speed yet (alignment, first fixes)
    GNSS_AIDED = 1  # INS with GNSS updates
    PSEUDO_ODO = 2  # GNSS absent, INS aided by a speed from the IMU: the network's pseudo-odometer or the wheel-rotation line (and NHC/ZUPT)
    DEAD_RECKONING = 3  # neither GNSS nor pseudo-odometer: INS with constraints only
    DISABLED = 4  # output switched off or a fault that stops the estimate


class AlignmentStatus(enum.IntEnum):
    NONE = 0  # IMU mounting angles not yet estimated
    COARSE = 1  # from the first drive (yaw from GNSS course, pitch from gravity)
    FINE = 2  # converged in the filter


@dataclass(frozen=True)
class SpeedFrame:
    """Forward speed of the vehicle (x of the vehicle frame). ``None`` = not available."""

    speed_mps: float | None = None  # signed, 0.01 m/s, +-327.67
    speed_sd_mps: float | None = None  # 1-sigma, 0.001 m/s, 0..65.534 (saturates)
    valid: bool = False  # the speed is fit for use (consumers ignore it when False)
    zero_velocity: bool = False  # standstill detected
    gnss_aided: bool = False  # a GNSS fix was used within the last second
    degraded: bool = False  # valid but outside the accuracy the system was tuned for
    direction_unknown: bool = False  # the sign of the speed is not observed (reversing)
    latency_ms: int | None = None  # from the time of validity to transmission, 0..254 (saturates)
    counter: int = 0  # alive counter 0..15

    @classmethod
    def not_available(cls, counter: int = 0) -> SpeedFrame:
        return cls(counter=counter)


@dataclass(frozen=True)
class StatusFrame:
    fusion_mode: FusionMode = FusionMode.INITIALISING
    gnss_fix_type: FixType | None = None  # None = no receiver / not available
    alignment: AlignmentStatus = AlignmentStatus.NONE
    imu_stale: bool = False  # no IMU sample within the input timeout
    gnss_stale: bool = False  # no GNSS message within the input timeout
    input_errors: int = 0  # dropped/refused input frames since start, saturates at 65535
    output_errors: int = 0  # failed CAN/serial transmissions since start, saturates at 65535
    gnss_age_s: int | None = None  # seconds since the last used fix, saturates at 254; None = never
    counter: int = 0


@dataclass(frozen=True)
class PseudoOdoFrame:
    net_speed_raw_mps: float | None = None  # the network's output, 0.01 m/s
    net_speed_filtered_mps: float | None = None  # after the low-pass, 0.01 m/s
    odo_scale: float | None = None  # online scale factor, 1 +- 0.254 in steps of 0.002
    odo_offset_mps: float | None = None  # online offset, +-1.27 m/s in steps of 0.01
    counter: int = 0


@dataclass(frozen=True)
class Ccvs1Frame:
    """J1939 CCVS1 as odonetd sends it: only SPN 84 is carried."""

    wheel_speed_kmh: float | None = None  # 0..250.996 km/h, 1/256 km/h; None = not available
    error: bool = False  # send the J1939 error indicator (0xFE00) instead of a value

    @classmethod
    def from_speed_mps(cls, speed_mps: float | None, valid: bool = True) -> Ccvs1Frame:
        """SPN 84 is unsigned: the magnitude is sent; out of range or invalid -> error / n/a."""
        if speed_mps is None or not valid:
            return cls(None)
        kmh = abs(speed_mps) * 3.6
        if not math.isfinite(kmh) or kmh > _CCVS1_MAX_KMH:
            return cls(None, error=True)
        return cls(kmh)


@dataclass(frozen=True)
class Signal:
    """One signal of a frame. Intel byte order: ``start`` is the bit number of the LSB
    (bit 0 = LSB of byte 0). physical = raw / per_unit + offset (DBC factor = 1/per_unit)."""

    name: str  # DBC signal name
    attr: str  # dataclass attribute ("" for the CRC)
    start: int
    length: int
    signed: bool = False
    per_unit: int = 1
    offset: float = 0.0
    unit: str = ""
    na: int | None = None  # raw value meaning "not available" (None in the dataclass)
    choices: dict[int, str] | None = None  # value table (enums, NA, indicators)
    saturate: bool = False  # the encoder clamps to the range instead of refusing
    kind: str = "int"  # int, float, bool, enum, crc
    enum_cls: type | None = None
    comment: str = ""
    raw_min: int | None = None  # narrower valid raw range than the bit length allows
    raw_max: int | None = None

    @property
    def raw_range(self) -> tuple[int, int]:
        if self.signed:
            lo, hi = -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        else:
            lo, hi = 0, (1 << self.length) - 1
        if self.na == lo:
            lo += 1
        elif self.na == hi:
            hi -= 1
        if self.raw_min is not None:
            lo = self.raw_min
        if self.raw_max is not None:
            hi = self.raw_max
        return lo, hi

    @property
    def factor(self) -> float:
        return 1.0 / self.per_unit

    def physical(self, raw: int) -> float:
        return raw / self.per_unit + self.offset


@dataclass(frozen=True)
class FrameLayout:
    name: str
    default_id: int  # 11-bit ID for base 0x2A0, or the 29-bit ID for the default source address
    extended: bool
    cycle_ms: int
    cls: type
    signals: tuple[Signal, ...]
    comment: str
    e2e: bool = True  # byte 0 CRC + alive counter
    fill: int = 0x00  # value of bits no signal covers (0xFF for J1939: "not available")

    @property
    def dlc(self) -> int:
        return 8


_NA = "NOT_AVAILABLE"


def _crc_signal(prefix: str) -> Signal:
    return Signal(f"{prefix}_CRC", "", 0, 8, kind="crc",
                  comment="CRC-8/SAE-J1850 over the data ID (low byte first) and bytes 1..7")


def _counter_signal(prefix: str) -> Signal:
    return Signal(f"{prefix}_Counter", "counter", 8, 4, comment="alive counter, +1 (mod 16) per frame")


_CCVS1_MAX_RAW = 0xFAFF  # J1939 2-byte parameters: 0xFB00.. indicators, 0xFE00.. error, 0xFF00.. n/a
_J1939_ERROR = 0xFE00
_CCVS1_MAX_KMH = _CCVS1_MAX_RAW / 256

LAYOUTS: dict[str, FrameLayout] = {
    lay.name: lay
    for lay in (
        FrameLayout(
            "ODONETD_SPEED", DEFAULT_BASE_ID, False, 20, SpeedFrame,
            (
                _crc_signal("SPEED"),
                _counter_signal("SPEED"),
                Signal("SPEED_Valid", "valid", 12, 1, kind="bool", comment="1 = speed fit for use"),
                Signal("SPEED_ZeroVelocity", "zero_velocity", 13, 1, kind="bool", comment="1 = standstill"),
                Signal("SPEED_GnssAided", "gnss_aided", 14, 1, kind="bool", comment="1 = GNSS used within the last second"),
                Signal("SPEED_Degraded", "degraded", 15, 1, kind="bool", comment="1 = valid but degraded accuracy"),
                Signal("SPEED_Speed", "speed_mps", 16, 16, signed=True, per_unit=100, unit="m/s", na=-32768,
                       choices={-32768: _NA}, kind="float", comment="forward speed, vehicle x axis"),
                Signal("SPEED_SpeedSd", "speed_sd_mps", 32, 16, per_unit=1000, unit="m/s", na=0xFFFF,
                       choices={0xFFFF: _NA}, saturate=True, kind="float", comment="1-sigma of SPEED_Speed"),
                Signal("SPEED_DirectionUnknown", "direction_unknown", 48, 1, kind="bool",
                       comment="1 = the sign of the speed is not observed"),
                Signal("SPEED_Latency", "latency_ms", 56, 8, unit="ms", na=0xFF, choices={0xFF: _NA},
                       saturate=True, comment="time of validity to transmission"),
            ),
            "Forward speed estimate (virtual wheel speed), one frame per output sample.",
        ),
        FrameLayout(
            "ODONETD_STATUS", DEFAULT_BASE_ID + 1, False, 1000, StatusFrame,
            (
                _crc_signal("STATUS"),
                _counter_signal("STATUS"),
                Signal("STATUS_FusionMode", "fusion_mode", 12, 4, kind="enum", enum_cls=FusionMode,
                       choices={m.value: m.name for m in FusionMode}, raw_max=max(FusionMode)),
                Signal("STATUS_GnssFixType", "gnss_fix_type", 16, 3, kind="enum", enum_cls=FixType, na=7,
                       choices={**{m.value: m.name for m in FixType}, 7: _NA}, raw_max=max(FixType)),
                Signal("STATUS_Alignment", "alignment", 19, 2, kind="enum", enum_cls=AlignmentStatus,
                       choices={m.value: m.name for m in AlignmentStatus}, raw_max=max(AlignmentStatus),
                       comment="IMU mounting-angle estimate"),
                Signal("STATUS_ImuStale", "imu_stale", 21, 1, kind="bool", comment="1 = no IMU sample within the timeout"),
                Signal("STATUS_GnssStale", "gnss_stale", 22, 1, kind="bool", comment="1 = no GNSS message within the timeout"),
                Signal("STATUS_InputErrors", "input_errors", 24, 16, saturate=True,
                       comment="input frames dropped or refused since start (saturating)"),
                Signal("STATUS_OutputErrors", "output_errors", 40, 16, saturate=True,
                       comment="failed transmissions since start (saturating)"),
                Signal("STATUS_GnssAge", "gnss_age_s", 56, 8, unit="s", na=0xFF, choices={0xFF: _NA},
                       saturate=True, comment="since the last used GNSS fix (saturates at 254)"),
            ),
            "Health of the estimator, 1 Hz.",
        ),
        FrameLayout(
            "ODONETD_PSEUDO_ODO", DEFAULT_BASE_ID + 2, False, 1000, PseudoOdoFrame,
            (
                _crc_signal("ODO"),
                _counter_signal("ODO"),
                Signal("ODO_NetSpeedRaw", "net_speed_raw_mps", 16, 16, signed=True, per_unit=100, unit="m/s",
                       na=-32768, choices={-32768: _NA}, kind="float", comment="network output"),
                Signal("ODO_NetSpeedFiltered", "net_speed_filtered_mps", 32, 16, signed=True, per_unit=100,
                       unit="m/s", na=-32768, choices={-32768: _NA}, kind="float", comment="network output, low-passed"),
                Signal("ODO_Scale", "odo_scale", 48, 8, signed=True, per_unit=500, offset=1.0, na=-128,
                       choices={-128: _NA}, kind="float", comment="pseudo-odometer scale factor estimate"),
                Signal("ODO_Offset", "odo_offset_mps", 56, 8, signed=True, per_unit=100, unit="m/s", na=-128,
                       choices={-128: _NA}, kind="float", comment="pseudo-odometer offset estimate"),
            ),
            "Pseudo-odometer internals, 1 Hz.",
        ),
        FrameLayout(
            "CCVS1", (J1939_PRIORITY << 26) | (J1939_CCVS1_PGN << 8) | DEFAULT_J1939_SA, True, 100, Ccvs1Frame,
            (
                Signal("CCVS1_WheelBasedVehicleSpeed", "wheel_speed_kmh", 8, 16, per_unit=256, unit="km/h",
                       na=0xFFFF, choices={_J1939_ERROR: "ERROR", 0xFFFF: _NA}, kind="float", raw_max=_CCVS1_MAX_RAW,
                       comment="J1939 SPN 84"),
            ),
            "J1939 Cruise Control/Vehicle Speed 1 (PGN 65265). Only SPN 84 is sent; "
            "bytes 1 and 4-8 are 0xFF (not available).",
            e2e=False,
            fill=0xFF,
        ),
    )
}

_BY_CLASS = {lay.cls: lay for lay in LAYOUTS.values()}


class E2EError(ValueError):
    """A received frame failed its CRC, or is not 8 bytes."""


def e2e_crc(data_id: int, data: bytes | bytearray) -> int:
    """The CRC byte of an E2E-protected frame: CRC-8/SAE-J1850 over data ID (LE) + data[1:8]."""
    return crc8_sae_j1850(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + bytes(data[1:8]))


class AliveCounter:
    """The sender's 4-bit alive counter: ``next()`` gives 0, 1, ..., 15, 0, ..."""

    def __init__(self, start: int = 0) -> None:
        self._n = start & 0xF

    def next(self) -> int:
        n = self._n
        self._n = (n + 1) & 0xF
        return n


def frame_ids(base_id: int = DEFAULT_BASE_ID) -> dict[str, int]:
    """The 11-bit IDs of SPEED, STATUS and PSEUDO_ODO for ``base_id``."""
    if not 0 <= base_id <= 0x7FF - 2:
        raise ValueError(f"CAN base ID 0x{base_id:X} leaves no room for 3 frames in the 11-bit range")
    return {"ODONETD_SPEED": base_id, "ODONETD_STATUS": base_id + 1, "ODONETD_PSEUDO_ODO": base_id + 2}


def ccvs1_can_id(source_address: int = DEFAULT_J1939_SA, priority: int = J1939_PRIORITY) -> int:
    """29-bit CAN ID of CCVS1: priority (3 bits), PGN 65265 (PDU2, so no destination), SA."""
    if not 0 <= source_address <= 0xFD:
        raise ValueError(f"J1939 source address {source_address} is not in 0..253")
    if not 0 <= priority <= 7:
        raise ValueError(f"J1939 priority {priority} is not in 0..7")
    return (priority << 26) | (J1939_CCVS1_PGN << 8) | source_address


# --------------------------------------------------------------------------------------------


def _to_raw(lay: FrameLayout, s: Signal, value: Any) -> int:
    where = f"{lay.name}.{s.attr}"
    lo, hi = s.raw_range
    if value is None:
        if s.na is None:
            raise ValueError(f"{where}: None (not available) is not allowed")
        return s.na
    if s.kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{where}: {value!r} is not a bool")
        return int(value)
    if s.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: {value!r} is not a finite number")
        raw = round((value - s.offset) * s.per_unit)
    else:
        try:
            raw = operator.index(value)
        except TypeError:
            raise ValueError(f"{where}: {value!r} is not an integer") from None
    if not lo <= raw <= hi:
        if s.saturate:
            raw = min(max(raw, lo), hi)
        else:
            raise ValueError(f"{where}: {value!r} is outside [{s.physical(lo)}, {s.physical(hi)}] {s.unit}".rstrip())
    return raw


def _from_raw(s: Signal, raw: int) -> Any:
    if s.na is not None and raw == s.na:
        return None
    if s.kind == "bool":
        return bool(raw)
    if s.kind == "float":
        return s.physical(raw)
    if s.kind == "enum":
        return s.enum_cls(raw)  # type: ignore[misc]
    return raw


def _layout_for(frame: Any) -> FrameLayout:
    try:
        return _BY_CLASS[type(frame)]
    except KeyError:
        raise TypeError(f"not an odonetd CAN frame: {type(frame).__name__}") from None


def _encode_plan(lay: FrameLayout) -> tuple[tuple[tuple[Signal, int, int, int, int], ...], int]:
    """The signals of ``lay`` to encode as (signal, mask, start, raw lo, raw hi), and the fill
    bits (the bits no signal covers, where ``lay.fill``); made once per layout."""
    covered = 0
    items = []
    for s in lay.signals:
        mask = (1 << s.length) - 1
        covered |= mask << s.start
        if s.kind != "crc":
            items.append((s, mask, s.start, *s.raw_range))
    fill = ~covered & ((1 << 64) - 1) if lay.fill else 0
    return tuple(items), fill


_PLANS: dict[str, tuple[tuple[tuple[Signal, int, int, int, int], ...], int]] = {}


def _to_raw_fast(lay: FrameLayout, s: Signal, value: Any, lo: int, hi: int) -> int:
    """:func:`_to_raw` with the common cases first (a float in range, a bool, an int in range);
    anything else, and every refusal, goes through :func:`_to_raw` itself."""
    if value is not None:
        kind = s.kind
        if kind == "float" and type(value) is float and math.isfinite(value):
            raw = round((value - s.offset) * s.per_unit)
            if lo <= raw <= hi:
                return raw
        elif kind == "bool" and type(value) is bool:
            return int(value)
        elif kind == "int" and type(value) is int and lo <= value <= hi:
            return value
    return _to_raw(lay, s, value)


def encode(frame: Any, data_id: int | None = None) -> bytes:
    """The 8 data bytes of ``frame`` (any of the frame dataclasses); the CRC is computed here."""
    lay = _layout_for(frame)
    plan = _PLANS.get(lay.name)
    if plan is None:
        plan = _PLANS[lay.name] = _encode_plan(lay)
    items, word = plan
    j1939_error = isinstance(frame, Ccvs1Frame) and frame.error
    for s, mask, start, lo, hi in items:
        if j1939_error:
            raw = _J1939_ERROR  # the J1939 error indicator instead of a value
        else:
            raw = _to_raw_fast(lay, s, getattr(frame, s.attr), lo, hi)
        word |= (raw & mask) << start
    data = bytearray(word.to_bytes(8, "little"))
    if lay.e2e:
        data[0] = e2e_crc(DATA_IDS[lay.name] if data_id is None else data_id, data)
    return bytes(data)


def decode(name: str, data: bytes | bytearray, data_id: int | None = None) -> Any:
    """Decode the data bytes of the frame called ``name`` (a key of LAYOUTS). Raises E2EError
    on a wrong length or CRC, ValueError on a raw value outside its declared range."""
    lay = LAYOUTS[name]
    if len(data) != lay.dlc:
        raise E2EError(f"{name}: {len(data)} data bytes, expected {lay.dlc}")
    if lay.e2e:
        want = e2e_crc(DATA_IDS[name] if data_id is None else data_id, data)
        if data[0] != want:
            raise E2EError(f"{name}: CRC 0x{data[0]:02X}, expected 0x{want:02X}")
    word = int.from_bytes(data, "little")
    kwargs: dict[str, Any] = {}
    for s in lay.signals:
        if s.kind == "crc":
            continue
        raw = (word >> s.start) & ((1 << s.length) - 1)
        if s.signed and raw >> (s.length - 1):
            raw -= 1 << s.length
        if name == "CCVS1" and s.attr == "wheel_speed_kmh" and raw > _CCVS1_MAX_RAW:
            kwargs["error"] = _J1939_ERROR <= raw <= 0xFEFF  # J1939: error indicator; else n/a / reserved
            kwargs[s.attr] = None
            continue
        lo, hi = s.raw_range
        if raw != s.na and not lo <= raw <= hi:
            raise ValueError(f"{name}.{s.attr}: raw value {raw} is outside its range [{lo}, {hi}]")
        kwargs[s.attr] = _from_raw(s, raw)
    return lay.cls(**kwargs)


def encode_speed(frame: SpeedFrame, data_id: int = DATA_IDS["ODONETD_SPEED"]) -> bytes:
    return encode(frame, data_id)


def decode_speed(data: bytes | bytearray, data_id: int = DATA_IDS["ODONETD_SPEED"]) -> SpeedFrame:
    return decode("ODONETD_SPEED", data, data_id)


def encode_status(frame: StatusFrame, data_id: int = DATA_IDS["ODONETD_STATUS"]) -> bytes:
    return encode(frame, data_id)


def decode_status(data: bytes | bytearray, data_id: int = DATA_IDS["ODONETD_STATUS"]) -> StatusFrame:
    return decode("ODONETD_STATUS", data, data_id)


def encode_pseudo_odo(frame: PseudoOdoFrame, data_id: int = DATA_IDS["ODONETD_PSEUDO_ODO"]) -> bytes:
    return encode(frame, data_id)


def decode_pseudo_odo(data: bytes | bytearray, data_id: int = DATA_IDS["ODONETD_PSEUDO_ODO"]) -> PseudoOdoFrame:
    return decode("ODONETD_PSEUDO_ODO", data, data_id)


def encode_ccvs1(frame: Ccvs1Frame) -> bytes:
    return encode(frame)


def decode_ccvs1(data: bytes | bytearray) -> Ccvs1Frame:
    return decode("CCVS1", data)
