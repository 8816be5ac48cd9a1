"""The daemon's config: defaults, refusals (one line naming file, key, value), permissions,
the committed default file, and ``odonetd check-config``."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from odonetd.config import Config, check_private_file, default_config, load_config
from odonetd.params import ConfigError

REPO = Path(__file__).resolve().parents[2]
DEFAULT_YAML = REPO / "systemd" / "odonetd.yaml"


def write(tmp_path: Path, text: str, name: str = "odonetd.yaml", mode: int = 0o644) -> Path:
    p = tmp_path / name
    p.write_text(text)
    os.chmod(p, mode)
    return p


def refusal(path: Path) -> str:
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_empty_file_gives_the_defaults(tmp_path):
    cfg = load_config(write(tmp_path, ""))
    assert cfg == default_config() != Config()
    assert cfg.nav.imu.sample_convention == "average"  # the firmware link's samples are interval means
    assert load_config(write(tmp_path, "nav:\n  imu:\n    sample_convention: instant\n")).nav.imu.sample_convention == "instant"


def test_values_are_taken(tmp_path):
    cfg = load_config(write(tmp_path, "output:\n  interface: virtual\n  speed_rate_hz: 20\n"
                                     "inputs:\n  imu:\n    port: /dev/ttyUSB3\n"))
    assert cfg.output.interface == "virtual" and cfg.output.speed_rate_hz == 20.0
    assert str(cfg.inputs.imu.port) == "/dev/ttyUSB3"


@pytest.mark.parametrize("text, expected", [
    ("output:\n  speed_rat_hz: 20\n", "unknown key 'output.speed_rat_hz'"),
    ("output:\n  speed_rate_hz: fast\n", "key 'output.speed_rate_hz': value 'fast' is not a number"),
    ("output:\n  speed_rate_hz: 500\n", "key 'output.speed_rate_hz': value 500.0 is above the maximum 50.0 Hz"),
    ("output:\n  interface: pcan\n", "key 'output.interface': value 'pcan' is not one of"),
    ("inputs:\n  imu:\n    baud: 9600.5\n", "key 'inputs.imu.baud': value 9600.5 is not an integer"),
    ("recorder: yes\n", "key 'recorder': value True is not a mapping"),
    ("- a\n- b\n", "is not a mapping"),
    ("nav:\n  gnss:\n    max_sd_m: -1\n", "key 'nav.gnss.max_sd_m': value -1.0 is below the minimum"),
])
def test_invalid_values_are_refused_with_one_line(tmp_path, text, expected):
    assert expected in refusal(write(tmp_path, text))


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    p = write(tmp_path, "output:\n  interface: virtual\n  channel: [unclosed\nrecorder:\n  enabled: true\n")
    msg = refusal(p)
    assert f"{p}:" in msg and "YAML syntax error" in msg
    line = int(msg.split(":")[1])
    assert 3 <= line <= 5


def test_missing_file(tmp_path):
    assert "does not exist" in refusal(tmp_path / "nope.yaml")


@pytest.mark.parametrize("mode, why", [(0o646, "writable by any user"), (0o664, "writable by group")])
def test_file_writable_by_others_is_refused(tmp_path, mode, why):
    p = write(tmp_path, "", mode=mode)
    if why == "writable by group" and p.stat().st_gid == 0:
        os.chown(p, -1, 12345)
    assert why in refusal(p)


def test_file_in_a_world_writable_folder_is_refused(tmp_path):
    d = tmp_path / "open"
    d.mkdir()
    os.chmod(d, 0o777)
    p = write(d, "")
    assert "any user can write to" in refusal(p)
    os.chmod(d, 0o1777)  # sticky (like /tmp): others cannot replace it
    load_config(p)


def test_model_file_check(tmp_path):
    p = write(tmp_path, "x", name="odonet.onnx", mode=0o666)
    with pytest.raises(ConfigError, match="model file is writable by any user"):
        check_private_file(p, "model file")


def _generator():
    spec = importlib.util.spec_from_file_location("gen_default_config", REPO / "tools" / "gen_default_config.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_default_config_is_current_and_loads():
    gen = _generator()
    assert DEFAULT_YAML.read_text() == gen.render_default_config(), (
        "systemd/odonetd.yaml is stale: run python tools/gen_default_config.py"
    )
    assert (REPO / "docs" / "configuration.md").read_text() == gen.render_reference(), (
        "docs/configuration.md is stale: run python tools/gen_default_config.py"
    )
    assert load_config(DEFAULT_YAML) == default_config()


def _leaf_keys(mapping: dict, prefix: str = "") -> set[str]:
    keys: set[str] = set()
    for k, v in mapping.items():
        keys |= _leaf_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k}
    return keys


def test_shipped_config_holds_the_per_box_keys_and_the_reference_every_key(tmp_path):
    """The shipped file: the keys an installer sets, a short file; the reference: every key the loader
    accepts, and each of them (as --all prints them) loads."""
    import yaml

    from odonetd.params import to_mapping

    shipped = _leaf_keys(yaml.safe_load(DEFAULT_YAML.read_text()))
    every = _leaf_keys(to_mapping(default_config()))
    assert {"inputs.imu.port", "output.channel", "nav.lever_arms.gnss_antenna_v_m", "nav.mounting.axes", "speed.model.onnx_path"} <= shipped
    assert shipped < every and len(shipped) <= 40 and "nav.gating.nis_threshold" not in shipped
    reference = (REPO / "docs" / "configuration.md").read_text()
    for key in every:
        section, _, leaf = key.rpartition(".")
        assert f"`{section}`" in reference and f"| `{leaf}`" in reference, key
    full = tmp_path / "all.yaml"
    full.write_text(_generator().render_all_keys())
    full.chmod(0o644)
    assert _leaf_keys(yaml.safe_load(full.read_text())) == every
    assert load_config(full) == default_config()


def test_every_key_of_the_default_config_has_a_comment():
    lines = DEFAULT_YAML.read_text().splitlines()
    for i, line in enumerate(lines):
        if line.strip() and not line.lstrip().startswith("#"):
            assert lines[i - 1].lstrip().startswith("#"), f"line {i + 1} has no comment: {line!r}"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "odonetd", *args], capture_output=True, text=True, cwd=REPO, timeout=60)


def test_check_config_command(tmp_path):
    ok = _cli("check-config", str(DEFAULT_YAML))
    assert ok.returncode == 0 and ok.stdout.strip().startswith("OK")
    bad = _cli("check-config", str(write(tmp_path, "output:\n  speed_rate_hz: 0\n")))
    assert bad.returncode == 1
    out = (bad.stdout + bad.stderr).strip()
    assert len(out.splitlines()) == 1 and "output.speed_rate_hz" in out
