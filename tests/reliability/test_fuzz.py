"""Fuzzing: the firmware frame decoder, the UBX path and the config loader (hypothesis).

Targets and invariants: :mod:`faults.fuzz_targets`. Inputs per run (stated, fixed by the
settings below): 600 IMU byte streams (valid frames mutated: bit flips, cuts, insertions,
repeats; and raw bytes), 600 UBX streams (checksum-valid NAV-PVT / NAV-HPPOSLLH / NAV-TIMEGPS /
NAV-EOE / ACK frames around random payloads, so the parser and the fix assembler see absurd
values; and raw bytes), 400 config files (random YAML built from the real schema with values of
the wrong type, range and shape, unknown keys; and random YAML-ish text). The corpus under
``corpus/`` keeps the interesting inputs found (and the seeds) as regression tests.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odonetlab.faults.fuzz_targets import config_target, imu_target, ubx_framed, ubx_target

from firmware_protocol.imu_link import SPEC_EXAMPLES, encode

CORPUS = Path(__file__).resolve().parent / "corpus"
def FUZZ(n: int):
    return settings(max_examples=n, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture])

_FRAMES = b"".join(encode(m) for m in SPEC_EXAMPLES.values())


@st.composite
def mutated_frames(draw):
    data = bytearray(_FRAMES * draw(st.integers(1, 4)))
    for _ in range(draw(st.integers(0, 8))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "repeat"]))
        i = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del data[i : i + draw(st.integers(1, 40))]
        elif op == "insert":
            data[i:i] = draw(st.binary(max_size=30))
        else:
            data[i:i] = data[i : i + draw(st.integers(1, 60))]
    return bytes([draw(st.integers(0, 255))]) + bytes(data)


@FUZZ(400)
@given(mutated_frames())
def test_fuzz_imu_decoder_mutated_frames(data):
    imu_target(data)


@FUZZ(200)
@given(st.binary(max_size=2000))
def test_fuzz_imu_decoder_raw_bytes(data):
    imu_target(data)


@FUZZ(400)
@given(st.binary(min_size=1, max_size=600))
def test_fuzz_ubx_path_checksum_valid_frames(data):
    ubx_target(bytes([data[0]]) + ubx_framed(data[1:]))


@FUZZ(200)
@given(st.binary(max_size=2000))
def test_fuzz_ubx_path_raw_bytes(data):
    ubx_target(data)


# -- config ---------------------------------------------------------------------------------


def _schema_keys() -> list[list[str]]:
    from odonetd.config import Config
    from odonetd.params import describe

    return [row[0].split(".") for row in describe(Config)]


KEYS = _schema_keys()
_odd = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20), st.lists(st.integers(-5, 5), max_size=4), st.lists(st.text(max_size=5), max_size=3),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2), st.sampled_from(["1e400", "-0", "0x10", "~", ""]),
)


@st.composite
def schema_yaml(draw):
    doc: dict = {}
    for _ in range(draw(st.integers(0, 6))):
        path = list(draw(st.sampled_from(KEYS)))
        if draw(st.integers(0, 9)) == 0:
            path[-1] = draw(st.text(min_size=1, max_size=8))  # unknown key
        if draw(st.integers(0, 9)) == 0:
            path = path[: draw(st.integers(1, len(path)))]  # a section given a scalar
        node = doc
        for k in path[:-1]:
            nxt = node.get(k)
            if not isinstance(nxt, dict):
                nxt = node[k] = {}
            node = nxt
        node[path[-1]] = draw(_odd)
    return yaml.safe_dump(doc, allow_unicode=True).encode()


@pytest.fixture(scope="module")
def cfg_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzzcfg")


@FUZZ(300)
@given(data=schema_yaml())
def test_fuzz_config_loader_schema_values(cfg_dir, data):
    config_target(data, cfg_dir)


_yamlish = st.lists(st.sampled_from(list("{}[]:,-?&*!|>'\"%@`#\n\t ab01.~") + ["inputs", "nav", ": ", "  "]),
                    max_size=120).map("".join)


@FUZZ(100)
@given(text=_yamlish)
def test_fuzz_config_loader_yamlish_text(cfg_dir, text):
    config_target(text.encode(), cfg_dir)


# -- the corpus: regression tests --------------------------------------------------------------

def _corpus(kind):
    return sorted((CORPUS / kind).glob("*")) if (CORPUS / kind).is_dir() else []


@pytest.mark.parametrize("path", _corpus("imu"), ids=lambda p: p.name)
def test_corpus_imu(path):
    imu_target(path.read_bytes())


@pytest.mark.parametrize("path", _corpus("ubx"), ids=lambda p: p.name)
def test_corpus_ubx(path):
    ubx_target(path.read_bytes())


@pytest.mark.parametrize("path", _corpus("config"), ids=lambda p: p.name)
def test_corpus_config(path, cfg_dir):
    """Each file must be loaded or refused with a one-line ConfigError. deep_nesting.yaml and
    huge_integer.yaml fail today: PyYAML raises RecursionError / ValueError (Python's
    4300-digit limit), which odonetd.config.parse_yaml lets through."""
    config_target(path.read_bytes(), cfg_dir)


def test_the_corpus_is_there():
    assert len(_corpus("imu")) >= 4 and len(_corpus("ubx")) >= 4 and len(_corpus("config")) >= 6
