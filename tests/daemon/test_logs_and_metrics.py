"""The candump log (appended across restarts, rotated by size) and the Prometheus textfile.

Real parts: the daemon's own output factory and metrics writer, python-can's log reader for the
candump files, prometheus_client's text parser for the textfile.
"""

from __future__ import annotations

import hashlib
import os
import stat

import can
import pytest

from odonetd.config import config_from_mapping
from odonetd.daemon import Daemon, make_can_output
from odonetd.health import Health
from odonetd.io.can_output import CandumpLogBackend, CanOutput, OutFrame
from odonetd.io.notify import SystemdNotifier
from odonetd.io.prometheus import render

from daemon_helpers import with_model


def _frames(n: int, start: int = 0) -> list[OutFrame]:
    return [OutFrame(1000.0 + 0.02 * i, 0x2A0, (i % 65536).to_bytes(2, "little") + bytes(6), False, "speed")
            for i in range(start, start + n)]


def _session(cfg, frames: list[OutFrame]) -> CanOutput:
    out = make_can_output(cfg, Health())
    assert out.open()
    for f in frames:
        out.submit(f)
    out.flush()
    out.close()
    return out


def _read(path) -> list[int]:
    return [int.from_bytes(m.data[:2], "little") for m in can.LogReader(str(path))]


def test_a_restarted_daemon_appends_to_its_candump_log(tmp_path):
    log = tmp_path / "can.log"
    cfg = config_from_mapping({"output": {"interface": "candump-log", "log_path": str(log)}})
    _session(cfg, _frames(50))
    _session(cfg, _frames(30, start=50))
    assert _read(log) == list(range(80))


def test_the_candump_log_rotates_by_size_and_keeps_the_newest(tmp_path):
    log = tmp_path / "can.log"
    cfg = config_from_mapping({"output": {"interface": "candump-log", "log_path": str(log),
                                          "log_rotate_mb": 2000 / 2**20, "log_keep": 3}})
    out = make_can_output(cfg, Health())
    assert out.open()
    for f in _frames(400):  # about 40 bytes a line: a new file every 50 frames
        out.submit(f)
    out.flush()
    out.close()
    backend = out.backend
    rotated = backend.rotated_files()
    assert backend.rotations >= 6 and len(rotated) == 3, (backend.rotations, rotated)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([p.name for p in rotated] + ["can.log"])
    for p in rotated:
        assert 2000 <= p.stat().st_size <= 2100, p  # rotated at the first frame past the size
    kept = [i for p in rotated + [log] for i in _read(p)]
    assert kept == list(range(400 - len(kept), 400))  # the newest frames, in order, none lost in between
    assert len(kept) >= 150


def test_a_replay_writes_one_file_afresh_each_time(tmp_path):
    """`odonetd replay REC --out can.log` (its backend defaults: no append, no rotation)."""
    log = tmp_path / "out.log"
    for _ in range(2):
        out = CanOutput(CandumpLogBackend(log, "can0"), max_age_s=1e9)
        assert out.open()
        for f in _frames(500):
            out.submit(f)
        out.flush()
        out.close()
    assert _read(log) == list(range(500))


SNAPSHOT = {
    "format": "odonetd-metrics",
    "counters": {"imu.bad_checksum": 3, "can.tx_full": 0, "gnss.ubx.bad_checksum": 12},
    "states": {"can.bus": "up", "time": "synced"},
    "pid": 4242,
    "uptime_s": 12.5,
    "nav_running": True,
    "fusion_mode": "gnss_aided",
    "timing_us": {"p50": 810.0, "p99": 2200.0, "max": None},
    "inputs": {"imu": "open"},
    "recorder": None,
}


