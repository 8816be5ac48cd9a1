"""The IMU serial link, version 1: frame layouts (written once, as data), encoder and decoder.

The byte-level specification is ``firmware_protocol/SPEC.md``; the layouts below are its single
source (the C header ``odonetd_imu.h`` is generated from them by ``tools/gen_c_header.py``, and
the tests check that SPEC.md's tables are rendered from them too).

Public API::

    encode(msg) -> bytes                    # ImuSample | PpsSync | DeviceInfo -> one frame
    dec = FrameDecoder()
    dec.feed(chunk) -> list[message]        # every intact, in-order frame, decoded
    dec.counters                            # LinkCounters: frames_ok and what was dropped, by reason
    dec.buffered                            # bytes held for an incomplete frame (< MAX_FRAME_LEN)
    dec.close() -> list[message]            # end of a replayed stream: frames left in the buffer

Messages are frozen dataclasses in physical units (rad/s, m/s^2, degC, microseconds of the
firmware clock). ``seq`` is the frame's sequence number (one counter for all frames of a boot).

What the decoder drops, and why (each counted in ``LinkCounters``; none is returned):

- ``bad_checksum``: a sync word and plausible header, but the CRC-32 does not match.
- ``bad_length``: a length larger than ``MAX_PAYLOAD``, or not the fixed length of its type.
- ``unknown_type`` / ``bad_version``: CRC-valid frame of a type or protocol version this decoder
  does not know (skipped whole, the CRC vouches for its length).
- ``duplicate``: CRC-valid frame whose ``seq`` equals the last accepted one (a re-sent frame).
- ``out_of_order``: CRC-valid frame whose ``seq`` is behind the last accepted one, i.e.
  ``(seq - last_seq) mod 2^32 >= 2^31``.
- ``time_backwards``: an IMU_SAMPLE (PPS_SYNC) whose timestamp is not later than the previous
  accepted IMU_SAMPLE's (PPS_SYNC's). Its ``seq`` is still taken as received, so it does not
  also count as a sequence gap. When ``TIMELINE_CONFIRM`` such frames of one type come in a row
  (no frame of that type accepted between them) with timestamps increasing among themselves,
  the last of them is accepted and its timestamp becomes the reference (``timeline_adopted``):
  one frame stamped far in the future costs the frames of the next few sample periods, not
  those until the clock reaches its stamp. Judging the jump (a stall, a reset, a wrong sample)
  is left to the receiver's time sync, which sees the stamps of every accepted frame.
- ``garbage_bytes``: bytes that belong to no CRC-valid frame (line noise, bad frames' bytes).
- ``truncated``: a frame still incomplete when :meth:`FrameDecoder.close` ends the stream.

``sequence_gap`` counts frames missing between accepted ones (seq jumps by d: d - 1 missing);
those frames were lost (or corrupted, and counted above as well). ``restarts`` counts firmware
reboots, recognised by a DEVICE_INFO with a new ``boot_id``: the sequence and time checks then
start afresh (a reboot resets both the counter and the firmware clock).
"""

from __future__ import annotations

import enum
import math
import operator
import struct
import zlib
from dataclasses import dataclass, field, fields
from typing import Any, Union

__all__ = [
    "SYNC",
    "PROTOCOL_VERSION",
    "HEADER_LEN",
    "CRC_LEN",
    "MAX_PAYLOAD",
    "MAX_FRAME_LEN",
    "MsgType",
    "ImuStatus",
    "PpsStatus",
    "ImuSample",
    "PpsSync",
    "DeviceInfo",
    "Message",
    "WireField",
    "Layout",
    "LAYOUTS",
    "HEADER_FIELDS",
    "LinkCounters",
    "FrameDecoder",
    "encode",
    "decode_frame",
    "to_raw",
    "layout_table_markdown",
    "SPEC_EXAMPLES",
]

