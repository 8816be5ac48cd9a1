"""The OdoNet CNN in torch (training side only; the daemon runs the exported ONNX file).

Input ``(N, T, 6)`` time-major (the daemon's ring window as it is; T = ``ArchSpec.window``, 50
samples = 1 s by default), compensated gyro (rad/s) and specific force (m/s^2) in the vehicle frame.
Inside the graph: fixed per-channel scaling (no statistics learned from data, so the card's units
are the whole contract), transpose to ``(N, 6, T)``, four Conv1d (+ BatchNorm) + ReLU layers each
followed by a max-pool of 2 (T = 50: 50 -> 25 -> 12 -> 6 -> 3),
flatten, dropout 0.2 -> FC -> ReLU -> dropout 0.2 -> FC -> ReLU -> FC -> ReLU = speed / 30.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from odonetd.speed.cleaning import WINDOW_SAMPLES

# input scaling: a typical magnitude per channel (gyro rad/s, accel m/s^2)
INPUT_SCALE = (0.2, 0.2, 0.2, 3.0, 3.0, 3.0)


@dataclass(frozen=True)
class ArchSpec:
    conv_channels: tuple[int, ...] = (16, 32, 32, 32)
    kernels: tuple[int, ...] = (5, 5, 3, 3)
    pools: tuple[int, ...] = (2, 2, 2, 2)
    fc_units: tuple[int, ...] = (64, 32)
    dropout: float = 0.2  # 0.5 (the paper's) until 2026-12-18: it shrank the fit towards the mean speed (docs/studies/model-studies.md, "Dropout")
    batchnorm: bool = True  # after each convolution (folded into it in the exported graph)
    window: int = WINDOW_SAMPLES
    channels: int = 6

    def __post_init__(self) -> None:
        need = math.prod(self.pools)  # each pool halves the time axis; below this the last stage is empty
        if self.window < need:
            raise ValueError(f"window {self.window}: at least {need} samples for pools {list(self.pools)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout {self.dropout}: must lie in [0, 1)")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ArchSpec":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


class OdoNet(nn.Module):
    def __init__(self, spec: ArchSpec = ArchSpec()) -> None:
        super().__init__()
        self.spec = spec
        self.register_buffer("inv_scale", 1.0 / torch.tensor(INPUT_SCALE, dtype=torch.float32))
        layers: list[nn.Module] = []
        c_in, t = spec.channels, spec.window
        for c_out, k, p in zip(spec.conv_channels, spec.kernels, spec.pools):
            layers.append(nn.Conv1d(c_in, c_out, k, padding=k // 2))
            if spec.batchnorm:
                layers.append(nn.BatchNorm1d(c_out))
            layers.append(nn.ReLU())
            if p > 1:
                layers.append(nn.MaxPool1d(p))
                t //= p
            c_in = c_out
        self.features = nn.Sequential(*layers)
        fc: list[nn.Module] = []
        n_in = c_in * t
        for i, units in enumerate(spec.fc_units):
            if i < 2 and spec.dropout > 0:
                fc.append(nn.Dropout(spec.dropout))
            fc += [nn.Linear(n_in, units), nn.ReLU()]
            n_in = units
        fc += [nn.Linear(n_in, 1), nn.ReLU()]
        self.head = nn.Sequential(*fc)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, T, C) -> (N, 1) = speed / 30
        x = (x * self.inv_scale).transpose(1, 2)
        return self.head(torch.flatten(self.features(x), 1))


def param_count(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))
