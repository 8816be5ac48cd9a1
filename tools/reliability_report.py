"""ONE command for the README's reliability table: runs the fault scenarios and prints Markdown.

    .venv/bin/python tools/reliability_report.py                  # about 3 minutes
    .venv/bin/python tools/reliability_report.py --power-cuts 50 --fuzz 2000 --out build/reliability/report.md

What runs (the same harnesses as tests/reliability/, :mod:`faults`):

- serial faults: ``odonetd run`` on two fault proxies, each class on both ports for 2.5 s;
- CAN faults: the daemon's output on a CAN environment that refuses (ENOBUFS), goes down, goes
  away, goes bus-off;
- sensor faults: through the processing core, against the simulator's truth;
- power cuts: SIGKILL at random moments while recording (``--power-cuts``, default 20);
- fuzzing: random and mutated inputs to the IMU decoder, the UBX path and the config loader
  (``--fuzz`` inputs each, default 1000), plus the corpus in tests/reliability/corpus/;
- a host stall: ``odonetd run`` stopped with SIGSTOP for 2 s under real-time input
  (:mod:`faults.host_stall`);
- hostile values through the whole core on a real drive (:mod:`faults.core_fuzz`, the shipped
  model; only where ../shared/data/drives/gnssimu_drive0708a is there);
- the last soak (``tools/soak.py``) from its JSON file, when there is one.

Each row says what was tried (fault, rate or count, duration) and what happened (counted,
flagged, recovered in, crashes). Exit status 0 (the table is the product, failures are in it).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

SOAK_JSON = REPO / "build" / "reliability" / "soak.json"


def _s(x, fmt="{:.1f} s", none="-"):
    return none if x is None else fmt.format(x)


def serial_rows(work, model, records, log):
    from odonetlab.faults.serial_scenario import run_session

    s = run_session(work / "serial", model, records, log=log)
    rows = []
    for r in s.faults:
        flags = []
        if r.input_errors_rise:
            flags.append(f"status input_errors +{r.input_errors_rise}")
        if r.not_available:
            flags.append(f"{r.not_available} frames 'not available'")
        if r.stale_seen:
            flags.append("IMU/GNSS stale")
        if r.degraded:
            flags.append(f"{r.degraded} degraded")
        counted = ", ".join(f"{k} {v}" for k, v in sorted(r.counts.items()) if k in r.fault.counters and v)
        rows.append((f"serial: {r.fault.name}", f"{r.fault.what}, IMU + GNSS ports", "2.5 s",
                     f"{counted or 'nothing counted'}; speed frames {r.frames_hz:.0f} Hz; flagged: "
                     f"{'; '.join(flags) or 'no'}; recovered in {_s(r.recovered_s)}"))
    rows.append(("serial: whole session", "the six classes above in turn", f"{14 + 6 * len(s.faults):.0f} s",
                 f"daemon exit {s.exit_status} on SIGTERM after {_s(s.stop_s, '{:.2f} s')}; crashes "
                 f"{0 if s.exit_status == 0 and 'Traceback' not in s.daemon_log else 1}"))
    return rows


def can_rows(work, model, records, log):
    from odonetlab.faults.can_scenario import run_can_session

    s = run_can_session(work / "can", model, records, log=log)
    what = {"full": "transmit queue full (ENOBUFS)", "down": "interface down (ENETDOWN)",
            "gone": "adapter unplugged and back (ENODEV)", "bus-off": "bus-off (error frames, no transmission)"}
    rows = []
    for p in s.phases:
        if p.mode == "up":
            continue
        counted = ", ".join(f"{k} {v}" for k, v in sorted(p.counts.items()) if k.startswith("can.") and v)
        rows.append((f"CAN: {p.mode}", what[p.mode], f"{p.t1 - p.t0:.1f} s",
                     f"{counted}; queue <= {p.queue_max} (max {s.queue_max_cfg}); frames resume after "
                     f"{_s(p.resume_s, '{:.2f} s')}"))
    rows.append(("CAN: whole session", "the four faults above in turn", f"{sum(p.t1 - p.t0 for p in s.phases):.0f} s",
                 f"{s.frames_rx} frames out, {s.decode_errors} DBC / {s.e2e_errors} E2E errors, event loop gap <= "
                 f"{1000 * s.loop_max_gap_s:.0f} ms; exceptions {s.exceptions}"))
    return rows


def sensor_rows(work, model, log):
    from odonetlab.faults.inputs import box_config
    from odonetlab.faults.sensor_faults import faults_table, run_clean, run_fault

    from odonetd.config import config_from_mapping

    cfg = config_from_mapping(box_config(*model))
    clean = run_clean(cfg, work / "clean")
    rows = []
    for f in faults_table():
        log(f"sensor fault {f.name}")
        o = run_fault(cfg, f, work / f.name.replace(" ", "_").replace(">", ""), clean)
        rows.append((f"sensor: {f.name}", f.what, f"{f.t1 - f.t0:.1f} s",
                     f"caught {o.caught} ({', '.join(f.counters)}); flagged {100 * o.flagged:.0f} % of frames; "
                     f"position error <= {o.pos_err_max_m:.2f} m; frames valid+not degraded but > 0.5 m/s off: "
                     f"{o.silent_frames}; nav restarts {o.nav_restarts}; recovered in {_s(o.recovered_s)}"))
    return rows


def power_rows(work, model, records, cycles, log):
    from odonetlab.faults.power_cut import run_power_cuts

    r = run_power_cuts(work / "power", model, records, cycles, log=log)
    return [("power cut", f"SIGKILL at a random moment of a run ({r.kills_before_ready} of them during start-up)",
             f"{r.cycles} cuts, {r.wall_s:.0f} s",
             f"recording always read back ({r.torn_tails} torn last records skipped), worst input lost "
             f"{r.worst_loss_s:.2f} s, state file loadable after every cut; failures {len(r.failures)}")]


def fuzz_rows(n, log):
    from odonetlab.faults.fuzz_targets import config_target, imu_target, ubx_framed, ubx_target

    from firmware_protocol.imu_link import SPEC_EXAMPLES, encode

    rng = random.Random(1)
    frames = b"".join(encode(m) for m in SPEC_EXAMPLES.values()) * 3
    corpus = REPO / "tests" / "reliability" / "corpus"

    def mutate(b: bytes) -> bytes:
        d = bytearray(b)
        for _ in range(rng.randint(0, 8)):
            i = rng.randrange(max(len(d), 1))
            op = rng.random()
            if op < 0.4 and d:
                d[i] ^= 1 << rng.randrange(8)
            elif op < 0.6:
                del d[i : i + rng.randint(1, 40)]
            elif op < 0.8:
                d[i:i] = rng.randbytes(rng.randint(1, 30))
            else:
                d[i:i] = d[i : i + rng.randint(1, 60)]
        return bytes([rng.randrange(256)]) + bytes(d)

    tmp = Path(tempfile.mkdtemp(prefix="odonetd-fuzz-"))
    targets = {
        "IMU frame decoder": (imu_target, lambda: mutate(frames) if rng.random() < 0.7 else rng.randbytes(rng.randint(0, 2000)), "imu"),
        "UBX path (UbxStream + UbxFixAssembler)": (
            ubx_target, lambda: (bytes([rng.randrange(256)]) + ubx_framed(rng.randbytes(rng.randint(1, 600))))
            if rng.random() < 0.7 else rng.randbytes(rng.randint(0, 2000)), "ubx"),
        "config loader (load_config)": (lambda b: config_target(b, tmp), lambda: _random_yaml(rng), "config"),
    }
    rows = []
    for name, (fn, gen, kind) in targets.items():
        t0 = time.monotonic()
        uncaught: list[str] = []
        for _ in range(n):
            data = gen()
            try:
                fn(data)
            except Exception as exc:
                uncaught.append(type(exc).__name__)
        files = sorted((corpus / kind).glob("*")) if (corpus / kind).is_dir() else []
        failed_corpus = []
        for f in files:
            try:
                fn(f.read_bytes())
            except Exception as exc:
                failed_corpus.append(f"{f.name} ({type(exc).__name__})")
        log(f"fuzz {name}: {n} inputs")
        rows.append((f"fuzz: {name}", f"{n} random/mutated inputs + {len(files)} corpus files",
                     f"{time.monotonic() - t0:.0f} s",
                     f"uncaught exceptions {len(uncaught)}{' (' + ', '.join(sorted(set(uncaught))) + ')' if uncaught else ''}; "
                     f"corpus failures: {', '.join(failed_corpus) or 'none'}"))
    return rows


def _random_yaml(rng: random.Random) -> bytes:
    import yaml

    from odonetd.config import Config
    from odonetd.params import describe

    keys = [r[0].split(".") for r in describe(Config)]
    vals = [None, True, 0, -1, 2**70, 1e400, float("nan"), "x", "", [1, 2], {"a": 1}, "/dev/null", 3.5, "1e9"]
    doc: dict = {}
    for _ in range(rng.randint(0, 6)):
        path = list(rng.choice(keys))
        if rng.random() < 0.1:
            path[-1] = rng.choice(["bogus", "x y", "\u00e9"])
        node = doc
        for k in path[:-1]:
            node = node.setdefault(k, {}) if isinstance(node.get(k, {}), dict) else node
        node[path[-1]] = rng.choice(vals)
    text = yaml.safe_dump(doc)
    if rng.random() < 0.3 and text:
        i = rng.randrange(len(text))
        text = text[:i] + rng.choice(["[", "{", ":", "&a", "*a", "!!", "\t", "'"]) + text[i:]
    return text.encode()


def soak_rows(path: Path):
    if not path.is_file():
        return [("soak", "not run yet (tools/soak.py)", "-", "-")]
    r = json.loads(path.read_text())
    return [("soak", "real-time input on ptys, virtual CAN, recorder on, systemd watchdog "
                     f"(WATCHDOG_USEC {r['watchdog_usec']})", f"{r['minutes']:g} min ({r.get('finished_at', '?')})",
             f"{'PASS' if r['ok'] else 'FAIL'}: RSS {r['rss_mib_after_1min']} -> {r['rss_mib_end']} MiB "
             f"(growth {r['rss_growth_mib']} MiB, bound {r['rss_growth_bound_mib']}); speed frames "
             f"{min(r['speed_rate_per_min_hz'], default=0):.2f}-{max(r['speed_rate_per_min_hz'], default=0):.2f} Hz per minute "
             f"(drift {100 * r['rate_drift']:.2f} %, bound {100 * r['rate_drift_bound']:g} %"
             + (f"; RSS slope {r['rss_slope_mib_per_h']} MiB/h, rate trend {r['rate_trend_hz_per_h']} Hz/h"
                if "rss_slope_mib_per_h" in r else "") + "); watchdog misses "
             f"{r['watchdog_misses']} (largest gap {r['watchdog_max_gap_s']} s); CPU {r['cpu_pct_mean']} % mean; "
             f"input errors {r.get('input_errors')}")]


def stall_rows(work, model, records, log):
    from odonetlab.faults.host_stall import run_host_stall

    log("host stall: SIGSTOP for 2 s")
    r = run_host_stall(work / "stall", model, records, stall_s=2.0)
    c = r.counters
    lost = r.lost_bytes()
    return [("host stall", "odonetd run stopped (SIGSTOP) for 2 s under real-time input, then SIGCONT", "2 s",
             f"time.host_stalls {c.get('time.host_stalls', 0)}, time.fw_resets {c.get('time.fw_resets', 0)}, "
             f"nav restarts {r.metrics.get('nav_restarts')}, time.pps_paired_by_fit {c.get('time.pps_paired_by_fit', 0)}; "
             f"recorded input lost {lost['imu']} + {lost['gnss']} bytes (IMU + GNSS); "
             f"replay exit {r.replay_rc}; daemon exit {r.exit_status} on SIGTERM")]


def core_fuzz_rows(log):
    from odonetlab.faults.core_fuzz import GNSS_FAULTS, IMU_FAULTS, run_core_fuzz

    drive = REPO.parent / "shared" / "data" / "drives" / "gnssimu_drive0708a"
    if not (drive / "imu.csv").is_file():
        return [("fuzz: whole core", f"not run ({drive} is not here)", "-", "-")]
    from odonetd.config import config_from_mapping
    from odonetd.core import load_model

    cfg = config_from_mapping({"nav": {"imu": {"sample_convention": "average"}}})
    model = load_model(cfg)
    rows = []
    for kinds, gap in ((list(GNSS_FAULTS), 6.0), (list(IMU_FAULTS), 12.0)):
        log(f"core fuzz: {len(kinds)} windows on {drive.name}")
        rep = run_core_fuzz(drive, cfg, model, kinds=kinds, gap_s=gap, horizon_s=gap)
        for w in rep.windows:
            taken = f"fixes {w.fixes_offered}, the filter took {w.fixes_taken}; " if w.fixes_offered else ""
            counted = ", ".join(f"{k} {v}" for k, v in sorted(w.counters.items()))
            rows.append((f"fuzz: {w.name}", f"well-formed input with that value, {drive.name}", f"{w.t1 - w.t0:.0f} s",
                         f"{taken}{counted or 'nothing counted'}; speed frames {w.speed_frames}; valid+not degraded "
                         f"> 0.5 m/s off {w.silent_wrong} (clean run {w.clean_silent_wrong}); bus speed back in "
                         f"{_s(w.recovery_s)}; exceptions {rep.exceptions} in {rep.inputs} inputs"))
    return rows


def markdown(rows) -> str:
    out = ["| fault | what was tried | duration | what happened |", "| --- | --- | --- | --- |"]
    for r in rows:
        out.append("| " + " | ".join(str(c).replace("|", "/") for c in r) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Run the fault scenarios and print the README's reliability table.")
    ap.add_argument("--power-cuts", type=int, default=20)
    ap.add_argument("--fuzz", type=int, default=1000, help="random inputs per fuzz target")
    ap.add_argument("--soak-json", type=Path, default=SOAK_JSON)
    ap.add_argument("--only", nargs="*", choices=["serial", "can", "sensor", "power", "stall", "fuzz", "corefuzz", "soak"])
    ap.add_argument("--out", type=Path, help="also write the Markdown here")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    log = (lambda *_: None) if a.quiet else (lambda m: print(f"# {m}", file=sys.stderr, flush=True))
    import logging

    logging.basicConfig(level=logging.ERROR)
    from odonetlab.faults import inputs as fi
    from odonetlab.faults.model import standin_model

    work = Path(tempfile.mkdtemp(prefix="odonetd-reliability-"))
    t0 = time.monotonic()
    model = standin_model(work / "model")
    drive, _ = fi.simulate_drive(work / "drive")
    records = fi.records_of(drive)
    only = set(a.only or ["serial", "can", "sensor", "power", "stall", "fuzz", "corefuzz", "soak"])
    rows = []
    if "serial" in only:
        rows += serial_rows(work, model, records, log)
    if "can" in only:
        rows += can_rows(work, model, records, log)
    if "sensor" in only:
        rows += sensor_rows(work / "sensor", model, log)
    if "power" in only:
        rows += power_rows(work, model, records, a.power_cuts, log)
    if "stall" in only:
        rows += stall_rows(work, model, records, log)
    if "fuzz" in only:
        rows += fuzz_rows(a.fuzz, log)
    if "corefuzz" in only:
        rows += core_fuzz_rows(log)
    if "soak" in only:
        rows += soak_rows(a.soak_json)
    text = (markdown(rows) + f"\n\nProduced by `tools/reliability_report.py` in {time.monotonic() - t0:.0f} s "
            f"({time.strftime('%Y-%m-%d')}; simulated drive, stand-in model).")
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