SYNC = b"\xa5\x4f"
PROTOCOL_VERSION = 1
HEADER_LEN = 10
CRC_LEN = 4
MAX_PAYLOAD = 244  # so that a frame is never longer than 258 bytes
MAX_FRAME_LEN = HEADER_LEN + MAX_PAYLOAD + CRC_LEN


class MsgType(enum.IntEnum):
    """Message type byte. 0x04-0x7F are reserved for later standard types, 0x80-0xFF for
    vendor/debug frames; a decoder counts CRC-valid frames of a type it does not know as
    ``unknown_type`` and skips them."""

    IMU_SAMPLE = 0x01
    PPS_SYNC = 0x02
    DEVICE_INFO = 0x03


class ImuStatus(enum.IntFlag):
    """IMU_SAMPLE status bits. Bits 12-15 are reserved (sent as 0, kept if set)."""

    GYRO_SAT_X = 1 << 0  # a raw gyro sample in this interval reached the full-scale range
    GYRO_SAT_Y = 1 << 1
    GYRO_SAT_Z = 1 << 2
    ACCEL_SAT_X = 1 << 3  # a raw accelerometer sample reached the full-scale range
    ACCEL_SAT_Y = 1 << 4
    ACCEL_SAT_Z = 1 << 5
    GYRO_SELF_TEST_FAIL = 1 << 6  # the gyro's power-on self-test failed
    ACCEL_SELF_TEST_FAIL = 1 << 7
    SENSOR_ERROR = 1 << 8  # bus/read error: the values are repeated or interpolated
    CLOCK_NOT_SYNCED = 1 << 9  # no PPS edge latched in the last 2 s
    TEMP_INVALID = 1 << 10  # temperature not available (the field holds -32768)
    SAMPLES_DROPPED = 1 << 11  # raw sensor samples lost inside this output interval


class PpsStatus(enum.IntFlag):
    """PPS_SYNC status bits. Bits 2-15 are reserved."""

    INTERVAL_BAD = 1 << 0  # time since the previous edge is not 1 s within 1000 ppm
    EDGE_MISSED = 1 << 1  # the capture overran: at least one edge was not reported


def _nan() -> float:
    return float("nan")


@dataclass(frozen=True)
class ImuSample:
    """One output sample (50 Hz): angular rate and specific force, low-pass filtered and
    decimated from the sensor's rate, valid at ``t_fw_us``, in the sensor's own axes (frame b)."""

    t_fw_us: int  # time of validity, firmware clock, microseconds since boot
    omega_ib_b: tuple[float, float, float]  # rad/s
    f_ib_b: tuple[float, float, float]  # m/s^2
    temp_c: float = field(default_factory=_nan)  # degC, nan when not available
    status: ImuStatus = ImuStatus(0)
    seq: int = 0


@dataclass(frozen=True)
class PpsSync:
    """A PPS edge from the GNSS receiver, latched by a hardware timer capture in the firmware
    clock. The edge marks the start of a GPS second; which second it is comes from the receiver's
    own messages (NAV-PVT / TIM-TP), not from this link."""

    t_pps_us: int  # firmware clock at the edge, microseconds since boot
    pps_count: int  # edges seen since boot (the first edge is 1)
    status: PpsStatus = PpsStatus(0)
    seq: int = 0


@dataclass(frozen=True)
class DeviceInfo:
    """Sent as the first frame after boot (seq 0) and then once per second."""

    boot_id: int  # differs between boots (a boot counter or a random number)
    sensor_model: str  # ASCII, at most 16 characters, e.g. "ICM-42688-P"
    serial_number: str  # ASCII, at most 16 characters
    fw_version: tuple[int, int, int]  # major, minor, patch
    output_rate_hz: float  # IMU_SAMPLE rate, 0.01 Hz resolution (50.0)
    sensor_odr_hz: int  # the sensor's own output data rate before decimation
    gyro_range_rad_s: float  # configured full-scale range, +-
    accel_range_mps2: float  # configured full-scale range, +-
    filter_delay_us: int  # decimation filter group delay, already removed from t_fw_us
    seq: int = 0


