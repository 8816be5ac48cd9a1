"""tools/evaluate.py end to end on a simulated drive (truth known), and its not-a-drive errors."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from odonetd.data.drive import load_drive
from odonetlab.evaluation.schedule import drive_first_fix_s
from odonetd.sim import GnssConfig, ImuErrors, LeverArms, Scenario, accelerate, brake, cruise, simulate, stop, to_drive_folder, turn
from odonetd.speed.cleaning import WINDOW_SAMPLES
from odonetd.speed.config import SpeedConfig

REPO = Path(__file__).resolve().parents[2]
TOOL = REPO / "tools" / "evaluate.py"


def evaluate(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


def short_scenario() -> Scenario:
    segs = (stop(6.0), accelerate(10.0, 2.0), cruise(8.0), turn(90, radius_m=25.0), cruise(6.0), brake(0.0, 2.0),
            stop(4.0), accelerate(8.0, 2.0), turn(-90, radius_m=20.0), cruise(10.0), brake(0.0, 2.0), stop(5.0))  # fmt: skip
    return Scenario("eval_short", segs, heading0_rad=0.5)


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory) -> Path:
    res = simulate(
        short_scenario(),
        ImuErrors.consumer_mems(),
        GnssConfig(),
        mounting=np.radians([0.0, 2.0, -3.0]),
        lever_arms=LeverArms((1.2, 0.0, -0.8), (0.0, 0.0, 0.0)),
        t0_s=1000.0,
        seed=3,
    )
    return to_drive_folder(res, tmp_path_factory.mktemp("drives") / "sim_short")


def write_constant_model(path: Path, speed_mps: float, window: int | None = None) -> Path:
    """An ONNX "network" that answers ``speed_mps`` whatever the window's samples, and its card (the
    daemon's contract; ``window`` samples, the default one if None): the speed errors it gives are
    known exactly from the truth."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from odonetd.speed.config import ModelConfig
    from odonetd.speed.model import CARD_FORMAT

    mc = ModelConfig() if window is None else ModelConfig(window=window)
    x = helper.make_tensor_value_info(mc.input_name, TensorProto.FLOAT, ["N", mc.window, len(mc.channels)])
    y = helper.make_tensor_value_info(mc.output_name, TensorProto.FLOAT, ["N", 1])
    nodes = [
        helper.make_node("ReduceSum", [mc.input_name, "axes"], ["s"], keepdims=0),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
        helper.make_node("Add", ["z", "c"], ["zc"]),
        helper.make_node("Unsqueeze", ["zc", "ax1"], [mc.output_name]),
    ]
    inits = [
        numpy_helper.from_array(np.array([1, 2], dtype=np.int64), "axes"),
        numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero"),
        numpy_helper.from_array(np.array(speed_mps / mc.speed_scale, dtype=np.float32), "c"),
        numpy_helper.from_array(np.array([1], dtype=np.int64), "ax1"),
    ]
    model = helper.make_model(helper.make_graph(nodes, "constant", [x], [y], inits), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path.write_bytes(model.SerializeToString())
    card = {
        "format": CARD_FORMAT, "sample_rate_hz": mc.sample_rate_hz, "window": mc.window, "channels": list(mc.channels),
        "units": list(mc.units), "frame": mc.frame, "input_layout": mc.input_layout, "input_name": mc.input_name,
        "output_name": mc.output_name, "speed_scale": mc.speed_scale, "input_shape": ["N", mc.window, len(mc.channels)],
        "onnx_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }  # fmt: skip
    path.with_suffix(".json").write_text(json.dumps(card))
    path.chmod(0o644)
    path.with_suffix(".json").chmod(0o644)
    return path


CONST_SPEED = 5.0


@pytest.fixture(scope="module")
def const_model(tmp_path_factory) -> Path:
    return write_constant_model(tmp_path_factory.mktemp("model") / "const.onnx", CONST_SPEED)


# ---------------------------------------------------------------------------- speed


@pytest.fixture(scope="module")
def speed_run(sim_drive, const_model, tmp_path_factory):
    plots = tmp_path_factory.mktemp("speed_plots")
    p = evaluate("speed", str(sim_drive), "--model", str(const_model), "--json", "--plots", str(plots))
    assert p.returncode == 0, p.stderr
    return p, plots


def test_speed_json_keys_and_known_errors(sim_drive, speed_run):
    p, plots = speed_run
    assert "replaying" in p.stderr  # progress on stderr, the result alone on stdout
    doc = json.loads(p.stdout)  # strict JSON: NaN would not parse as null
    assert set(doc) >= {"drives", "overall"}
    assert doc["installation"] == "new"  # the default: a new box, nothing configured or saved
    block = {"samples", "raw", "filtered", "bus", "bins", "zero_velocity"}
    (d,) = doc["drives"]
    assert d["name"] == "sim_short" and set(d) >= block | {"name"}
    assert set(doc["overall"]) >= block
    for k in ("raw", "filtered", "bus"):
        assert set(d[k]) == {"rmse", "mae"}
    assert [(b["lo"], b["hi"]) for b in d["bins"]] == [(0, 5), (5, 10), (10, 15), (15, 20), (20, 25)]
    assert all(set(b) == {"lo", "hi", "n", "rmse", "mae", "bias"} for b in d["bins"])  # the keys + bias
    assert set(d["zero_velocity"]) == {"tp", "fp", "tn", "fn", "precision", "recall"}
    # the constant network: its raw error is the reference's distance from 5 m/s, exactly
    drive = load_drive(sim_drive)
    t = drive.imu.t_s
    t = t[(t >= t[0] + WINDOW_SAMPLES / 50.0)][:: SpeedConfig().network_stride]  # outputs once the window is full
    v = drive.speed_ref.at(t)
    assert d["samples"] >= 0.9 * t.size
    assert d["raw"]["rmse"] == pytest.approx(math.sqrt(np.nanmean((v - CONST_SPEED) ** 2)), rel=0.03)
    assert d["raw"]["mae"] == pytest.approx(np.nanmean(np.abs(v - CONST_SPEED)), rel=0.03)
    # never flags standstill: no positives, every standstill sample a false negative
    z = d["zero_velocity"]
    assert z["tp"] == 0 and z["fp"] == 0 and z["precision"] is None and z["recall"] == 0.0
    assert z["fn"] == pytest.approx(np.sum(v < 0.1), rel=0.1)
    assert sum(b["n"] for b in d["bins"]) == d["samples"]
    # the bus speed is the filter's, GNSS-aided: far better than the network's
    assert d["bus"]["rmse"] < 0.5 * d["raw"]["rmse"]
    assert doc["overall"]["raw"] == d["raw"]
    names = sorted(f.name for f in plots.iterdir())
    assert names == ["speed_error_distribution.png", "speed_sim_short.png"]
    assert all((plots / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)


def test_speed_table(speed_run):
    from odonetlab.evaluation.tables import speed_table

    doc = json.loads(speed_run[0].stdout)
    text = speed_table(doc)
    row = next(ln for ln in text.splitlines() if ln.startswith("sim_short"))
    assert f"{doc['drives'][0]['raw']['rmse']:.2f}" in row and f"{doc['drives'][0]['bus']['rmse']:.2f}" in row
    assert "overall" in text and "paper" in text and "10-15" in text


def test_refused_model_is_a_clear_error(sim_drive, tmp_path):
    _assert_one_line_error(evaluate("speed", str(sim_drive), "--model", str(tmp_path / "none.onnx")), "model file not found")


def test_a_model_of_another_window_runs_with_that_window_configured(sim_drive, tmp_path):
    """A 2 s model (card ``window`` twice the default) is refused against the default contract and
    runs, its first output a window later, when ``--config`` sets ``speed.model.window`` to it."""
    L = 2 * WINDOW_SAMPLES
    model = write_constant_model(tmp_path / "long.onnx", CONST_SPEED, window=L)
    _assert_one_line_error(evaluate("speed", str(sim_drive), "--model", str(model)), f"field 'window' does not match the configuration: expected {WINDOW_SAMPLES}, found {L}")
    cfg = tmp_path / "long.yaml"
    cfg.write_text(f"speed:\n  model:\n    window: {L}\n")
    p = evaluate("speed", str(sim_drive), "--model", str(model), "--config", str(cfg), "--json")
    assert p.returncode == 0, p.stderr
    (d,) = json.loads(p.stdout)["drives"]
    drive = load_drive(sim_drive)
    t = drive.imu.t_s
    stride = SpeedConfig().network_stride  # one output every stride samples once the longer window is full
    short, long = t[t >= t[0] + WINDOW_SAMPLES / 50.0][::stride], t[t >= t[0] + L / 50.0][::stride]
    assert 0.9 * long.size <= d["samples"] <= long.size < short.size
    v = drive.speed_ref.at(long)
    assert d["raw"]["rmse"] == pytest.approx(math.sqrt(np.nanmean((v - CONST_SPEED) ** 2)), rel=0.03)


# -------------------------------------------------------------------------- outages


def test_outages_json_schedule_and_known_truth_offset(sim_drive, const_model, tmp_path):
    # the drive's own GNSS positions are the truth: shift them by 20 m north inside the first
    # outage; those fixes are withheld from the filter, so its error there grows by exactly that.
    # (The first outage starts 20 s after the first fix: the filter needs the GNSS course to align.)
    first = drive_first_fix_s(load_drive(sim_drive))
    shifted = _copy(sim_drive, tmp_path / "sim_shifted")
    rows = np.loadtxt(shifted / "gnss.csv", delimiter=",", skiprows=1)
    inside = (rows[:, 0] >= first + 20.0) & (rows[:, 0] < first + 35.0)
    rows[inside, 1] += np.degrees(20.0 / 6_366_000.0)  # ~20 m north (meridian radius at 48 deg)
    head = (shifted / "gnss.csv").read_text().split("\n", 1)[0]
    np.savetxt(shifted / "gnss.csv", rows, delimiter=",", header=head, comments="", fmt=["%.4f"] + ["%.10f"] * 2 + ["%.4f"] * 7 + ["%d"])
    plots = tmp_path / "plots"
    p = evaluate("outages", str(shifted), "--outage-s", "15", "--period-s", "40", "--offsets-s", "20,45",
                 "--model", str(const_model), "--json", "--plots", str(plots))  # fmt: skip
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert set(doc) >= {"modes", "reduction_vs_nhc_pct"}
    assert set(doc["modes"]) == {"nhc", "pseudo_odo", "ref_odo"}
    assert set(doc["reduction_vs_nhc_pct"]) == {"pseudo_odo", "ref_odo"}
    # by default every run is a new box: no mounting configured (found while driving)
    assert doc["installation"] == "new"
    assert doc["drives"][0]["installation"]["mounting_source"].startswith("none: a new box")
    end = load_drive(shifted).t_span_s[1]
    for mode, m in doc["modes"].items():
        assert set(m) >= {"outages", "rms_max_h_err_m", "mean_pct_of_distance", "bus_speed_rmse_in_outages"}
        # sequence i: offset_i + k * 40 s after the first fix, as long as the outage ends in the drive
        want = [(seq, off + 40.0 * k) for seq, off in ((1, 20.0), (2, 45.0)) for k in range(5) if first + off + 40.0 * k + 15.0 <= end]
        assert len(want) >= 3 and (1, 60.0) in want
        assert [(o["sequence"], round(o["start_s"] - first, 3)) for o in m["outages"]] == want
        for o in m["outages"]:
            assert set(o) >= {"drive", "sequence", "start_s", "distance_m", "max_h_err_m", "bus_speed_rmse"}
            assert o["drive"] == "sim_shifted" and o["start_s"] + 15.0 <= end
            assert o["max_h_err_m"] is not None
    ref = doc["modes"]["ref_odo"]["outages"]
    nhc = doc["modes"]["nhc"]["outages"]
    # with the true speed as odometer the filter stays within a metre or two: the shifted truth shows
    assert 18.0 < ref[0]["max_h_err_m"] < 23.0 and ref[1]["max_h_err_m"] < 3.0
    assert nhc[0]["max_h_err_m"] > 10.0
    assert ref[1]["bus_speed_rmse"] < 0.3
    red = doc["reduction_vs_nhc_pct"]["ref_odo"]
    rms = lambda rs: math.sqrt(sum(r["max_h_err_m"] ** 2 for r in rs) / len(rs))  # noqa: E731
    assert doc["modes"]["ref_odo"]["rms_max_h_err_m"] == pytest.approx(rms(ref))
    assert red == pytest.approx(100 * (1 - rms(ref) / rms(nhc)))
    from odonetlab.evaluation.tables import outage_table

    text = outage_table(doc)
    assert "NHC only" in text and "12.31" in text and f"{doc['modes']['ref_odo']['rms_max_h_err_m']:.2f}" in text
    names = sorted(f.name for f in plots.iterdir())
    assert names == ["outage_error_cdf.png", "outage_track_sim_shifted_seq1.png", "outage_track_sim_shifted_seq2.png"]


# ------------------------------------------------------------------------- not a drive


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _assert_one_line_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert "Traceback" not in p.stderr
    assert p.stdout == ""


def test_a_drive_without_gnss_scores_the_network_speed(sim_drive, const_model, tmp_path):
    """A car recorded without a receiver (imu.csv and a reference speed only): the network's speed
    is scored, and with the mounting configured the bus carries it (degraded, never GNSS-aided);
    without a mounting the box sends no valid speed at all, which the table shows."""
    d = _copy(sim_drive, tmp_path / "no_gnss")
    (d / "gnss.csv").unlink()
    cfg = tmp_path / "mount.yaml"
    cfg.write_text("nav:\n  mounting:\n    euler_deg: [0.0, 2.0, -3.0]\n    status: coarse\n")
    p = evaluate("speed", str(d), "--model", str(const_model), "--config", str(cfg), "--json")
    assert p.returncode == 0, p.stderr
    row = json.loads(p.stdout)["drives"][0]
    truth = pd_read_speed(d)
    assert row["samples"] > 0.8 * truth.size / 2  # 50 Hz outputs over most of the drive (100 Hz reference)
    # the constant network's error is known exactly: its RMSE against the truth
    want = float(np.sqrt(np.mean((CONST_SPEED - truth) ** 2)))
    assert row["raw"]["rmse"] == pytest.approx(want, rel=0.05)
    assert row["bus"]["rmse"] == pytest.approx(row["filtered"]["rmse"], rel=0.05) and row["gnss_aided_share"] == 0.0
    assert row["fixes_used"] is None or row["fixes_used"] == 0.0
    p = evaluate("speed", str(d), "--model", str(const_model), "--json")  # a new box: no mounting, no GNSS
    row = json.loads(p.stdout)["drives"][0]
    assert p.returncode == 0 and row["samples"] > 0 and row["bus_samples"] == 0


def pd_read_speed(d: Path) -> np.ndarray:
    return np.loadtxt(d / "speed_ref.csv", delimiter=",", skiprows=1)[:, 1]


def test_missing_file_is_a_clear_error(sim_drive, tmp_path):
    d = _copy(sim_drive, tmp_path / "no_ref")
    (d / "speed_ref.csv").unlink()
    _assert_one_line_error(evaluate("speed", str(d), "--json"), "speed_ref.csv", "missing file")


def test_wrong_columns_is_a_clear_error(sim_drive, tmp_path):
    d = _copy(sim_drive, tmp_path / "bad_cols")
    text = (d / "gnss.csv").read_text().split("\n", 1)
    (d / "gnss.csv").write_text("t,lat,lon,height,sd_n,sd_e,sd_u,vn,ve,vd,fix\n" + text[1])
    _assert_one_line_error(evaluate("outages", str(d)), "gnss.csv", "wrong columns")


def test_no_overlap_of_imu_and_gnss_is_a_clear_error(sim_drive, tmp_path):
    d = _copy(sim_drive, tmp_path / "no_overlap")
    rows = np.loadtxt(d / "gnss.csv", delimiter=",", skiprows=1)
    rows[:, 0] += 10_000.0
    head = (d / "gnss.csv").read_text().split("\n", 1)[0]
    np.savetxt(d / "gnss.csv", rows, delimiter=",", header=head, comments="", fmt="%.10f")
    _assert_one_line_error(evaluate("speed", str(d)), "do not overlap")


def test_bad_config_and_modes_are_clear_errors(sim_drive, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("nav:\n  odometer:\n    hold_after_gnss_s: -3\n")
    _assert_one_line_error(evaluate("speed", str(sim_drive), "--config", str(bad)), "nav.odometer.hold_after_gnss_s")
    p = evaluate("outages", str(sim_drive), "--modes", "nhc,wheel")
    assert p.returncode == 2 and "nhc, pseudo_odo, ref_odo" in p.stderr and "Traceback" not in p.stderr


def test_not_a_folder_and_bad_schedule(sim_drive, tmp_path):
    _assert_one_line_error(evaluate("speed", str(tmp_path / "nope")), "no such directory")
    p = evaluate("outages", str(sim_drive), "--outage-s", "60", "--period-s", "30")
    assert p.returncode == 2 and "--period-s" in p.stderr and "Traceback" not in p.stderr


# ------------------------------------------------------------------- per-drive models


@pytest.fixture(scope="module")
def per_drive_dir(tmp_path_factory) -> Path:
    """A folder of per-drive models: ``lodo-sim_short`` answers 8 m/s (the default model 5 m/s)."""
    d = tmp_path_factory.mktemp("per_drive")
    (d / "lodo-sim_short").mkdir()
    write_constant_model(d / "lodo-sim_short" / "odonet.onnx", PER_DRIVE_SPEED)
    (d / "lodo-other_drive").mkdir()  # a model for a drive not evaluated: not used, not loaded
    return d


PER_DRIVE_SPEED = 8.0


def test_model_per_drive_speed_uses_the_drives_own_model(sim_drive, const_model, per_drive_dir):
    p = evaluate("speed", str(sim_drive), "--model", str(const_model), "--model-per-drive", str(per_drive_dir), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    want = str(per_drive_dir / "lodo-sim_short" / "odonet.onnx")
    assert doc["models"]["drives"] == {"sim_short": {"path": want, "source": "per-drive"}}
    assert doc["models"]["default"] == str(const_model) and doc["drives"][0]["model"] == want
    assert "sim_short: model" in p.stderr and "per-drive" in p.stderr
    # the raw error is the reference's distance from 8 m/s (the per-drive model), not from 5 m/s
    drive = load_drive(sim_drive)
    t = drive.imu.t_s
    v = drive.speed_ref.at(t[t >= t[0] + 1.0])
    rmse = lambda c: math.sqrt(np.nanmean((v - c) ** 2))  # noqa: E731
    assert doc["drives"][0]["raw"]["rmse"] == pytest.approx(rmse(PER_DRIVE_SPEED), rel=0.03)
    assert abs(rmse(PER_DRIVE_SPEED) - rmse(CONST_SPEED)) > 0.5  # the test tells the two apart


def test_model_per_drive_outages_and_fallback(sim_drive, const_model, per_drive_dir, tmp_path):
    # another prefix: no model for sim_short there -> the default model, said in the output
    p = evaluate("outages", str(sim_drive), "--outage-s", "15", "--period-s", "40", "--offsets-s", "20",
                 "--modes", "pseudo_odo", "--model", str(const_model), "--model-per-drive", str(per_drive_dir),
                 "--model-prefix", "loo-")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert f"default {const_model} on sim_short" in p.stdout and "per-drive" in p.stdout
    assert "default: no loo-sim_short" in p.stderr
    raw_cfg = tmp_path / "raw.yaml"  # no post-filter: the network's speed is the constant itself
    raw_cfg.write_text("speed:\n  postfilter: none\n")
    p = evaluate("outages", str(sim_drive), "--outage-s", "15", "--period-s", "40", "--offsets-s", "20",
                 "--modes", "pseudo_odo", "--model", str(const_model), "--model-per-drive", str(per_drive_dir), "--json",
                 "--diagnose", "--config", str(raw_cfg))  # fmt: skip
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    # the diagnosis: the 8 m/s network's error in each outage is known from the truth
    drive = load_drive(sim_drive)
    assert len(doc["diagnosis"]) == len(doc["modes"]["pseudo_odo"]["outages"]) >= 1
    for row in doc["diagnosis"]:
        t = np.arange(row["start_s"], row["start_s"] + 15.0, 0.02)
        want = float(np.nanmean(PER_DRIVE_SPEED - drive.speed_ref.at(t)))
        assert row["net_bias_mps"] == pytest.approx(want, abs=0.1) and row["net_int_m"] == pytest.approx(15.0 * want, abs=1.5)
        assert math.isfinite(row["scale_in"]) and math.isfinite(row["offset_in_mps"]) and row["bus_bias_mps"] is not None
    want = str(per_drive_dir / "lodo-sim_short" / "odonet.onnx")
    assert doc["drives"][0]["model"] == want and doc["models"]["drives"]["sim_short"]["source"] == "per-drive"
    assert set(doc["modes"]) == {"pseudo_odo"} and doc["modes"]["pseudo_odo"]["rms_max_h_err_m"] is not None


def test_model_per_drive_bad_folder_and_bad_model(sim_drive, const_model, tmp_path):
    _assert_one_line_error(evaluate("speed", str(sim_drive), "--model-per-drive", str(tmp_path / "nope")), "--model-per-drive", "not a directory")
    (tmp_path / "lodo-sim_short").mkdir()
    (tmp_path / "lodo-sim_short" / "odonet.onnx").write_bytes(b"not onnx")
    p = evaluate("outages", str(sim_drive), "--model", str(const_model), "--model-per-drive", str(tmp_path))
    _assert_one_line_error(p, "lodo-sim_short")


def test_per_drive_models_choice(tmp_path):
    from odonetlab.evaluation.runner import per_drive_models

    (tmp_path / "lodo-a").mkdir()
    (tmp_path / "lodo-a" / "odonet.onnx").write_bytes(b"x")
    (tmp_path / "lodo-b").mkdir()  # folder without the model: default
    got = per_drive_models(["a", "b", "c"], tmp_path, Path("dflt.onnx"))
    assert got == {"a": (tmp_path / "lodo-a" / "odonet.onnx", "per-drive"), "b": (Path("dflt.onnx"), "default"),
                   "c": (Path("dflt.onnx"), "default")}  # fmt: skip
    assert per_drive_models(["a"], tmp_path, Path("d.onnx"), prefix="x-") == {"a": (Path("d.onnx"), "default")}


def test_pool_gives_the_figures_of_the_matching_drives_alone(sim_drive, const_model, tmp_path):
    """``--pool``: the figures pooled over the drives matching the names (here one of two copies
    with a part of its reference removed, so the two differ) equal that drive's own; a pattern
    matching no drive is refused before any replay."""
    other = tmp_path / "sim_other"
    shutil.copytree(sim_drive, other)
    ref = other / "speed_ref.csv"
    lines = ref.read_text().splitlines()
    ref.write_text("\n".join(lines[: len(lines) // 2]) + "\n")
    p = evaluate("speed", str(sim_drive), str(other), "--model", str(const_model), "--json", "--pool", "sim_o*")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    mine = next(d for d in doc["drives"] if d["name"] == "sim_other")
    assert doc["pooled"]["drives"] == ["sim_other"] and doc["pooled"]["patterns"] == ["sim_o*"]
    assert doc["pooled"]["raw"] == mine["raw"] and doc["pooled"]["bus_after_first_min"] == mine["bus_after_first_min"]
    assert doc["overall"]["raw"] != mine["raw"]
    p = evaluate("speed", str(sim_drive), "--model", str(const_model), "--pool", "kitti_*")
    _assert_one_line_error(p, "--pool 'kitti_*' matches none of the 1 drive(s)")
    assert "replaying" not in p.stderr
