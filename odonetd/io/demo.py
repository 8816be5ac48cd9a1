"""``odonetd demo``: the daemon's main job on a drive the project generates itself.

At first run the simulator (:mod:`odonetd.sim`) makes a two-minute drive with a consumer-grade
IMU mounted slightly askew (road vibration with the wheel-rotation line of a real car,
:meth:`odonetd.sim.imu.ImuErrors.with_wheel_line`), RTK GNSS and a 30 s GNSS outage; the drive is converted into a
recording (the bytes the two serial ports would carry, :mod:`odonetd.io.drive_stream`) and
cached (``$XDG_CACHE_HOME/odonetd/``, or a temporary folder). The recording is then replayed
through the real pipeline (:class:`odonetd.core.ProcessingCore` with the shipped OdoNet model)
onto python-can's ``virtual`` bus; a second bus object on the same channel receives the frames,
decodes them (:mod:`firmware_protocol.can_frames`) and prints what went on the bus next to the
true speed of the drive. It ends by itself.
"""

from __future__ import annotations

import os
import tempfile
import time
import uuid
from collections import deque
from pathlib import Path

import numpy as np

from firmware_protocol import can_frames as cf
from odonetd.config import Config, config_from_mapping
from odonetd.core import ProcessingCore, load_model
from odonetd.io.can_output import CanOutput, OutFrame, PythonCanBackend
from odonetd.io.replay import replay_records
from odonetd.recorder import read_recording

DEMO_VERSION = "v4"
MOUNTING_DEG = (0.0, 1.5, 2.0)  # roll, pitch, yaw of the IMU in the vehicle (known to the box: "fine")
IMU_FROM_AXLE_V = (1.2, 0.0, -0.8)
ANTENNA_FROM_IMU_V = (0.3, -0.05, -0.6)
OUTAGE_S = (75.0, 105.0)
SIM_WHEEL_K_HZ_PER_MPS = 0.55  # the simulated car's wheel line, 1 / (2 pi r): the WID car's


def demo_scenario():
    from odonetd.sim import Scenario, accelerate, brake, cruise, stop, turn

    segs = [stop(8.0), accelerate(12.0, 1.5), cruise(10.0), turn(90, radius_m=20.0), accelerate(16.0, 1.5),
            cruise(15.0), brake(8.0, 2.0), turn(-90, radius_m=15.0), accelerate(14.0, 1.5), cruise(20.0),
            brake(0.0, 2.5), stop(5.0)]
    return Scenario("demo", tuple(segs), heading0_rad=0.5)


def demo_config(channel: str) -> Config:
    """The box as installed for the demo drive: its lever arms and mounting are known."""
    wheel = tuple(-x for x in IMU_FROM_AXLE_V)  # IMU to the rear-axle point
    return config_from_mapping({
        "output": {"interface": "virtual", "channel": channel},
        "nav": {
            "imu": {"sample_convention": "average"},  # IMU_SAMPLE is an interval mean (SPEC.md)
            "lever_arms": {"gnss_antenna_v_m": list(ANTENNA_FROM_IMU_V), "wheel_point_v_m": list(wheel)},
            "mounting": {"euler_deg": list(MOUNTING_DEG), "status": "fine"},
        },
        "recorder": {"enabled": False},
    }, source="<demo>")


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    d = Path(base) / "odonetd" / f"demo-{DEMO_VERSION}"
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return d
    except OSError:
        return Path(tempfile.mkdtemp(prefix="odonetd-demo-"))


def ensure_demo_drive(folder: Path | None = None, seed: int = 7) -> tuple[Path, Path]:
    """(drive folder, recording file) of the demo drive, generated when absent."""
    from odonetd.data.drive import load_drive
    from odonetd.io.drive_stream import drive_stream, write_recording
    from odonetd.sim import GnssConfig, ImuErrors, LeverArms, simulate, to_drive_folder

    folder = folder or _cache_dir()
    drive_dir = folder / "drive"
    rec = folder / "demo.orec"
    if rec.is_file() and (drive_dir / "speed_ref.csv").is_file():
        return drive_dir, rec
    res = simulate(
        demo_scenario(),
        ImuErrors.consumer_mems(vibration_accel_rms_mps2=0.15, vibration_gyro_rms_rad_s=0.003,
                               vibration_highpass_hz=1.0).with_wheel_line(SIM_WHEEL_K_HZ_PER_MPS),
        GnssConfig(outages=(OUTAGE_S,)),
        mounting=np.radians(MOUNTING_DEG),
        lever_arms=LeverArms(IMU_FROM_AXLE_V, ANTENNA_FROM_IMU_V),
        seed=seed,
    )
    to_drive_folder(res, drive_dir)
    tmp = rec.with_suffix(".tmp")
    write_recording(drive_stream(load_drive(drive_dir)), tmp)
    os.replace(tmp, rec)
    return drive_dir, rec


