"""Configuration of the learned pseudo-odometer: the model contract and the speed processing."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from odonetd.params import param, section
from odonetd.speed.cleaning import CHANNELS, FRAME, SAMPLE_RATE_HZ, UNITS, WINDOW_SAMPLES


@dataclass(frozen=True)
class ModelConfig:
    """What the daemon expects of the model; :meth:`OdoNetModel.load` checks the card against it."""

    onnx_path: Path = param(Path("models/odonet.onnx"), doc="the OdoNet network, one self-contained ONNX file", user=True)
    card_path: Path = param(Path("models/odonet.json"), doc="its model card (checked against the fields below)", user=True)
    sample_rate_hz: float = param(SAMPLE_RATE_HZ, lo=1.0, hi=1000.0, unit="Hz", doc="IMU rate the model was trained at")
    window: int = param(WINDOW_SAMPLES, lo=2, hi=1000, unit="samples", doc="window length (the card's `window`)")
    channels: tuple[str, ...] = param(CHANNELS, doc="channel order of one input row")
    units: tuple[str, ...] = param(UNITS, doc="unit of each channel")
    frame: str = param(FRAME, doc="frame the channels are expressed in")
    input_layout: Literal["NTC", "NCT"] = param("NTC", doc="input tensor layout: (batch, time, channel) or (batch, channel, time)")
    input_name: str = param("imu_window", doc="name of the ONNX input")
    output_name: str = param("speed_scaled", doc="name of the ONNX output")
    speed_scale: float = param(30.0, lo=0.1, hi=1000.0, unit="m/s", doc="output * speed_scale = speed")
    intra_op_threads: int = param(1, lo=1, hi=64, doc="onnxruntime threads (1: sequential, no thread pool)")


@dataclass(frozen=True)
class LabelStoreConfig:
    """The on-box store of compensated samples with GNSS-aided labels (for fine-tuning)."""

    enabled: bool = param(False, doc="record samples with labels while the fix is good", user=True)
    directory: Path = param(Path("/var/lib/odonetd/labels"), doc="where the chunk files go", user=True)
    budget_mb: float = param(200.0, lo=0.1, hi=100000.0, unit="MiB", doc="disk budget; the oldest chunks are deleted", user=True)
    chunk_s: float = param(60.0, lo=1.0, hi=3600.0, unit="s", doc="seconds of samples per chunk file")
    dtype: Literal["float16", "float32"] = param("float16", doc="storage type of the six channels")
    max_label_sd_mps: float = param(0.1, lo=0.0, hi=10.0, unit="m/s", doc="keep a sample only if its label's std is below this")


@dataclass(frozen=True)
class WheelLineConfig:
    """The wheel-rotation line in the IMU's spectrum as a speed measurement (odonetd.speed.wheel_line)."""

    enabled: bool = param(True, doc="measure the speed from the wheel-rotation line when GNSS is out")
    window_samples: int = param(200, lo=16, hi=2048, unit="samples", doc="length of one spectrum (4 s at 50 Hz)")
    hop_samples: int = param(25, lo=1, hi=2048, unit="samples", doc="one spectrogram column every this many samples")
    whiten_bins: int = param(15, lo=3, hi=201, unit="bins", doc="running median over frequency taken out of the log power")
    harmonics: tuple[int, ...] = param((1, 2), doc="harmonics of the wheel frequency that are scored")
    min_freq_hz: float = param(0.75, lo=0.0, hi=100.0, unit="Hz", doc="lowest frequency scored")
    max_freq_hz: float = param(24.0, lo=0.1, hi=500.0, unit="Hz", doc="highest frequency scored (below Nyquist)")
    k_hz_per_mps: float = param(
        0.0, lo=0.0, hi=10.0, unit="Hz/(m/s)", doc="wheel frequency per m/s, 1 / (2 pi rolling radius); 0 = learn it with GNSS"
    )
    k_min_hz_per_mps: float = param(0.3, lo=0.01, hi=10.0, unit="Hz/(m/s)", doc="smallest k searched (radius 0.53 m)")
    k_max_hz_per_mps: float = param(1.2, lo=0.01, hi=10.0, unit="Hz/(m/s)", doc="largest k searched (radius 0.13 m)")
    k_step_hz_per_mps: float = param(0.0025, lo=1e-5, hi=1.0, unit="Hz/(m/s)", doc="step of the k search")
    k_learn_s: float = param(30.0, lo=1.0, hi=3600.0, unit="s", doc="GNSS-aided moving time before k is used")
    weight_channels: bool = param(
        True,
        doc="once k is known, weight the six channels by how strongly each carries the line (else their mean)",
    )
    segment_s: float = param(20.0, lo=1.0, hi=120.0, unit="s", doc="columns matched along the speed track at once")
    update_every_s: float = param(2.0, lo=0.02, hi=60.0, unit="s", doc="one measurement at most this often")
    offset_range_mps: float = param(1.5, lo=0.05, hi=10.0, unit="m/s", doc="the track's offset is searched within +-this")
    offset_step_mps: float = param(0.02, lo=0.001, hi=1.0, unit="m/s", doc="step of the offset search")
    drift_range_mps2: float = param(
        0.08, lo=0.0, hi=1.0, unit="m/s^2",
        doc="the track's drift over the segment is searched within +-this (0: none): in an outage the filter's "
        "track drifts"
    )
    drift_step_mps2: float = param(0.01, lo=1e-4, hi=1.0, unit="m/s^2", doc="step of the drift search")
    min_speed_mps: float = param(2.0, lo=0.1, hi=50.0, unit="m/s", doc="columns slower than this are not scored")
    min_moving_fraction: float = param(0.5, lo=0.0, hi=1.0, doc="share of the segment's columns that must be scored")
    min_contrast: float = param(
        0.5, lo=0.0, hi=10.0,
        doc="mean whitened log power at the best candidate above the median: below it the segment holds no line "
        "(tools/wheel_line_report.py shows it per drive)",
    )
    min_margin: float = param(
        0.1, lo=0.0, hi=10.0,
        doc="the best candidate's score above the best one more than ambiguity_mps away (0: off): an ambiguous "
        "segment makes no measurement",
    )
    ambiguity_mps: float = param(0.3, lo=0.0, hi=10.0, unit="m/s", doc="see min_margin")
    confirm_mps: float = param(
        0.2, lo=0.0, hi=10.0, unit="m/s",
        doc="a measurement is made only if the segment before passed too with the track's offset within this (0: "
        "off)",
    )
    sigma_mps: float = param(0.15, lo=0.001, hi=10.0, unit="m/s", doc="std of one measurement")
    use_with_gnss: bool = param(False, doc="also measure while GNSS is used (k is learned then either way)")
    supersedes_network_s: float = param(
        5.0, lo=0.0, hi=600.0, unit="s",
        doc="while the line has made a measurement within this long, the network's speed is not given to the "
        "navigator (its standstill flag still is); 0: both are used",
    )


