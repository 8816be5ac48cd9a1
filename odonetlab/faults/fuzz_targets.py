"""Fuzz targets: the firmware frame decoder, the UBX path, the config loader.

Each target takes bytes (what a fuzzer or a corpus file gives) and raises AssertionError when an
invariant breaks; any other exception escaping it is a bug (the thing under test must count or
refuse bad input, never raise something else).

- :func:`imu_target`: :class:`firmware_protocol.imu_link.FrameDecoder` fed the bytes in chunks
  (the first byte picks the chunk size), then ``close()``: every message is a known type, the
  buffer stays under one frame, the counters account for the frames returned;
- :func:`ubx_target`: :class:`odonetd.gnss.ubx_stream.UbxStream` and
  :class:`odonetd.gnss.ubx_fix.UbxFixAssembler`, chunked likewise: every fix is finite and
  plausible (lat/lon in range, std > 0 or nan, time finite);
- :func:`config_target`: :func:`odonetd.config.load_config` on the bytes as a file: it returns a
  Config or raises ConfigError, nothing else.

``python -m odonetlab.faults.fuzz_targets imu|ubx|config [atheris args]`` runs a target under
atheris when it is installed (``pip install atheris``); the tests run them with hypothesis and
on the corpus in tests/reliability/corpus/.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path

from firmware_protocol.imu_link import MAX_FRAME_LEN, DeviceInfo, FrameDecoder, ImuSample, PpsSync
from odonetd.gnss.ubx_fix import UbxFixAssembler
from odonetd.gnss.ubx_stream import UbxStream, ubx_frame


def _chunks(data: bytes):
    if not data:
        return [b""]
    size = 1 + data[0] % 97
    body = data[1:]
    return [body[i : i + size] for i in range(0, len(body), size)] or [b""]


def imu_target(data: bytes) -> int:
    dec = FrameDecoder()
    out = []
    for c in _chunks(data):
        out += dec.feed(c)
        assert dec.buffered < MAX_FRAME_LEN, dec.buffered
    out += dec.close()
    assert dec.buffered == 0
    assert all(isinstance(m, (ImuSample, PpsSync, DeviceInfo)) for m in out)
    assert dec.counters.frames_ok == len(out), (dec.counters, len(out))
    for m in out:
        if isinstance(m, ImuSample):
            assert all(math.isfinite(v) for v in (*m.omega_ib_b, *m.f_ib_b))
    return len(out)


def check_fix(fix) -> None:
    assert math.isfinite(fix.t_s), fix
    assert -math.pi / 2 <= fix.lat_rad <= math.pi / 2 and -math.pi <= fix.lon_rad <= math.pi, fix
    assert math.isfinite(fix.h_m), fix
    for s in fix.sd_ned_m:
        assert math.isnan(s) or s > 0, fix


def ubx_target(data: bytes) -> int:
    stream = UbxStream()
    asm = UbxFixAssembler()
    fixes = []
    for c in _chunks(data):
        for msg in stream.feed(c):
            f = asm.push(msg)
            if f is not None:
                fixes.append(f)
    for msg in stream.close():
        f = asm.push(msg)
        if f is not None:
            fixes.append(f)
    f = asm.flush()
    if f is not None:
        fixes.append(f)
    for f in fixes:
        check_fix(f)
    return len(fixes)


# UBX messages worth building with a valid checksum around fuzzed payloads (class, id, length)
UBX_SHAPES = ((0x01, 0x07, 92), (0x01, 0x14, 36), (0x01, 0x20, 16), (0x01, 0x61, 4), (0x05, 0x01, 2), (0x01, 0x07, 84))


def ubx_framed(data: bytes) -> bytes:
    """Turn fuzz bytes into checksum-valid UBX frames of the message types the daemon reads, so
    that the parser and the fix assembler (not only the framer) see absurd values."""
    out = bytearray()
    pos = 0
    while pos < len(data):
        cls, mid, n = UBX_SHAPES[data[pos] % len(UBX_SHAPES)]
        payload = data[pos + 1 : pos + 1 + n].ljust(n, b"\0")
        out += ubx_frame(cls, mid, payload)
        pos += 1 + n
    return bytes(out)


def config_target(data: bytes, folder: str | Path | None = None) -> str:
    from odonetd.config import Config, load_config
    from odonetd.params import ConfigError

    folder = Path(folder or tempfile.gettempdir())
    path = folder / f"fuzz-{os.getpid()}.yaml"
    path.write_bytes(data)
    path.chmod(0o600)
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg, msg  # one line
        return "refused"
    assert isinstance(cfg, Config)
    return "ok"


def atheris_main(target: str, argv: list[str]) -> None:  # pragma: no cover - manual use
    import atheris

    fn = {"imu": imu_target, "ubx": lambda d: ubx_target(ubx_framed(d)), "ubx-raw": ubx_target,
          "config": config_target}[target]
    atheris.Setup(argv, fn)
    atheris.Fuzz()


if __name__ == "__main__":  # pragma: no cover
    atheris_main(sys.argv[1], [sys.argv[0], *sys.argv[2:]])

__all__ = ["UBX_SHAPES", "check_fix", "config_target", "imu_target", "ubx_framed", "ubx_target"]
