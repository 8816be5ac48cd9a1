"""The label store fed by the processing core: how a box collects its own training data (issue 4).

A real drive (wid_trial08, clean RTK) goes through the core as its bytes (firmware frames and UBX,
:func:`odonetd.io.drive_stream.drive_stream`) with a 30 s GNSS outage cut into it, and the core
offers every cleaned sample to a :class:`~odonetd.speed.labels.LabelStore`. What must hold:

- labels are kept only while the filter is GNSS-aided: none inside the outage (after the
  ``core.gnss_aided_within_s`` grace), and their std is within ``max_label_sd_mps``;
- the labels are the vehicle's speed: compared with the drive's ``speed_ref.csv``;
- the stored samples are exactly what the network saw: the window of stored samples ending at
  a sample, run through the model, gives the core's own raw network speed at that sample;
- ``odonetd replay --labels DIR`` does the same from a recording file, and the result is what
  ``tools/odonet_finetune.py`` reads.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from odonetd.core import ProcessingCore, load_model
from odonetd.data.drive import load_drive
from odonetd.io.drive_stream import drive_stream, write_recording
from odonetd.io.replay import replay_records
from odonetd.recorder import Record
from odonetd.speed.labels import LabelStore, load_store

from test_e2e_drives import drive_config

REPO = Path(__file__).resolve().parents[2]
DRIVE = "wid_trial08"
OUTAGE_S = (60.0, 90.0)  # drive time


@pytest.fixture(scope="module")
def drive(drives_dir):
    path = drives_dir / DRIVE
    if not path.is_dir():
        pytest.skip(f"no drive {DRIVE} in {drives_dir}")
    return load_drive(path)


@pytest.fixture(scope="module")
def harvest(drive, shipped_model, tmp_path_factory):
    """The drive with an outage through the core with a float32 label store."""
    cfg = drive_config(drive, shipped_model, f"labels-{uuid.uuid4().hex[:8]}")
    store_dir = tmp_path_factory.mktemp("labels")
    ls = dataclasses.replace(cfg.speed.label_store, enabled=True, directory=store_dir, dtype="float32", chunk_s=20.0)
    store = LabelStore(ls)
    raw_at: dict[float, float] = {}
    core = ProcessingCore(cfg, load_model(cfg), labels=store,
                          on_sample=lambda s: s.pseudo is not None and raw_at.__setitem__(s.t_s, s.pseudo.speed_raw_mps))
    keep = ~((drive.gnss.t_s >= OUTAGE_S[0]) & (drive.gnss.t_s < OUTAGE_S[1]))
    stream = drive_stream(drive, keep_fix=keep)
    gps0 = json.loads(stream[0].data)["gps0_s"]
    replay_records(core, (Record(r.source, r.t_rx, r.data) for r in stream), lambda o: None)
    store.flush()
    return cfg, core, store, load_store(store_dir), raw_at, gps0, stream


def test_labels_are_kept_only_while_gnss_aided(harvest, drive):
    cfg, core, store, data, _, gps0, _ = harvest
    c = store.counters
    print(f"\noffered {c.offered}, kept {c.kept}, skipped (no good fix) {c.skipped_fix}, chunks {c.chunks_written}")
    assert c.write_errors == 0 and c.skipped_bad == 0
    assert len(data) == c.kept and not data.skipped_files
    span = drive.t_span_s[1] - drive.t_span_s[0]
    assert c.offered > 0.9 * 50 * span  # every cleaned sample is offered
    # measured 2026-12-13: 3330 of 6337 (0.53) kept: 127 s of drive less the 30 s outage and the alignment
    assert c.kept > 0.4 * c.offered
    t_drive = data.t_s - gps0
    grace = cfg.core.gnss_aided_within_s + 0.3  # the last fix before the outage, and its latency
    inside = (t_drive > OUTAGE_S[0] + grace) & (t_drive < OUTAGE_S[1])
    assert not inside.any(), f"{inside.sum()} labels kept in the GNSS outage"
    assert np.all(data.label_sd_mps <= cfg.speed.label_store.max_label_sd_mps)


def test_labels_are_the_vehicle_speed(harvest, drive):
    _, _, _, data, _, gps0, _ = harvest
    ref = drive.speed_ref.at(data.t_s - gps0)
    ok = np.isfinite(ref)
    err = data.label_mps[ok] - ref[ok]
    rmse = float(np.sqrt(np.mean(err**2)))
    print(f"\nlabel vs speed_ref: RMSE {rmse:.3f} m/s, median |err| {np.median(np.abs(err)):.3f}, n {ok.sum()}")
    # measured 2026-12-13: RMSE 0.034 m/s, median 0.019 (the bus speed of this drive: 0.06 m/s)
    assert rmse < 0.15


def test_stored_samples_are_what_the_network_saw(harvest):
    cfg, core, _, data, raw_at, _, _ = harvest
    model = core.model
    ends = data.window_ends(cfg.speed.model.window)
    # the windows the core ran the network on (every speed.network_stride-th; none where its window
    # restarted after a gap, while the store's is consecutive)
    ran = np.array([i for i in ends if float(data.t_s[i]) in raw_at])
    assert len(ran) > 0.9 * len(ends) / cfg.speed.network_stride and len(ran) > 200
    for i in ran[np.linspace(0, len(ran) - 1, 200).astype(int)]:
        t = float(data.t_s[i])
        w = data.x[i - cfg.speed.model.window + 1 : i + 1][None].astype(np.float32)
        assert model.predict(w) == pytest.approx(raw_at[t], abs=1e-4), t


def test_replay_cli_harvests_labels_for_finetuning(harvest, tmp_path):
    *_, stream = harvest
    rec = tmp_path / "drive.orec"
    write_recording(stream, rec)
    cfg, *_ = harvest
    cfg_file = tmp_path / "odonetd.yaml"
    import yaml

    from odonetd.params import to_mapping

    cfg_file.write_text(yaml.safe_dump(to_mapping(cfg)))
    cfg_file.chmod(0o600)
    out = tmp_path / "labels"
    r = subprocess.run([sys.executable, "-m", "odonetd", "replay", str(rec), "--config", str(cfg_file), "--labels", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "labels:" in r.stdout, r.stdout
    data = load_store(out)
    _, _, store, ref_data, *_ = harvest
    assert len(data) == store.counters.kept  # the same samples as the in-process core
    assert np.allclose(data.label_mps, ref_data.label_mps, atol=1e-3)
    from odonetlab.training.finetune import split_store

    train, held = split_store(data, 0.25)
    assert len(train) > 500 and len(held) > 100  # enough windows for the fine-tuning's safeguards