Message = Union[ImuSample, PpsSync, DeviceInfo]


@dataclass(frozen=True)
class WireField:
    """One field of a layout: how a dataclass attribute (or one element of it) is carried."""

    name: str  # wire name (the C struct member)
    code: str  # struct format code, little-endian ('B','H','I','Q','h','i','16s')
    attr: str  # dataclass attribute it carries
    index: int | None = None  # element of a tuple attribute, or None
    per_unit: int | None = None  # raw counts per physical unit; None: carried unscaled
    unit: str = ""
    doc: str = ""
    na: int | None = None  # raw value reserved for "not available" (decodes to nan)
    flags: type | None = None  # IntFlag class of a bit-field

    @property
    def size(self) -> int:
        return struct.calcsize("<" + self.code)

    @property
    def is_text(self) -> bool:
        return self.code.endswith("s")

    @property
    def raw_range(self) -> tuple[int, int]:
        """Closed range of raw values that carry a value (the ``na`` raw value excluded)."""
        bits = 8 * self.size
        if self.code.islower():
            lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        else:
            lo, hi = 0, (1 << bits) - 1
        if self.na == lo:
            lo += 1
        elif self.na == hi:
            hi -= 1
        return lo, hi


@dataclass(frozen=True)
class Layout:
    msg_type: MsgType
    cls: type
    fields: tuple[WireField, ...]

    @property
    def payload_len(self) -> int:
        return struct.calcsize(self.fmt)

    @property
    def fmt(self) -> str:
        return "<" + "".join(f.code for f in self.fields)

    def offsets(self) -> list[int]:
        """Offset of each field within the payload."""
        out, off = [], 0
        for f in self.fields:
            out.append(off)
            off += f.size
        return out


# The frame header: every version of the protocol keeps these 10 bytes and the trailing CRC-32.
HEADER_FIELDS: tuple[WireField, ...] = (
    WireField("sync0", "B", "", doc="0xA5"),
    WireField("sync1", "B", "", doc="0x4F"),
    WireField("version", "B", "", doc="protocol version, 1"),
    WireField("msg_type", "B", "", doc="MsgType"),
    WireField("payload_len", "H", "", unit="bytes", doc=f"payload bytes that follow the header (<= {MAX_PAYLOAD})"),
    WireField("seq", "I", "", doc="frame counter of this boot: 0 at boot, +1 per frame, wraps 2^32-1 -> 0"),
)

_G = 1_000_000  # gyro counts per rad/s (LSB 1e-6 rad/s)
_A = 100_000  # accel counts per m/s^2 (LSB 1e-5 m/s^2)

