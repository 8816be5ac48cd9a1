"""The generic configuration loader (odonetd/params.py): every refusal names the file, the dotted
key and the value in one line, and nothing but ConfigError ever escapes from build()."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from odonetd.params import ConfigError, build, describe, param, section, to_mapping


@dataclass(frozen=True)
class Leaf:
    gain: float = param(1.0, lo=0.0, hi=10.0, unit="m/s", doc="a gain")
    count: int = param(3, lo=1, hi=100, doc="a count")
    mode: Literal["fast", "slow"] = param("fast", doc="a choice of strings")
    level: Literal[0, 1, 2] = param(0, doc="a choice of integers")


@dataclass(frozen=True)
class Middle:
    leaf: Leaf = section(Leaf, doc="innermost")
    enabled: bool = param(True)
    name: str = param("box")
    weights: tuple[float, ...] = param((0.5, 0.5), lo=0.0, hi=1.0)
    pair: tuple[int, str] = param((1, "a"))
    limit: Optional[float] = param(None, lo=0.0)


@dataclass(frozen=True)
class Ranged:
    lo_m: float = param(0.0)
    hi_m: float = param(1.0)

    def __post_init__(self) -> None:
        if self.lo_m >= self.hi_m:
            raise ValueError(f"lo_m {self.lo_m} must be below hi_m {self.hi_m}")


@dataclass(frozen=True)
class Root:
    middle: Middle = section(Middle)
    ranged: Ranged = section(Ranged)
    model: Path = param(Path("model.onnx"))
    rate_hz: float = param(50.0, lo=1.0, hi=200.0, unit="Hz")


SRC = "/etc/odonetd/test.yaml"


def refused(mapping, cls=Root) -> str:
    with pytest.raises(ConfigError) as e:
        build(cls, mapping, source=SRC)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(SRC + ":"), msg
    return msg


def test_defaults_for_an_empty_or_missing_mapping():
    assert build(Root, None) == Root() == build(Root, {})
    assert build(Root, {}).middle.leaf.gain == 1.0


def test_values_are_taken_and_converted():
    cfg = build(Root, {"rate_hz": 100, "middle": {"weights": [0.25, 1], "pair": [2, "b"], "leaf": {"gain": 2}}})
    assert cfg.rate_hz == 100.0 and isinstance(cfg.rate_hz, float)
    assert cfg.middle.weights == (0.25, 1.0) and cfg.middle.pair == (2, "b")
    assert cfg.middle.leaf.gain == 2.0 and cfg.middle.leaf.count == 3


def test_unknown_key_names_the_dotted_key_and_the_known_ones():
    msg = refused({"middle": {"leaf": {"gian": 2.0}}})
    assert "unknown key 'middle.leaf.gian'" in msg and "gain" in msg and "count" in msg


@pytest.mark.parametrize(
    "mapping, key, shown, reason",
    [
        ({"rate_hz": "fast"}, "rate_hz", "'fast'", "is not a number"),
        ({"rate_hz": True}, "rate_hz", "True", "is not a number"),
        ({"middle": {"leaf": {"count": 2.0}}}, "middle.leaf.count", "2.0", "is not an integer"),
        ({"middle": {"leaf": {"count": True}}}, "middle.leaf.count", "True", "is not an integer"),
        ({"middle": {"enabled": 1}}, "middle.enabled", "1", "is not a boolean"),
        ({"middle": {"name": 7}}, "middle.name", "7", "is not a string"),
        ({"middle": {"weights": 0.5}}, "middle.weights", "0.5", "is not a list"),
        ({"middle": {"weights": [0.5, "x"]}}, "middle.weights[1]", "'x'", "is not a number"),
        ({"middle": {"pair": [1]}}, "middle.pair", "[1]", "exactly 2 elements"),
        ({"middle": 3}, "middle", "3", "is not a mapping"),
        ({"model": 5}, "model", "5", "is not a path"),
        ({"model": ""}, "model", "''", "is not a path"),
    ],
)
def test_wrong_type(mapping, key, shown, reason):
    msg = refused(mapping)
    assert f"key '{key}'" in msg and f"value {shown}" in msg and reason in msg


@pytest.mark.parametrize(
    "mapping, key, reason",
    [
        ({"rate_hz": 0.5}, "rate_hz", "below the minimum 1.0 Hz"),
        ({"rate_hz": 201}, "rate_hz", "above the maximum 200.0 Hz"),
        ({"middle": {"leaf": {"gain": -0.1}}}, "middle.leaf.gain", "below the minimum 0.0 m/s"),
        ({"middle": {"leaf": {"count": 101}}}, "middle.leaf.count", "above the maximum 100"),
        ({"middle": {"weights": [0.5, 1.5]}}, "middle.weights[1]", "above the maximum 1.0"),
        ({"middle": {"limit": -1}}, "middle.limit", "below the minimum 0.0"),
        ({"rate_hz": float("nan")}, "rate_hz", "not a finite number"),
        ({"rate_hz": float("inf")}, "rate_hz", "not a finite number"),
    ],
)
def test_out_of_range(mapping, key, reason):
    msg = refused(mapping)
    assert f"key '{key}'" in msg and reason in msg


@pytest.mark.parametrize(
    "mapping, key, shown",
    [
        ({"middle": {"leaf": {"mode": "medium"}}}, "middle.leaf.mode", "'medium'"),
        ({"middle": {"leaf": {"mode": ["fast"]}}}, "middle.leaf.mode", "['fast']"),
        ({"middle": {"leaf": {"level": 3}}}, "middle.leaf.level", "3"),
        # True == 1 and 1.0 == 1 in Python, but neither is the choice 1 (fixed in params.py)
        ({"middle": {"leaf": {"level": True}}}, "middle.leaf.level", "True"),
        ({"middle": {"leaf": {"level": 1.0}}}, "middle.leaf.level", "1.0"),
    ],
)
def test_not_among_literal_choices(mapping, key, shown):
    msg = refused(mapping)
    assert f"key '{key}'" in msg and f"value {shown}" in msg and "is not one of" in msg


def test_literal_choices_accepted():
    cfg = build(Root, {"middle": {"leaf": {"mode": "slow", "level": 2}}})
    assert cfg.middle.leaf.mode == "slow" and cfg.middle.leaf.level == 2


def test_optional_takes_none():
    assert build(Root, {"middle": {"limit": None}}).middle.limit is None
    assert build(Root, {"middle": {"limit": 3}}).middle.limit == 3.0


@dataclass(frozen=True)
class Files:
    model: Path = param(Path("/nonexistent/default.onnx"), must_exist=True)
    log: Path = param(Path("/nonexistent/log"))


def test_must_exist(tmp_path):
    real = tmp_path / "m.onnx"
    real.write_bytes(b"x")
    assert build(Files, {"model": str(real)}).model == real
    msg = refused({"model": str(tmp_path / "missing.onnx")}, Files)
    assert "key 'model'" in msg and "missing.onnx" in msg and "does not exist" in msg
    # the default is checked too when the key is absent
    assert "default.onnx" in refused({}, Files)
    # a path that cannot even be asked about is refused, not raised (fixed in params.py)
    refused({"model": "a\0b"}, Files)
    refused({"model": "x" * 5000}, Files)
    # without must_exist a missing path is fine
    assert build(Files, {"model": str(real), "log": "/nope/x"}).log == Path("/nope/x")


def test_empty_section_takes_defaults():
    # "middle:" with every key commented out parses as None (fixed in params.py)
    text = "middle:\n  # leaf:\n  #   gain: 2\nrate_hz: 60\n"
    cfg = build(Root, yaml.safe_load(text), source=SRC)
    assert cfg.middle == Middle() and cfg.rate_hz == 60.0


def test_cross_field_check_becomes_a_config_error():
    msg = refused({"ranged": {"lo_m": 5.0}})  # __post_init__ raises ValueError (fixed in params.py)
    assert "section 'ranged'" in msg and "lo_m 5.0 must be below hi_m 1.0" in msg


def test_huge_numbers_do_not_escape_as_other_errors():
    # an integer beyond the float range, and one whose repr Python refuses (> 4300 digits)
    assert "not a finite number" in refused({"rate_hz": 10**400})
    msg = refused({"rate_hz": 10**5000})
    assert "integer of" in msg
    assert "unknown key" in refused({10**5000: 1})


def test_message_stays_on_one_line_whatever_the_key():
    msg = refused({"bad\nkey": 1})
    assert "bad\\nkey" in msg


def test_long_values_are_shortened():
    msg = refused({"middle": {"name": ["x" * 500]}})
    assert len(msg) < 250 and "..." in msg


def test_mapping_of_the_wrong_kind_at_the_top():
    assert "is not a mapping" in refused([1, 2])


def test_to_mapping_is_the_inverse_and_survives_yaml():
    cfg = build(Root, {"middle": {"weights": [0.1, 0.2, 0.3], "leaf": {"mode": "slow"}}, "model": "/x/y.onnx"})
    plain = to_mapping(cfg)
    assert build(Root, yaml.safe_load(yaml.safe_dump(plain))) == cfg


def test_describe_lists_every_leaf_with_its_doc():
    rows = {key: (tp, default, doc) for key, tp, default, doc in describe(Root)}
    assert "middle.leaf.gain" in rows and "middle.weights" in rows and "rate_hz" in rows
    assert rows["middle.leaf.gain"][1] == 1.0 and "m/s" in rows["middle.leaf.gain"][2]
    assert "one of 'fast', 'slow'" == rows["middle.leaf.mode"][0]


def test_param_refuses_mutable_defaults():
    with pytest.raises(TypeError):
        param([1, 2])


# ------------------------------------------------------------------------------------------
# Anything YAML can produce is either accepted or refused with a ConfigError

_KEYS = ["middle", "leaf", "gain", "count", "mode", "level", "enabled", "name", "weights", "pair", "limit",
         "ranged", "lo_m", "hi_m", "model", "rate_hz", "unknown", ""]
_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.integers(min_value=-(10**500), max_value=10**500),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from(["fast", "slow", "model.onnx", "", "\0"]),
)
_yamlish = st.recursive(
    _scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(_KEYS), st.integers(), st.booleans()), inner, max_size=5),
    ),
    max_leaves=25,
)


@settings(max_examples=250, deadline=None)
@given(mapping=st.dictionaries(st.sampled_from(_KEYS), _yamlish, max_size=6))
def test_random_mappings_raise_nothing_but_config_error(mapping):
    try:
        cfg = build(Root, mapping, source=SRC)
    except ConfigError as err:
        assert "\n" not in str(err) and str(err).startswith(SRC)
    else:
        assert isinstance(cfg, Root) and math.isfinite(cfg.rate_hz)


@settings(max_examples=200, deadline=None)
@given(mapping=st.dictionaries(st.sampled_from(_KEYS), _yamlish, max_size=6))
def test_random_yaml_text_raises_nothing_but_config_error(mapping):
    try:
        text = yaml.safe_dump(mapping)
    except (yaml.YAMLError, ValueError):
        return  # not representable as YAML (e.g. a huge integer's repr)
    try:
        build(Root, yaml.safe_load(text), source=SRC)
    except ConfigError:
        pass
