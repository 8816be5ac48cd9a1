"""The two checksums of odonetd's wire formats, with their catalogue parameters and check values.

- :func:`crc32`: CRC-32/ISO-HDLC (the zlib / Ethernet CRC): poly 0x04C11DB7 reflected, init and
  xorout 0xFFFFFFFF; ``crc32(b"123456789") == 0xCBF43926``. Protects the IMU serial frames
  (see SPEC.md for why CRC-32 rather than CRC-16).
- :func:`crc8_sae_j1850`: CRC-8/SAE-J1850, the AUTOSAR ``Crc_CalculateCRC8``: poly 0x1D,
  init 0xFF, not reflected, xorout 0xFF; ``crc8_sae_j1850(b"123456789") == 0x4B``. Protects the
  CAN output frames together with a data ID (E2E style, see can_frames.py).
- :func:`fletcher8`: the UBX checksum (8-bit Fletcher, RFC 1146) of u-blox frames.

Parameter names follow Greg Cook's CRC catalogue ("reveng").
"""

from __future__ import annotations

import itertools
import zlib

__all__ = ["crc32", "crc8_sae_j1850", "fletcher8", "CRC32_CHECK", "CRC8_SAE_J1850_CHECK"]

CRC32_CHECK = 0xCBF43926
CRC8_SAE_J1850_CHECK = 0x4B


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC of ``data`` (zlib's C implementation)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_CRC8_1D = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes | bytearray | memoryview, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data`` (init 0xFF and final xor 0xFF, as AUTOSAR specifies)."""
    c = init
    for b in data:
        c = _CRC8_1D[c ^ b]
    return c ^ 0xFF


def fletcher8(data: bytes | bytearray | memoryview) -> bytes:
    """UBX checksum ``CK_A, CK_B`` of class + id + length + payload (u-blox interface manual)."""
    prefix = list(itertools.accumulate(data))  # CK_A after each byte, before the mod 256
    return bytes(((prefix[-1] if prefix else 0) & 0xFF, sum(prefix) & 0xFF))