LAYOUTS: dict[MsgType, Layout] = {
    MsgType.IMU_SAMPLE: Layout(
        MsgType.IMU_SAMPLE,
        ImuSample,
        (
            WireField("t_fw_us", "Q", "t_fw_us", unit="us", doc="time of validity, firmware clock since boot"),
            WireField("gyro_x", "i", "omega_ib_b", 0, _G, "rad/s", "angular rate, sensor x (LSB 1e-6 rad/s)"),
            WireField("gyro_y", "i", "omega_ib_b", 1, _G, "rad/s", "angular rate, sensor y"),
            WireField("gyro_z", "i", "omega_ib_b", 2, _G, "rad/s", "angular rate, sensor z"),
            WireField("accel_x", "i", "f_ib_b", 0, _A, "m/s^2", "specific force, sensor x (LSB 1e-5 m/s^2)"),
            WireField("accel_y", "i", "f_ib_b", 1, _A, "m/s^2", "specific force, sensor y"),
            WireField("accel_z", "i", "f_ib_b", 2, _A, "m/s^2", "specific force, sensor z"),
            WireField("temp", "h", "temp_c", None, 100, "degC", "sensor temperature (LSB 0.01 degC); -32768 = n/a", na=-32768),
            WireField("status", "H", "status", doc="ImuStatus bits", flags=ImuStatus),
        ),
    ),
    MsgType.PPS_SYNC: Layout(
        MsgType.PPS_SYNC,
        PpsSync,
        (
            WireField("t_pps_us", "Q", "t_pps_us", unit="us", doc="firmware clock at the PPS edge (timer capture)"),
            WireField("pps_count", "I", "pps_count", doc="PPS edges since boot, first edge = 1"),
            WireField("status", "H", "status", doc="PpsStatus bits", flags=PpsStatus),
        ),
    ),
    MsgType.DEVICE_INFO: Layout(
        MsgType.DEVICE_INFO,
        DeviceInfo,
        (
            WireField("boot_id", "I", "boot_id", doc="changes at every boot"),
            WireField("sensor_model", "16s", "sensor_model", doc="ASCII, NUL-padded"),
            WireField("serial_number", "16s", "serial_number", doc="ASCII, NUL-padded"),
            WireField("fw_major", "B", "fw_version", 0, doc="firmware version major"),
            WireField("fw_minor", "B", "fw_version", 1, doc="firmware version minor"),
            WireField("fw_patch", "H", "fw_version", 2, doc="firmware version patch"),
            WireField("output_rate", "H", "output_rate_hz", None, 100, "Hz", "IMU_SAMPLE rate (LSB 0.01 Hz)"),
            WireField("sensor_odr", "H", "sensor_odr_hz", unit="Hz", doc="sensor output data rate before decimation"),
            WireField("gyro_range", "I", "gyro_range_rad_s", None, _G, "rad/s", "gyro full scale, +- (LSB 1e-6 rad/s)"),
            WireField("accel_range", "I", "accel_range_mps2", None, _A, "m/s^2", "accel full scale, +- (LSB 1e-5 m/s^2)"),
            WireField("filter_delay_us", "I", "filter_delay_us", unit="us", doc="decimation group delay, already removed from t_fw_us"),
        ),
    ),
}

_BY_CLASS: dict[type, Layout] = {lay.cls: lay for lay in LAYOUTS.values()}
_HEADER = struct.Struct("<" + "".join(f.code for f in HEADER_FIELDS))
_CRC = struct.Struct("<I")
assert _HEADER.size == HEADER_LEN


# --------------------------------------------------------------------------------------------
# Encoding


def _raw_value(layout: Layout, f: WireField, msg: Any) -> Any:
    value = getattr(msg, f.attr)
    if f.index is not None:
        value = value[f.index]
    where = f"{layout.msg_type.name}.{f.attr}" + (f"[{f.index}]" if f.index is not None else "")
    if f.is_text:
        if not isinstance(value, str):
            raise ValueError(f"{where}: {value!r} is not a string")
        try:
            b = value.encode("ascii")
        except UnicodeEncodeError:
            raise ValueError(f"{where}: {value!r} is not ASCII") from None
        if len(b) > f.size or b"\0" in b:
            raise ValueError(f"{where}: {value!r} is longer than {f.size} characters or holds NUL")
        return b
    if f.per_unit is not None:
        if isinstance(value, float) and math.isnan(value):
            if f.na is None:
                raise ValueError(f"{where}: nan is not allowed")
            return f.na
        if not math.isfinite(value):
            raise ValueError(f"{where}: {value!r} is not finite")
        raw = round(value * f.per_unit)
    else:
        try:
            raw = operator.index(value)
        except TypeError:
            raise ValueError(f"{where}: {value!r} is not an integer") from None
    lo, hi = f.raw_range
    if not lo <= raw <= hi:
        scale = f.per_unit or 1
        raise ValueError(f"{where}: {value!r} is outside [{lo / scale}, {hi / scale}] {f.unit}".rstrip())
    return raw


def to_raw(msg: Message) -> dict[str, Any]:
    """The raw wire values of ``msg`` by wire field name (as the C structs hold them)."""
    layout = _layout_of(msg)
    return {f.name: _raw_value(layout, f, msg) for f in layout.fields}


