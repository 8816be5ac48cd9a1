"""Reading UBX from a u-blox receiver's byte stream: an incremental framer, then pyubx2's parser
(its tables compiled into one struct call for the messages of every epoch, :mod:`odonetd.gnss.ubx_decode`).

The receiver's port carries UBX mixed with NMEA and RTCM3, log files start with ``#`` comment
lines, and a serial link adds garbage and truncation. :class:`UbxFramer` cuts complete,
checksum-valid UBX frames out of arbitrary byte chunks and counts everything else by reason;
each frame is then parsed by ``pyubx2.UBXReader.parse(raw)`` (never by giving ``UBXReader`` a
stream: it misreads streams whose ``read(n)`` returns fewer than n bytes, as a serial port does).

    framer = UbxFramer()
    for raw in framer.feed(chunk):          # bytes of one UBX frame, checksum already checked
        msg = parse_frame(raw)              # pyubx2.UBXMessage, or raises UbxParseError

or, both steps with the parse failures counted too::

    stream = UbxStream()
    for msg in stream.feed(chunk): ...      # pyubx2.UBXMessage objects
    stream.close()                           # at the end of a file: the last messages, if any
    stream.counters                          # UbxCounters

Resynchronisation: after a frame with a bad checksum the framer searches for the next sync word
from the byte after the bad frame's first sync byte (not after its claimed length), so a truncated
frame does not swallow the good frames that follow it. The internal buffer never holds more than
one maximum-size frame (``max_payload`` + 8 bytes) after :meth:`UbxFramer.feed` returns.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields

from pyubx2 import UBXReader

from firmware_protocol.crc import fletcher8
from odonetd.gnss.ubx_decode import LAYOUTS, decode

__all__ = [
    "UBX_SYNC",
    "UbxCounters",
    "UbxFramer",
    "UbxParseError",
    "UbxStream",
    "fletcher8",
    "parse_frame",
    "ubx_frame",
]

UBX_SYNC = b"\xb5\x62"
_HDR_LEN = 6  # sync(2) class(1) id(1) length(2)
# Largest payload accepted. The biggest u-blox outputs (RXM-RAWX with ~60 signals, NAV-SIG with
# ~120) stay under 2.5 kB; a garbage header claiming more is refused at once instead of stalling
# the stream while the framer waits for bytes that will never form a frame.
DEFAULT_MAX_PAYLOAD = 8192
_NMEA_MAX = 120  # NMEA 0183 says 82 characters; proprietary ($P...) sentences run longer
_COMMENT_MAX = 1024
_INTERESTING = re.compile(rb"[\xb5$\xd3#]")
_PRINTABLE = re.compile(rb"[^\x20-\x7e\t]")  # the first byte that is not printable text


def ubx_frame(msg_class: int, msg_id: int, payload: bytes) -> bytes:
    """A complete UBX frame: sync, class, id, little-endian length, payload, checksum."""
    body = bytes((msg_class, msg_id)) + len(payload).to_bytes(2, "little") + payload
    return UBX_SYNC + body + fletcher8(body)


def _crc24q(data: bytes | bytearray | memoryview) -> int:
    crc = 0
    for b in data:
        crc = ((crc << 8) & 0xFFFFFF) ^ _CRC24Q_TABLE[(crc >> 16) ^ b]
    return crc


def _crc24q_table() -> list[int]:
    table = []
    for i in range(256):
        c = i << 16
        for _ in range(8):
            c <<= 1
            if c & 0x1000000:
                c ^= 0x1864CFB
        table.append(c & 0xFFFFFF)
    return table


_CRC24Q_TABLE = _crc24q_table()


@dataclass
class UbxCounters:
    """What the framer saw, by kind. Everything except ``frames_ok`` was dropped."""

    frames_ok: int = 0  # checksum-valid UBX frames returned
    bad_checksum: int = 0  # UBX header found, checksum wrong (includes frames cut short mid-stream)
    bad_length: int = 0  # UBX header claiming a payload longer than max_payload
    truncated: int = 0  # a UBX frame still incomplete when the stream was closed
    nmea: int = 0  # NMEA sentences skipped
    rtcm3: int = 0  # CRC-valid RTCM3 messages skipped
    comment_lines: int = 0  # '#' lines (log-file headers) skipped
    garbage_bytes: int = 0  # bytes belonging to nothing above
    parse_errors: int = 0  # checksum-valid frames that pyubx2 could not parse (UbxStream only)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class UbxFramer:
    """Cut UBX frames out of a byte stream fed in arbitrary chunks.

    ``feed(chunk)`` returns the complete frames (``bytes``, sync to checksum) found so far;
    the checksum is verified. NMEA sentences, RTCM3 messages and ``#`` comment lines are
    recognised and skipped (counted separately from garbage).
    """

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        if not 0 < max_payload <= 0xFFFF:
            raise ValueError(f"max_payload {max_payload} must be in 1..65535")
        self.max_payload = max_payload
        self.counters = UbxCounters()
        self._buf = bytearray()
        self._line_start = True  # the byte before _buf[0] was a newline (or the stream start)

    @property
    def buffered(self) -> int:
        """Bytes held, waiting for the rest of a frame (never more than max_payload + 8)."""
        return len(self._buf)

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[bytes]:
        self._buf += chunk
        out: list[bytes] = []
        pos = self._scan(out)
        if pos:
            self._line_start = self._buf[pos - 1] == 0x0A
            del self._buf[:pos]
        return out

    def close(self) -> list[bytes]:
        """End of stream: no more bytes will come. A frame still incomplete is counted as
        ``truncated`` and the bytes after its first one are searched again; returns the frames
        found there (a garbage header claiming a long payload can hide frames until now)."""
        out: list[bytes] = []
        buf = self._buf
        while buf:
            pos = self._scan(out)
            if pos:
                del buf[:pos]
            if buf:
                if buf[:2] == UBX_SYNC:
                    self.counters.truncated += 1
                self.counters.garbage_bytes += 1
                del buf[:1]
        self._line_start = True
        return out

    def _scan(self, out: list[bytes]) -> int:
        """Consume as much of the buffer as possible; return the index of the first kept byte."""
        buf = self._buf
        n = len(buf)
        c = self.counters
        pos = 0
        while pos < n:
            m = _INTERESTING.search(buf, pos)
            if m is None:
                c.garbage_bytes += n - pos
                return n
            start = m.start()
            c.garbage_bytes += start - pos
            pos = start
            lead = buf[pos]
            if lead == 0xB5:
                step = self._try_ubx(buf, pos, n, out)
            elif lead == 0x24:  # '$'
                step = self._try_nmea(buf, pos, n)
            elif lead == 0xD3:
                step = self._try_rtcm3(buf, pos, n)
            else:  # '#'
                step = self._try_comment(buf, pos, n)
            if step == 0:  # need more bytes
                return pos
            if step < 0:  # not a message: one byte of garbage, resynchronise from the next byte
                c.garbage_bytes += 1
                pos += 1
            else:
                pos += step
        return pos

    def _try_ubx(self, buf: bytearray, pos: int, n: int, out: list[bytes]) -> int:
        if n - pos < 2:
            return 0
        if buf[pos + 1] != 0x62:
            return -1
        if n - pos < _HDR_LEN:
            return 0
        length = buf[pos + 4] | (buf[pos + 5] << 8)
        if length > self.max_payload:
            self.counters.bad_length += 1
            return -1
        end = pos + _HDR_LEN + length + 2
        if end > n:
            return 0
        mv = memoryview(buf)
        try:
            if fletcher8(mv[pos + 2 : end - 2]) != mv[end - 2 : end]:
                self.counters.bad_checksum += 1
                return -1
            out.append(bytes(mv[pos:end]))
        finally:
            mv.release()
        self.counters.frames_ok += 1
        return end - pos

    def _try_nmea(self, buf: bytearray, pos: int, n: int) -> int:
        limit = min(n, pos + _NMEA_MAX)
        nl = buf.find(b"\n", pos, limit)
        if _first_non_text(buf, pos, nl if nl >= 0 else limit) >= 0:
            return -1  # a non-text byte before the line end: not NMEA
        if nl < 0:
            return 0 if limit == n and n - pos < _NMEA_MAX else -1
        line = bytes(buf[pos:nl]).rstrip(b"\r")
        if not _nmea_checksum_ok(line):
            return -1
        self.counters.nmea += 1
        return nl + 1 - pos

    def _try_rtcm3(self, buf: bytearray, pos: int, n: int) -> int:
        if n - pos < 3:
            return 0
        if buf[pos + 1] & 0xFC:
            return -1
        length = ((buf[pos + 1] & 0x03) << 8) | buf[pos + 2]
        end = pos + 3 + length + 3
        if end > n:
            return 0
        mv = memoryview(buf)
        try:
            ok = _crc24q(mv[pos : end - 3]) == int.from_bytes(mv[end - 3 : end], "big")
        finally:
            mv.release()
        if not ok:
            return -1
        self.counters.rtcm3 += 1
        return end - pos

    def _try_comment(self, buf: bytearray, pos: int, n: int) -> int:
        at_line_start = pos == 0 and self._line_start or pos > 0 and buf[pos - 1] == 0x0A
        if not at_line_start:
            return -1
        limit = min(n, pos + _COMMENT_MAX)
        nl = buf.find(b"\n", pos, limit)
        bad = _first_non_text(buf, pos, nl if nl >= 0 else limit)
        if bad >= 0:  # binary data before the end of the line: the comment ends there
            self.counters.comment_lines += 1
            return bad - pos
        if nl < 0:
            if limit == n and n - pos < _COMMENT_MAX:
                return 0
            self.counters.comment_lines += 1
            return limit - pos
        self.counters.comment_lines += 1
        return nl + 1 - pos


def _first_non_text(buf: bytearray, start: int, end: int) -> int:
    """Index of the first byte in buf[start:end] that is not printable text, or -1. A CR is
    text only as the last byte (before the LF, or at the end of what has arrived so far)."""
    check_end = end - 1 if end > start and buf[end - 1] == 0x0D else end
    m = _PRINTABLE.search(buf, start, check_end)
    return m.start() if m is not None else -1


def _nmea_checksum_ok(line: bytes) -> bool:
    """``$...*hh``: XOR of the bytes between '$' and '*'. A sentence without '*hh' is refused."""
    star = line.rfind(b"*")
    if star < 1 or len(line) - star != 3:
        return False
    try:
        want = int(line[star + 1 :], 16)
    except ValueError:
        return False
    x = 0
    for b in line[1:star]:
        x ^= b
    return x == want


class UbxParseError(ValueError):
    """A checksum-valid UBX frame that pyubx2 cannot parse (unknown message, wrong length...)."""


def parse_frame(raw: bytes):
    """Parse one UBX frame (as returned by :class:`UbxFramer`) into a ``pyubx2.UBXMessage``, or,
    for the fixed-layout messages of :mod:`odonetd.gnss.ubx_decode`, into the same attributes
    decoded with one struct call."""
    layout = LAYOUTS.get(bytes(raw[2:4]))
    size = len(raw) - 8
    if layout is not None and size == layout.struct.size and raw[4] | (raw[5] << 8) == size:
        return decode(layout, bytes(raw))  # the framer has checked the checksum
    try:
        return UBXReader.parse(raw)
    except Exception as err:  # pyubx2 raises several unrelated types for bad payloads
        raise UbxParseError(f"UBX frame {raw[2:4].hex()} ({len(raw)} bytes): {err}") from err


class UbxStream:
    """Framer + parser: ``feed(chunk) -> list[pyubx2.UBXMessage]``; failures counted, never raised."""

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        self.framer = UbxFramer(max_payload)

    @property
    def counters(self) -> UbxCounters:
        return self.framer.counters

    def feed(self, chunk: bytes | bytearray | memoryview) -> list:
        out = []
        for raw in self.framer.feed(chunk):
            try:
                out.append(parse_frame(raw))
            except UbxParseError:
                self.framer.counters.parse_errors += 1
        return out

    def close(self) -> list:
        """End of stream (see :meth:`UbxFramer.close`): the messages found in what was left."""
        out = []
        for raw in self.framer.close():
            try:
                out.append(parse_frame(raw))
            except UbxParseError:
                self.framer.counters.parse_errors += 1
        return out