def test_the_textfile_parses_as_prometheus_text_with_the_version_and_model_labels():
    parser = pytest.importorskip("prometheus_client.parser")
    import odonetd

    text = render(SNAPSHOT, "ab" * 32)
    samples = {(s.name, tuple(sorted((k, v) for k, v in s.labels.items() if k not in ("version", "model_sha256")))):
               (s.value, s.labels) for fam in parser.text_string_to_metric_families(text) for s in fam.samples}
    for value, labels in samples.values():
        assert labels["version"] == odonetd.__version__ and labels["model_sha256"] == "ab" * 32
    got = {k: v[0] for k, v in samples.items()}
    assert got[("odonetd_counter_total", (("name", "imu.bad_checksum"),))] == 3
    assert got[("odonetd_counter_total", (("name", "gnss.ubx.bad_checksum"),))] == 12
    assert got[("odonetd_state", (("name", "can.bus"), ("state", "up")))] == 1
    assert got[("odonetd_uptime_s", ())] == 12.5 and got[("odonetd_nav_running", ())] == 1
    assert got[("odonetd_fusion_mode", (("value", "gnss_aided"),))] == 1
    assert got[("odonetd_timing_us_p99", ())] == 2200 and ("odonetd_timing_us_max", ()) not in got
    assert got[("odonetd_info", ())] == 1
    assert not any(name.startswith("odonetd_pid") for name, _ in got)  # changes at every restart
    assert "\nodonetd_" in text and not any(ln.split("} ")[-1].count(" ") for ln in text.splitlines()
                                             if ln and not ln.startswith("#"))  # no timestamps


def test_labels_are_escaped():
    parser = pytest.importorskip("prometheus_client.parser")
    text = render({"states": {"odd": 'a "quoted"\\ value\nnext'}}, "x")
    (s,) = [s for fam in parser.text_string_to_metric_families(text) for s in fam.samples if s.name == "odonetd_state"]
    assert s.labels["state"] == 'a "quoted"\\ value\nnext'


def test_the_daemon_writes_the_textfile_beside_its_metrics_when_the_key_is_set(tmp_path, tiny_model):
    parser = pytest.importorskip("prometheus_client.parser")
    prom = tmp_path / "run" / "odonetd.prom"
    prom.parent.mkdir()
    base = {"output": {"interface": "virtual", "channel": "prom"}, "recorder": {"enabled": False},
            "persistence": {"load_at_start": False, "state_file": str(tmp_path / "state.json")},
            "health": {"metrics_file": str(tmp_path / "run" / "metrics.json")}}
    d = Daemon(config_from_mapping(with_model(base, *tiny_model)), notifier=SystemdNotifier(environ={}))
    d.prepare()
    d.write_metrics()
    assert (tmp_path / "run" / "metrics.json").is_file() and not prom.exists()  # not set: not written
    d.output.close()

    base["health"]["prometheus_textfile"] = str(prom)
    d = Daemon(config_from_mapping(with_model(base, *tiny_model)), notifier=SystemdNotifier(environ={}))
    d.prepare()
    d.health.count("imu.bad_checksum", 7)
    old_umask = os.umask(0o077)  # the unit's UMask: node_exporter must still read the file
    try:
        d.write_metrics()
    finally:
        os.umask(old_umask)
    d.output.close()
    assert stat.S_IMODE(prom.stat().st_mode) == 0o644
    assert sorted(p.name for p in prom.parent.iterdir()) == ["metrics.json", "odonetd.prom"]  # no temp file left
    sha = hashlib.sha256(tiny_model[0].read_bytes()).hexdigest()
    samples = [s for fam in parser.text_string_to_metric_families(prom.read_text()) for s in fam.samples]
    assert {s.labels["model_sha256"] for s in samples} == {sha}
    assert any(s.name == "odonetd_counter_total" and s.labels["name"] == "imu.bad_checksum" and s.value == 7
               for s in samples)


def test_a_textfile_that_cannot_be_written_is_counted_not_fatal(tmp_path, tiny_model):
    base = {"output": {"interface": "virtual", "channel": "prom2"}, "recorder": {"enabled": False},
            "persistence": {"load_at_start": False, "state_file": str(tmp_path / "state.json")},
            "health": {"metrics_file": str(tmp_path / "metrics.json"),
                       "prometheus_textfile": str(tmp_path / "missing" / "odonetd.prom")}}
    d = Daemon(config_from_mapping(with_model(base, *tiny_model)), notifier=SystemdNotifier(environ={}))
    d.prepare()
    d.write_metrics()
    d.write_metrics()
    d.output.close()
    assert d.health.get("metrics.prometheus_write_failed") == 2 and (tmp_path / "metrics.json").is_file()