def _layout_of(msg: Any) -> Layout:
    try:
        return _BY_CLASS[type(msg)]
    except KeyError:
        raise TypeError(f"not an IMU link message: {type(msg).__name__}") from None


_STRUCTS: dict[MsgType, struct.Struct] = {t: struct.Struct(lay.fmt) for t, lay in LAYOUTS.items()}


def encode(msg: Message) -> bytes:
    """One complete frame (header, payload, CRC-32) for ``msg``. Raises ValueError naming the
    field when a value is not representable (out of range, nan, non-ASCII text...)."""
    layout = _layout_of(msg)
    try:
        seq = operator.index(msg.seq)
    except TypeError:
        seq = -1
    if not 0 <= seq <= 0xFFFFFFFF:
        raise ValueError(f"{layout.msg_type.name}.seq: {msg.seq!r} is not in 0..2^32-1")
    payload = _STRUCTS[layout.msg_type].pack(*(_raw_value(layout, f, msg) for f in layout.fields))
    head = _HEADER.pack(SYNC[0], SYNC[1], PROTOCOL_VERSION, int(layout.msg_type), len(payload), seq)
    body = head + payload
    return body + _CRC.pack(zlib.crc32(body))


# --------------------------------------------------------------------------------------------
# Decoding


def _converter(f: WireField):
    """raw -> value for one field, or None where the raw value is the value."""
    if f.is_text:
        return lambda raw: raw.rstrip(b"\0").decode("ascii", errors="replace")
    if f.per_unit is not None:
        per_unit, na = f.per_unit, f.na
        if na is None:
            return lambda raw: raw / per_unit
        return lambda raw: float("nan") if raw == na else raw / per_unit
    return f.flags  # an IntFlag class, or None


def _make_decoder(layout: Layout):
    """A function (raw values tuple, seq) -> message, planned once from the layout."""
    groups: list[tuple[str, bool, list[tuple[int, Any]]]] = []
    for i, f in enumerate(layout.fields):
        if groups and groups[-1][0] == f.attr:
            groups[-1][2].append((i, _converter(f)))
        else:
            groups.append((f.attr, f.index is None, [(i, _converter(f))]))
    plan = [(attr, single, items[0] if single else None, items) for attr, single, items in groups]
    cls = layout.cls

    def decode(raw: tuple, seq: int) -> Any:
        kwargs = {}
        for attr, single, first, items in plan:
            if single:
                i, fn = first
                kwargs[attr] = raw[i] if fn is None else fn(raw[i])
            else:
                kwargs[attr] = tuple([raw[i] if fn is None else fn(raw[i]) for i, fn in items])
        return cls(seq=seq, **kwargs)

    return decode


_DECODERS = {t: _make_decoder(lay) for t, lay in LAYOUTS.items()}
_PAYLOAD_LEN = {int(t): lay.payload_len for t, lay in LAYOUTS.items()}
_UNPACK = {int(t): s.unpack_from for t, s in _STRUCTS.items()}
_DECODE = {int(t): d for t, d in _DECODERS.items()}
_TIME_INDEX = {int(MsgType.IMU_SAMPLE): 0, int(MsgType.PPS_SYNC): 0}  # raw tuple index of the timestamp


def decode_frame(frame: bytes) -> Message:
    """Decode one complete frame (no sequence/time checks). Raises ValueError if it is not a
    valid version-1 frame of a known type."""
    if len(frame) < HEADER_LEN + CRC_LEN or frame[:2] != SYNC:
        raise ValueError("not a frame: too short or no sync word")
    _, _, version, mtype, length, seq = _HEADER.unpack_from(frame)
    if len(frame) != HEADER_LEN + length + CRC_LEN:
        raise ValueError(f"frame length {len(frame)} does not match its header ({length}-byte payload)")
    if zlib.crc32(frame[: HEADER_LEN + length]) != _CRC.unpack_from(frame, HEADER_LEN + length)[0]:
        raise ValueError("bad CRC-32")
    if version != PROTOCOL_VERSION:
        raise ValueError(f"protocol version {version} is not {PROTOCOL_VERSION}")
    if mtype not in _PAYLOAD_LEN:
        raise ValueError(f"unknown message type 0x{mtype:02x}")
    if length != _PAYLOAD_LEN[mtype]:
        raise ValueError(f"{MsgType(mtype).name}: payload length {length} is not {_PAYLOAD_LEN[mtype]}")
    return _DECODE[mtype](_UNPACK[mtype](frame, HEADER_LEN), seq)


