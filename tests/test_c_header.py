"""The C header for the firmware: generated from the Python layout table and up to date, and a
program compiled with the machine's gcc encodes the same bytes as the Python encoder (and
decodes the Python encoder's frames to the same raw values)."""

from __future__ import annotations

import dataclasses
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_protocol import imu_link as L
from firmware_protocol.imu_link import DeviceInfo, ImuSample, ImuStatus, MsgType, PpsStatus, PpsSync, encode, to_raw

REPO = Path(__file__).resolve().parents[1]
HEADER = REPO / "firmware_protocol" / "odonetd_imu.h"
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc not found on PATH: cannot compile the C header")


def test_committed_header_is_generated_from_the_layout_table():
    r = subprocess.run([sys.executable, str(REPO / "tools" / "gen_c_header.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout


def _random_messages(rng: random.Random, n: int) -> list:
    def g(lo, hi):
        return rng.choice([lo, hi, 0, rng.randint(lo, hi)]) if lo <= 0 <= hi else rng.randint(lo, hi)

    def text():
        return "".join(chr(rng.randint(0x20, 0x7E)) for _ in range(rng.randint(0, 16)))

    out = []
    for i in range(n):
        out.append(ImuSample(
            t_fw_us=rng.choice([0, 2**64 - 1, rng.getrandbits(64)]),
            omega_ib_b=tuple(g(-2**31, 2**31 - 1) / 1e6 for _ in range(3)),
            f_ib_b=tuple(g(-2**31, 2**31 - 1) / 1e5 for _ in range(3)),
            temp_c=rng.choice([float("nan"), g(-32767, 32767) / 100]),
            status=ImuStatus(rng.getrandbits(16)),
            seq=rng.getrandbits(32),
        ))
        out.append(PpsSync(t_pps_us=rng.getrandbits(64), pps_count=rng.getrandbits(32),
                           status=PpsStatus(rng.getrandbits(16)), seq=rng.getrandbits(32)))
        out.append(DeviceInfo(
            boot_id=rng.getrandbits(32), sensor_model=text(), serial_number=text(),
            fw_version=(rng.getrandbits(8), rng.getrandbits(8), rng.getrandbits(16)),
            output_rate_hz=rng.getrandbits(16) / 100, sensor_odr_hz=rng.getrandbits(16),
            gyro_range_rad_s=rng.getrandbits(32) / 1e6, accel_range_mps2=rng.getrandbits(32) / 1e5,
            filter_delay_us=rng.getrandbits(32), seq=rng.getrandbits(32),
        ))
    return out


def _c_literal(field: L.WireField, raw) -> str:
    if field.is_text:
        return '"' + "".join(f"\\x{b:02x}" for b in raw) + '"'  # hex escapes: no C escaping pitfalls
    if field.code == "Q":
        return f"UINT64_C({raw})"
    if field.code in ("i",) and raw == -(2**31):
        return "INT32_MIN"
    if field.code == "I":
        return f"UINT32_C({raw})"
    return str(raw)


def _program(msgs: list) -> str:
    lines = [
        "#include <stdio.h>",
        "#include <string.h>",
        "#include \"odonetd_imu.h\"",
        "static void hex(const uint8_t *p, size_t n) { size_t i; for (i = 0; i < n; i++) printf(\"%02x\", p[i]); printf(\"\\n\"); }",
        "int main(void) {",
        "    uint8_t buf[ODONETD_IMU_MAX_FRAME_LEN];",
        "    size_t n;",
        "    printf(\"%08lx\\n\", (unsigned long)odonetd_imu_crc32((const uint8_t *)\"123456789\", 9));",
    ]
    for t, lay in L.LAYOUTS.items():
        up = f"ODONETD_{t.name}"
        offs = " ".join(f"%u" for _ in lay.fields)
        args = ", ".join(f"(unsigned){up}_OFF_{f.name.upper()}" for f in lay.fields)
        lines.append(f"    printf(\"{t.name} %u %u {offs}\\n\", (unsigned){up}_PAYLOAD_LEN, (unsigned)ODONETD_MSG_{t.name}, {args});")
    for k, msg in enumerate(msgs):
        lay = L.LAYOUTS[MsgType(_type_of(msg))]
        low = lay.msg_type.name.lower()
        raw = to_raw(msg)
        inits = ", ".join(f".{f.name} = {_c_literal(f, raw[f.name])}" for f in lay.fields)
        frame = encode(msg)
        same = " || ".join(
            f"memcmp(m.{f.name}, back.{f.name}, {f.size}) != 0" if f.is_text else f"m.{f.name} != back.{f.name}"
            for f in lay.fields
        )
        lines += [
            "    {",
            f"        odonetd_{low}_t m = {{ {inits} }};",
            f"        odonetd_{low}_t back;",
            f"        static const uint8_t py[] = {{ {', '.join(str(b) for b in frame)} }};",
            f"        n = odonetd_encode_{low}(buf, sizeof buf, UINT32_C({msg.seq}), &m);",
            "        hex(buf, n);",
            "        if (odonetd_imu_check_frame(py, sizeof py) < 0) { printf(\"check failed\\n\"); return 1; }",
            f"        odonetd_decode_{low}(py, &back);",
            f"        if ({same}) {{ printf(\"decode mismatch %d\\n\", {k}); return 1; }}",
            f"        if (odonetd_encode_{low}(buf, n - 1, 0, &m) != 0) {{ printf(\"cap ignored\\n\"); return 1; }}",
            "    }",
        ]
    lines += ["    return 0;", "}"]
    return "\n".join(lines) + "\n"


def _type_of(msg) -> int:
    return {ImuSample: MsgType.IMU_SAMPLE, PpsSync: MsgType.PPS_SYNC, DeviceInfo: MsgType.DEVICE_INFO}[type(msg)]


def _examples() -> list:
    return list(L.SPEC_EXAMPLES.values())


@needs_gcc
def test_c_program_encodes_and_decodes_like_python(tmp_path):
    msgs = _examples() + _random_messages(random.Random(42), 100)
    src = tmp_path / "check.c"
    src.write_text(_program(msgs))
    exe = tmp_path / "check"
    cc = subprocess.run(
        [GCC, "-std=c99", "-O1", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Werror",
         f"-I{HEADER.parent}", str(src), "-o", str(exe)],
        capture_output=True, text=True,
    )
    assert cc.returncode == 0, cc.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout.splitlines()
    assert out[0] == "cbf43926"
    for line, (t, lay) in zip(out[1:4], L.LAYOUTS.items()):
        name, plen, code, *offs = line.split()
        assert name == t.name and int(plen) == lay.payload_len and int(code) == int(t)
        assert [int(o) for o in offs] == lay.offsets()
    frames = out[4:]
    assert len(frames) == len(msgs)
    for msg, hexline in zip(msgs, frames):
        assert hexline == encode(msg).hex(), f"C and Python differ for {msg}"


@needs_gcc
def test_header_compiles_as_cplusplus_too(tmp_path):
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ not found on PATH")
    src = tmp_path / "x.cpp"
    src.write_text('#include "odonetd_imu.h"\nint main() { odonetd_pps_sync_t m = {1, 2, 3};\n'
                   "uint8_t b[64]; return odonetd_encode_pps_sync(b, sizeof b, 0, &m) == 28 ? 0 : 1; }\n")
    r = subprocess.run([gxx, "-Wall", "-Wextra", "-Werror", f"-I{HEADER.parent}", str(src), "-o", str(tmp_path / "x")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert subprocess.run([str(tmp_path / "x")]).returncode == 0


def test_example_structs_are_complete():
    # every wire field has a raw value (guards _program against a layout change)
    for msg in _examples():
        lay = L.LAYOUTS[MsgType(_type_of(msg))]
        assert set(to_raw(msg)) == {f.name for f in lay.fields}
        assert dataclasses.is_dataclass(msg)
