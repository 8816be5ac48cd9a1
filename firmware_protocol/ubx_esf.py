"""UBX-ESF-MEAS speed messages for a u-blox dead-reckoning receiver (ZED-F9R, NEO-M8L).

The receiver takes an external vehicle speed as UBX-ESF-MEAS (class 0x10, id 0x02) with data
type 11 ("speed": signed 24-bit, 1e-3 m/s, two's complement in bits 0-23 of the data word,
the type in bits 24-29). It wants the messages at a steady rate (10 Hz suggested, within 10 %)
and a known latency (configure ``CFG-SFODO-*``); the ZED-F9P does not take them.

    encode_esf_meas_speed(time_tag_ms, speed_mps, provider_id=0) -> bytes   # one UBX frame

``time_tag_ms`` is the sender's time tag of the measurement in ms; it wraps modulo 2^32 as the
receiver expects. The speed is rounded to the nearest 1 mm/s (not truncated).

Payload layout (little-endian), written once below as data:

| offset | type | field   | meaning |
| ---: | --- | --- | --- |
| 0 | U4 | timeTag | time tag of the measurement, ms |
| 4 | X2 | flags   | bits 0-1 timeMarkSent, 2 timeMarkEdge, 3 calibTtagValid, 11-15 numMeas |
| 6 | U2 | id      | identification of the data provider |
| 8 | X4 | data    | bits 0-23 value, bits 24-29 data type (repeated numMeas times) |
"""

from __future__ import annotations

import math
import struct

from firmware_protocol.crc import fletcher8

__all__ = ["ESF_CLASS", "ESF_MEAS_ID", "DATA_TYPE_SPEED", "encode_esf_meas_speed", "ESF_MEAS_HEADER"]

ESF_CLASS = 0x10
ESF_MEAS_ID = 0x02
DATA_TYPE_SPEED = 11
SPEED_PER_MPS = 1000  # counts per m/s (1e-3 m/s)
_NUM_MEAS_SHIFT = 11

# (field, struct code) of the fixed part of the payload; the data words follow.
ESF_MEAS_HEADER: tuple[tuple[str, str], ...] = (("timeTag", "I"), ("flags", "H"), ("id", "H"))
_HEAD = struct.Struct("<" + "".join(code for _, code in ESF_MEAS_HEADER))
_WORD = struct.Struct("<I")


def _frame(msg_class: int, msg_id: int, payload: bytes) -> bytes:
    body = bytes((msg_class, msg_id)) + len(payload).to_bytes(2, "little") + payload
    return b"\xb5\x62" + body + fletcher8(body)


def encode_esf_meas_speed(time_tag_ms: int, speed_mps: float, provider_id: int = 0) -> bytes:
    """One complete UBX-ESF-MEAS frame carrying one speed measurement (data type 11)."""
    if isinstance(time_tag_ms, bool) or not isinstance(time_tag_ms, int) or time_tag_ms < 0:
        raise ValueError(f"ESF-MEAS timeTag: {time_tag_ms!r} is not a non-negative integer (ms)")
    if not 0 <= provider_id <= 0xFFFF:
        raise ValueError(f"ESF-MEAS id: {provider_id!r} is not in 0..65535")
    if not math.isfinite(speed_mps):
        raise ValueError(f"ESF-MEAS speed: {speed_mps!r} is not finite")
    raw = round(speed_mps * SPEED_PER_MPS)
    if not -(1 << 23) <= raw < (1 << 23):
        raise ValueError(f"ESF-MEAS speed: {speed_mps!r} m/s is outside +-8388.607 m/s")
    flags = 1 << _NUM_MEAS_SHIFT  # numMeas = 1, no time mark, no calibrated time tag
    word = (DATA_TYPE_SPEED << 24) | (raw & 0xFFFFFF)  # 24-bit two's complement
    payload = _HEAD.pack(time_tag_ms & 0xFFFFFFFF, flags, provider_id) + _WORD.pack(word)
    return _frame(ESF_CLASS, ESF_MEAS_ID, payload)