@dataclass
class LinkCounters:
    """Counts of the decoder: accepted frames and what it dropped, by reason (see module doc)."""

    frames_ok: int = 0
    bad_checksum: int = 0
    bad_length: int = 0
    unknown_type: int = 0
    bad_version: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    time_backwards: int = 0
    sequence_gap: int = 0
    restarts: int = 0
    timeline_adopted: int = 0  # a run of TIMELINE_CONFIRM frames behind the reference became it
    truncated: int = 0  # a frame still incomplete at close()
    garbage_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_DI = int(MsgType.DEVICE_INFO)
_BOOT_ID_INDEX = 0  # raw tuple index of DEVICE_INFO.boot_id
# Frames of one type in a row behind the reference time, increasing among themselves, whose last
# is accepted as a new timeline (module docstring, ``time_backwards``).
TIMELINE_CONFIRM = 3


class FrameDecoder:
    """Incremental decoder of the IMU link: ``feed(chunk) -> list[message]``.

    Fed arbitrary chunks of the byte stream, it returns every intact, in-order frame as a
    message dataclass and counts the rest (``counters``). After a bad frame it searches for the
    next sync word from the byte after that frame's sync word (never skipping the claimed
    length of a frame whose CRC failed). After ``feed`` returns it holds fewer than
    ``MAX_FRAME_LEN`` bytes.
    """

    def __init__(self) -> None:
        self.counters = LinkCounters()
        self._buf = bytearray()
        self._last_seq: int | None = None
        self._last_t: dict[int, int] = {}
        self._behind: dict[int, tuple[int, int]] = {}  # per type: (timestamp, count) of the frames behind in a row
        self._boot_id: int | None = None

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Message]:
        buf = self._buf
        buf += chunk
        out: list[Message] = []
        c = self.counters
        n = len(buf)
        pos = 0
        find = buf.find
        header = _HEADER.unpack_from
        crc_at = _CRC.unpack_from
        while True:
            s = find(SYNC, pos)
            if s < 0:
                # keep a trailing first sync byte: the second may come in the next chunk
                keep = n - 1 if n > pos and buf[n - 1] == SYNC[0] else n
                c.garbage_bytes += keep - pos
                pos = keep
                break
            c.garbage_bytes += s - pos
            pos = s
            if n - pos < HEADER_LEN:
                break
            _, _, version, mtype, length, seq = header(buf, pos)
            expected = _PAYLOAD_LEN.get(mtype) if version == PROTOCOL_VERSION else None
            if length > MAX_PAYLOAD or (expected is not None and length != expected):
                c.bad_length += 1
                c.garbage_bytes += 1
                pos += 1
                continue
            end = pos + HEADER_LEN + length
            if end + CRC_LEN > n:
                break
            if zlib.crc32(buf[pos:end]) != crc_at(buf, end)[0]:
                c.bad_checksum += 1
                c.garbage_bytes += 1
                pos += 1
                continue
            frame_start, pos = pos, end + CRC_LEN
            if version != PROTOCOL_VERSION:
                c.bad_version += 1
                continue
            if expected is None:
                c.unknown_type += 1
                continue
            raw = _UNPACK[mtype](buf, frame_start + HEADER_LEN)
            if self._accept(mtype, seq, raw):
                out.append(_DECODE[mtype](raw, seq))
        if pos:
            del buf[:pos]
        return out

    def close(self) -> list[Message]:
        """End of stream (a replayed file): no more bytes will come. A frame still incomplete
        is counted as ``truncated`` and the bytes after its sync word are searched again;
        returns the frames found there (a garbage header can hide frames until now)."""
        out: list[Message] = []
        buf = self._buf
        while buf:
            out += self.feed(b"")
            if buf:
                if buf[:2] == SYNC:
                    self.counters.truncated += 1
                self.counters.garbage_bytes += 1
                del buf[:1]
        return out

    def _accept(self, mtype: int, seq: int, raw: tuple) -> bool:
        """Sequence and time checks of a CRC-valid frame; True when it is to be returned."""
        c = self.counters
        if mtype == _DI and raw[_BOOT_ID_INDEX] != self._boot_id:
            if self._boot_id is not None:
                c.restarts += 1
            self._boot_id = raw[_BOOT_ID_INDEX]
            self._last_seq = None
            self._last_t.clear()
            self._behind.clear()
        last = self._last_seq
        if last is not None:
            d = (seq - last) & 0xFFFFFFFF
            if d == 0:
                c.duplicate += 1
                return False
            if d >= 0x80000000:
                c.out_of_order += 1
                return False
            c.sequence_gap += d - 1
        self._last_seq = seq
        ti = _TIME_INDEX.get(mtype)
        if ti is not None:
            t = raw[ti]
            last_t = self._last_t.get(mtype)
            if last_t is not None and t <= last_t:
                prev = self._behind.get(mtype)
                n = prev[1] + 1 if prev is not None and t > prev[0] else 1
                if n < TIMELINE_CONFIRM:
                    self._behind[mtype] = (t, n)
                    c.time_backwards += 1
                    return False
                c.timeline_adopted += 1
            self._behind.pop(mtype, None)
            self._last_t[mtype] = t
        c.frames_ok += 1
        return True


