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
         "mounting_rad": [0.0, -0.12, 0.09], "odo_scale": 1.01, "odo_offset_mps": -0.02}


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
        (lambda b: b.replace(b"1.01", b"1.02"), "checksum mismatch"),
        (lambda b: b.replace(b"odonetd-state", b"something-else"), "not an odonetd state file"),
        (lambda b: b.replace(b'"version": 1', b'"version": 9'), "version 9"),
        (lambda b: b.replace(b"1.01", b"NaN"), "non-finite"),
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
