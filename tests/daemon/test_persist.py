"""Persisted state: round trip, refusal of corrupt files, atomic replacement under SIGKILL."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

from odonetd.persist import StateFileError, load_state, save_state, try_load_state

STATE = {"gyro_bias_rps": [1e-4, -2e-4, 3e-5], "accel_bias_mps2": [0.01, 0.02, -0.03],
         "mounting_rad": [0.0, -0.12, 0.09], "odo_scale": 0.013, "odo_offset_mps": -0.02}


def test_round_trip(tmp_path):
    path = tmp_path / "state.json"
    save_state(path, STATE, 1.4e9)
    got = load_state(path)
    assert got.state == STATE and got.t_s == 1.4e9
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]  # no temp file left


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b[: len(b) // 2], "corrupt or half-written"),
        (lambda b: b"", "corrupt or half-written"),
        (lambda b: b"\xff\xfe garbage", "corrupt or half-written"),
        (lambda b: b.replace(b"0.013", b"0.014"), "checksum mismatch"),
        (lambda b: b.replace(b"odonetd-state", b"something-else"), "not an odonetd state file"),
        (lambda b: b.replace(b'"version": 1', b'"version": 9'), "version 9"),
        (lambda b: b.replace(b"0.013", b"NaN"), "non-finite"),
        (lambda b: json.dumps([1, 2]).encode(), "not an odonetd state file"),
    ],
)
def test_damaged_file_is_refused_with_one_line(tmp_path, mutate, reason):
    path = tmp_path / "state.json"
    save_state(path, STATE, 5.0)
    path.write_bytes(mutate(path.read_bytes()))
    state, why = try_load_state(path)
    assert state is None
    assert reason in why and str(path) in why and "\n" not in why


def test_missing_file_is_reported_not_raised(tmp_path):
    state, why = try_load_state(tmp_path / "none.json")
    assert state is None and "first start" in why


def test_non_finite_state_is_not_written(tmp_path):
    path = tmp_path / "state.json"
    save_state(path, STATE, 5.0)
    with pytest.raises(StateFileError):
        save_state(path, {"odo_scale": float("nan")}, 6.0)
    assert load_state(path).state == STATE  # the old file is untouched


SAVER = r"""
import sys
from odonetd.persist import save_state
i = 0
while True:
    save_state(sys.argv[1], {"counter": float(i), "pad": [float(i)] * 200}, float(i))
    i += 1
    if i == 5:
        print("go", flush=True)
"""


def test_sigkill_during_saves_always_leaves_a_loadable_file(tmp_path):
    path = tmp_path / "state.json"
    rng = random.Random(3)
    last = -1.0
    for _ in range(8):
        p = subprocess.Popen([sys.executable, "-c", SAVER, str(path)], stdout=subprocess.PIPE, text=True)
        p.stdout.readline()
        time.sleep(rng.random() * 0.1)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        got = load_state(path)  # never a half-written file
        assert got.state["pad"] == [got.state["counter"]] * 200
        last = got.t_s
    assert last >= 0


# ---------------------------------------------------------------------------------------------
# Range checks of the estimates on loading


def _nav_state(**changes) -> dict:
    """A navigator's persisted state as the daemon saves it, with ``changes``."""
    from odonetd.nav.config import NavConfig
    from odonetd.nav.navigator import Navigator

    d = Navigator(NavConfig()).persisted().to_dict()
    d.update(mounting_euler_rad=[0.01, -0.12, 1.6], mounting_status="fine", gyro_bias_rad_s=[1e-3, -2e-3, 5e-4],
             wheel_line_k_hz_per_mps=0.52, wheel_line_channel_weights=[0.1, 0.1, 0.3, 0.2, 0.1, 0.2])
    d.update(changes)
    return d


@pytest.mark.parametrize(
    "field, value",
    [
        ("gyro_bias_rad_s", [0.5, 0.0, 0.0]),  # 29 deg/s
        ("accel_bias_mps2", [0.0, 0.0, -9.81]),  # gravity taken for a bias
        ("gyro_bias_sd_rad_s", 3.0),
        ("mounting_euler_rad", [0.0, 40.0, 0.0]),
        ("mounting_sd_rad", [0.1, 7.0]),
        ("odo_scale", -1.0),  # the speed times zero
        ("odo_offset_mps", 12.0),
        ("odo_offset_sd_mps", 1e6),
    ],
)
def test_an_estimate_out_of_its_range_refuses_the_state_with_one_line(tmp_path, field, value):
    path = tmp_path / "state.json"
    save_state(path, _nav_state(**{field: value}), 1.4e9)  # a valid file: the checksum matches
    state, why = try_load_state(path)
    assert state is None
    assert str(path) in why and f"'{field}'" in why and repr(value) in why and "outside" in why and "\n" not in why


def test_the_wheel_line_out_of_range_is_dropped_alone(tmp_path, caplog):
    path = tmp_path / "state.json"
    save_state(path, _nav_state(wheel_line_k_hz_per_mps=55.0), 1.4e9)
    with caplog.at_level("WARNING", logger="odonetd.persist"):
        state, why = try_load_state(path)
    assert why is None and "wheel_line_k_hz_per_mps" not in state.state
    assert state.state["mounting_euler_rad"] == [0.01, -0.12, 1.6]  # the rest is used
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "'wheel_line_k_hz_per_mps' is 55.0" in lines[0] and "ignored" in lines[0]
    assert len(state.dropped) == 1


def test_the_daemon_starts_from_its_defaults_when_the_saved_bias_is_absurd(tmp_path, tiny_model, caplog):
    """A state file whose gyro bias is 1 rad/s (57 deg/s, checksum valid): the daemon starts, says
    why in one line, and its filter starts from the configured bias, not the saved one."""
    import numpy as np

    from daemon_helpers import with_model
    from odonetd.config import config_from_mapping
    from odonetd.daemon import Daemon
    from odonetd.io.notify import SystemdNotifier

    path = tmp_path / "state.json"
    save_state(path, _nav_state(gyro_bias_rad_s=[0.0, 0.0, 1.0]), 1.4e9)
    cfg = config_from_mapping(with_model({
        "output": {"interface": "candump-log", "log_path": str(tmp_path / "can.log")},
        "recorder": {"enabled": False},
        "persistence": {"state_file": str(path)},
        "health": {"metrics_file": str(tmp_path / "metrics.json")},
    }, *tiny_model))
    d = Daemon(cfg, notifier=SystemdNotifier(environ={}))
    with caplog.at_level("WARNING", logger="odonetd"):
        d.prepare()
    d.output.close()
    lines = [r.getMessage() for r in caplog.records if "saved state" in r.getMessage()]
    assert len(lines) == 1 and "'gyro_bias_rad_s' is [0.0, 0.0, 1.0] rad/s, outside" in lines[0], lines
    assert d.health.get("persist.load_refused") == 1
    assert d.core._saved is None and np.allclose(d.core._gb, 0.0)