# --------------------------------------------------------------------------------------------
# Documentation


def layout_table_markdown(msg_type: MsgType | None) -> str:
    """The SPEC.md table of a payload layout (``None``: the frame header)."""
    flds = HEADER_FIELDS if msg_type is None else LAYOUTS[msg_type].fields
    rows = ["| offset | size | type | field | scale, unit | meaning |", "| ---: | ---: | --- | --- | --- | --- |"]
    ctype = {"B": "u8", "H": "u16", "I": "u32", "Q": "u64", "h": "i16", "i": "i32"}
    off = 0
    for f in flds:
        t = f"char[{f.size}]" if f.is_text else ctype[f.code]
        if f.per_unit is not None:
            scale = f"1/{f.per_unit} {f.unit}"
        else:
            scale = f.unit or "-"
        rows.append(f"| {off} | {f.size} | {t} | `{f.name}` | {scale} | {f.doc} |")
        off += f.size
    return "\n".join(rows)


# The worked examples of SPEC.md (the tests check SPEC.md's bytes against encode() of these).
SPEC_EXAMPLES: dict[str, Message] = {
    "IMU_SAMPLE": ImuSample(
        t_fw_us=123_456_789,
        omega_ib_b=(0.01, -0.02, 1.5),
        f_ib_b=(0.1, -0.2, 9.80665),
        temp_c=31.25,
        status=ImuStatus.CLOCK_NOT_SYNCED,
        seq=7,
    ),
    "PPS_SYNC": PpsSync(t_pps_us=1_000_123, pps_count=1, status=PpsStatus(0), seq=8),
    "DEVICE_INFO": DeviceInfo(
        boot_id=0x12345678,
        sensor_model="ICM-42688-P",
        serial_number="OD-000123",
        fw_version=(1, 2, 3),
        output_rate_hz=50.0,
        sensor_odr_hz=1000,
        gyro_range_rad_s=34.906585,  # 2000 deg/s
        accel_range_mps2=156.9064,  # 16 g
        filter_delay_us=1500,
        seq=0,
    ),
}