@dataclass(frozen=True)
class SpeedConfig:
    """Post-processing of the network speed and the pseudo-odometer measurement."""

    model: ModelConfig = section(ModelConfig, doc="the network and its contract")
    apply_mounting_roll: bool = param(
        True, doc="rotate by the full estimated mounting (True) or by its pitch and heading only (the paper)"
    )
    postfilter: Literal["none", "kalman_imu"] = param(
        "kalman_imu",
        doc="speed filter: kalman_imu = Kalman filter driven by the forward specific force, the network "
        "speed correcting it (no delay); none = the network speed as it is",
    )
    kalman_meas_sd_mps: float = param(2.0, lo=0.01, hi=10.0, unit="m/s", doc="kalman_imu: std of one raw network speed")
    kalman_imu_accel_sd: float = param(
        1.0, lo=1e-4, hi=10.0, unit="m/s^2", doc="kalman_imu: white noise on the forward specific force"
    )
    kalman_imu_bias_psd: float = param(
        0.001, lo=1e-8, hi=10.0, unit="m^2/s^5", doc="kalman_imu: random walk of (road slope * g + accel bias)"
    )
    network_stride: int = param(
        5, lo=1, hi=50, unit="samples",
        doc="the network runs on every this-many-th sample once its window is full (1: every sample); the "
        "post-filter still steps on every sample with the IMU. What the network feeds moves slowly (the "
        "post-filter, the navigator's calibration; paper sec. III.C low-passes at 0.1 Hz), so at 10 Hz it costs "
        "a fifth and carries the same. The variances of its speeds (kalman_meas_sd_mps, pseudo_odo_sd_mps, given "
        "for one speed per sample) are divided by the stride: one speed stands for the stride's samples",
    )
    zero_velocity_mps: float = param(0.1, lo=0.0, hi=5.0, unit="m/s", doc="speed below this means standstill")
    pseudo_odo_sd_mps: float = param(
        2.0, lo=0.01, hi=100.0, unit="m/s",
        doc="std of one pseudo-odometer measurement (the network's filtered speed, one per 50 Hz sample, taken as "
        "white noise; divided by sqrt(network_stride) for one every network_stride samples). "
        "The network's errors are correlated over seconds, so this is a few times its RMSE (the paper's 0.3 m/s "
        "was its RMSE on its own data); too large and the filter leans on GNSS alone where fixes drop out",
    )
    max_gap_s: float = param(
        0.1, lo=0.0, hi=10.0, unit="s", doc="a gap between samples longer than this restarts the window and the filter"
    )
    label_store: LabelStoreConfig = section(LabelStoreConfig, doc="on-box recording of labelled samples for fine-tuning")
    wheel_line: WheelLineConfig = section(WheelLineConfig, doc="speed from the wheel-rotation line in the IMU's spectrum")