def run_demo(scenario: str = "demo", every_s: float = 2.0, realtime: bool = False, out=print) -> int:
    import can

    from odonetd.data.drive import load_drive

    if scenario != "demo":
        raise ValueError(f"unknown demo scenario {scenario!r} (there is one: demo)")
    t_start = time.monotonic()
    drive_dir, rec = ensure_demo_drive()
    drive = load_drive(drive_dir)
    channel = f"odonetd-demo-{uuid.uuid4().hex[:8]}"
    cfg = demo_config(channel)
    model = load_model(cfg)
    core = ProcessingCore(cfg, model)
    output = CanOutput(PythonCanBackend("virtual", channel), health=core.health, max_age_s=1e9)
    listener = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    gps0 = None
    for r in read_recording(rec):
        if r.source == "note":
            import json

            gps0 = json.loads(r.payload)["gps0_s"]
            break
    assert gps0 is not None
    speed_id = cf.frame_ids(cfg.output.can_base_id)["ODONETD_SPEED"]
    status_id = cf.frame_ids(cfg.output.can_base_id)["ODONETD_STATUS"]
    sent: deque[float] = deque()
    rows: list[tuple[float, float, float]] = []  # t, bus speed, truth (valid frames)
    state = {"next": None, "mode": "initialising", "frames": 0, "bad": 0}
    out(f"odonetd demo: a {drive.speed_ref.t_s[-1]:.0f} s simulated drive (GNSS outage {OUTAGE_S[0]:.0f}-"
        f"{OUTAGE_S[1]:.0f} s) replayed through the pipeline onto the virtual CAN bus '{channel}'")
    out(f"{'t [s]':>7} {'true':>6} {'on the bus':>10} {'sd':>6}  flags                    fusion")

    def drain() -> None:
        while True:
            msg = listener.recv(timeout=0)
            if msg is None:
                return
            state["frames"] += 1
            try:
                if msg.arbitration_id == status_id:
                    state["mode"] = cf.decode_status(bytes(msg.data)).fusion_mode.name.lower()
                    continue
                if msg.arbitration_id != speed_id:
                    continue
                f = cf.decode_speed(bytes(msg.data))
            except (ValueError, cf.E2EError):
                state["bad"] += 1
                continue
            # python-can's virtual bus stamps frames with the wall clock on send: pair each
            # received speed frame with the navigation time of the one sent (the bus is FIFO)
            t = sent.popleft() - gps0
            truth = float(drive.speed_ref.at(np.array([t]))[0])
            if f.valid and f.speed_mps is not None and np.isfinite(truth):
                rows.append((t, f.speed_mps, truth))
            if state["next"] is None or not (state["next"] - every_s <= t <= state["next"] + every_s):
                state["next"] = np.ceil(t / every_s) * every_s  # first frame, or the time base moved
            if t + 1e-6 >= state["next"]:
                state["next"] += every_s
                sp = "     n/a" if f.speed_mps is None else f"{f.speed_mps:8.2f}"
                sd = "   n/a" if f.speed_sd_mps is None else f"{f.speed_sd_mps:6.2f}"
                flags = " ".join(n for n, on in (("valid", f.valid), ("zero-v", f.zero_velocity),
                                                  ("gnss", f.gnss_aided), ("degraded", f.degraded)) if on)
                out(f"{t:7.1f} {truth:6.2f} {sp:>10} {sd}  {flags:<24} {state['mode']}")

    def sink(o) -> None:
        if isinstance(o, OutFrame):
            if o.can_id == speed_id:
                sent.append(o.t_s)
            output.submit(o)
            drain()

    try:
        if not output.open():
            raise RuntimeError(f"cannot open the virtual bus: {core.health.states.get('can.bus')}")
        stats = replay_records(core, read_recording(rec), sink, realtime=realtime)
        output.flush()
        drain()
    finally:
        output.close()
        listener.shutdown()
    arr = np.array(rows)
    in_out = (arr[:, 0] >= OUTAGE_S[0]) & (arr[:, 0] < OUTAGE_S[1]) if len(arr) else np.zeros(0, bool)
    rmse = float(np.sqrt(np.mean((arr[:, 1] - arr[:, 2]) ** 2))) if len(arr) else float("nan")
    rmse_out = float(np.sqrt(np.mean((arr[in_out, 1] - arr[in_out, 2]) ** 2))) if in_out.any() else float("nan")
    out(f"{state['frames']} frames received on the bus ({core.health.get('out.speed_frames')} speed frames, "
        f"{len(arr)} valid; {state['bad']} failed their CRC). Speed error against the truth: RMSE {rmse:.2f} m/s "
        f"overall, {rmse_out:.2f} m/s during the GNSS outage. {stats.records} records in "
        f"{time.monotonic() - t_start:.1f} s.")
    wl = core.wheel_line
    if wl is not None:
        k = f"k = {wl.k_hz_per_mps:.3f} Hz per m/s learned with GNSS" if wl.k_known else "k not learned"
        out(f"Wheel-rotation line (simulated at k = {SIM_WHEEL_K_HZ_PER_MPS:.3f}): {k}, "
            f"{wl.counters.measurements} speed measurements while GNSS was out.")
    return 0 if state["bad"] == 0 and len(arr) > 0 else 1
