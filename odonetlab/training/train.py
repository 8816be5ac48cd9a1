"""Training OdoNet on cleaned drives (torch, CPU, reproducible from a seed).

Data: :func:`odonetlab.speed.dataset.clean_drive` (the same cleaning the daemon runs), windows of
``ArchSpec.window`` samples (50 = 1 s), the cleaned reference speed at the window's end as label, MSE on speed / 30, Adam,
large batches, early stopping on a validation split made of whole time blocks (no window of the
validation blocks overlaps one used for training: a guard of one window is dropped at each
block edge).

Augmentations, drawn per window and per epoch (paper sec. IV.D: what ruins the model):
- a rotation of the vehicle-frame window: roll about the forward axis uniform in
  ``+-roll_deg`` for most windows and uniform in 0-360 deg (any roll) for a fraction
  ``roll_any_fraction`` of them (so the model tolerates any roll but is best in the levelled
  frame that the cleaning gives it), residual pitch and heading mounting errors uniform in
  ``+-pitch_deg`` / ``+-heading_deg``;
- residual biases: gyro N(0, gyro_bias_sd), accel N(0, accel_bias_sd), constant per window;
- IMU individuality: white noise of a random level (uniform 0..``noise_gyro`` / ``noise_accel``)
  and a random gain ``1 +- vib_gain`` on the within-window variation (vibration level).

Determinism: ``torch.manual_seed``, a numpy Generator from the same seed for batching,
``torch.use_deterministic_algorithms(True)`` and a fixed thread count.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from odonetd.speed.cleaning import SAMPLE_RATE_HZ, WINDOW_SAMPLES
from odonetlab.speed.dataset import CleanedDrive

from .net import ArchSpec, OdoNet, param_count

SPEED_SCALE = 30.0


@dataclass(frozen=True)
class AugSpec:
    roll_deg: float = 5.0  # +-: residual roll about the forward axis of most windows
    roll_any_fraction: float = 0.25  # this fraction of the windows gets ANY roll (uniform 0-360 deg)
    pitch_deg: float = 3.0
    heading_deg: float = 5.0
    gyro_bias_sd: float = 0.003  # rad/s
    accel_bias_sd: float = 0.05  # m/s^2
    noise_gyro: float = 0.005  # rad/s, max white-noise std
    noise_accel: float = 0.05  # m/s^2
    vib_gain: float = 0.2
    enabled: bool = True


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    epochs: int = 40
    batch: int = 512  # the paper's 1024 gives only ~60 steps per epoch on our ~50k windows
    lr: float = 2e-3
    weight_decay: float = 1e-4
    patience: int = 10
    cosine_lr: bool = True  # anneal the learning rate to lr/20 over the epochs (steadier validation)
    threads: int = 1
    val_block_s: float = 10.0
    val_every: int = 5  # every val_every-th block of each drive is validation (when no val set given)
    # Polyak averaging: validate, keep and export an exponential moving average of the weights (and
    # batch-norm statistics), updated after every step with this decay (0 = off, the last step's weights)
    ema_decay: float = 0.0
    arch: ArchSpec = field(default_factory=ArchSpec)
    aug: AugSpec = field(default_factory=AugSpec)

    def __post_init__(self) -> None:
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay {self.ema_decay}: must lie in [0, 1) (0 = no averaging)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["arch"] = self.arch.to_dict()
        return d


@dataclass
class Segment:
    """Windows of one cleaned drive to use: the drive and the window end indices."""

    drive: CleanedDrive
    ends: np.ndarray


@dataclass
class TrainResult:
    model: OdoNet
    history: list[dict]
    best_epoch: int
    best_val_rmse: float
    seconds: float
    config: TrainConfig
    n_train: int
    n_val: int


def block_split(
    drive: CleanedDrive, ends: np.ndarray, block_s: float, every: int, offset: int = 0, window: int = WINDOW_SAMPLES
) -> tuple[np.ndarray, np.ndarray]:
    """Split window ends into (train, val) by time blocks; one window's span is dropped around each val block."""
    t = drive.t_s[ends]
    blk = np.floor((t - drive.t_s[0]) / block_s).astype(int)
    is_val = (blk % every) == (offset % every)
    # guard: drop training windows overlapping a validation window
    guard = window / SAMPLE_RATE_HZ
    vt = t[is_val]
    if vt.size:
        # distance from each training window end to the nearest validation window end
        j = np.clip(np.searchsorted(vt, t), 1, max(vt.size - 1, 1))
        d = np.minimum(np.abs(vt[np.minimum(j, vt.size - 1)] - t), np.abs(vt[j - 1] - t))
        keep_train = (~is_val) & (d > guard)
    else:
        keep_train = ~is_val
    return ends[keep_train], ends[is_val]


def _rot(axis: int, a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    if axis == 0:
        m = [o, z, z, z, c, -s, z, s, c]
    elif axis == 1:
        m = [c, z, s, z, o, z, -s, z, c]
    else:
        m = [c, -s, z, s, c, z, z, z, o]
    return torch.stack(m, dim=-1).reshape(*a.shape, 3, 3)


def augment(x: torch.Tensor, aug: AugSpec, gen: torch.Generator) -> torch.Tensor:
    """Augmented copy of a batch of vehicle-frame windows (B, T, 6)."""
    if not aug.enabled:
        return x
    b = x.shape[0]

    def u(scale_deg: float) -> torch.Tensor:
        return (torch.rand(b, generator=gen) * 2 - 1) * math.radians(scale_deg)

    roll = u(aug.roll_deg)
    if aug.roll_any_fraction > 0:
        anyr = torch.rand(b, generator=gen) < aug.roll_any_fraction
        roll = torch.where(anyr, (torch.rand(b, generator=gen) * 2 - 1) * math.pi, roll)
    R = _rot(2, u(aug.heading_deg)) @ _rot(1, u(aug.pitch_deg)) @ _rot(0, roll)  # (B, 3, 3)
    g, f = x[..., :3], x[..., 3:]
    if aug.vib_gain > 0:
        k = 1 + (torch.rand(b, 1, 1, generator=gen) * 2 - 1) * aug.vib_gain
        g = g.mean(1, keepdim=True) + k * (g - g.mean(1, keepdim=True))
        f = f.mean(1, keepdim=True) + k * (f - f.mean(1, keepdim=True))
    g = g + torch.randn(b, 1, 3, generator=gen) * aug.gyro_bias_sd
    f = f + torch.randn(b, 1, 3, generator=gen) * aug.accel_bias_sd
    if aug.noise_gyro > 0:
        g = g + torch.randn(g.shape, generator=gen) * (torch.rand(b, 1, 1, generator=gen) * aug.noise_gyro)
    if aug.noise_accel > 0:
        f = f + torch.randn(f.shape, generator=gen) * (torch.rand(b, 1, 1, generator=gen) * aug.noise_accel)
    g = g @ R.transpose(1, 2)
    f = f @ R.transpose(1, 2)
    return torch.cat([g, f], dim=-1)


class _Pool:
    """All segments' samples in one tensor, windows gathered by index on demand."""

    def __init__(self, segments: list[Segment], window: int = WINDOW_SAMPLES) -> None:
        xs, starts, labels = [], [], []
        off = 0
        for s in segments:
            if s.ends.size and int(s.ends.min()) < window - 1:  # torch would wrap a negative index round
                raise ValueError(
                    f"{s.drive.name}: a window ends at sample {int(s.ends.min())}, before the {window}-sample window "
                    f"of the network is full (build the segments with length={window})"
                )
            xs.append(s.drive.x)
            starts.append(s.ends + off)
            labels.append(s.drive.speed_label[s.ends])
            off += len(s.drive.x)
        self.x = torch.from_numpy(np.concatenate(xs).astype(np.float32)) if xs else torch.zeros(0, 6)
        self.ends = np.concatenate(starts) if starts else np.zeros(0, dtype=int)
        self.y = torch.from_numpy((np.concatenate(labels) / SPEED_SCALE).astype(np.float32)) if labels else torch.zeros(0)
        self._offs = torch.arange(-window + 1, 1)

    def __len__(self) -> int:
        return len(self.ends)

    def batch(self, sel: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        e = torch.from_numpy(self.ends[sel])
        return self.x[e[:, None] + self._offs[None, :]], self.y[torch.from_numpy(sel)]


class _WeightAverage:
    """Exponential moving average of a model's state (Polyak & Juditsky 1992): ``a <- d a + (1 - d) w``
    after each step, with the decay ramped up as ``min(d, (1 + k) / (10 + k))`` over the first steps
    ``k`` (so the start does not weigh the random initial weights). Integer buffers (batch-norm
    step counts) are copied."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"ema_decay {decay}: must lie in (0, 1)")
        self.decay = decay
        self.steps = 0
        self.state = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def update(self, model: nn.Module) -> None:
        self.steps += 1
        d = min(self.decay, (1 + self.steps) / (10 + self.steps))
        with torch.no_grad():
            for k, v in model.state_dict().items():
                if v.dtype.is_floating_point:
                    self.state[k].mul_(d).add_(v.detach(), alpha=1 - d)
                else:
                    self.state[k].copy_(v)


def predict_pool(model: nn.Module, pool: _Pool, batch: int = 4096) -> np.ndarray:
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(pool), batch):
            xb, _ = pool.batch(np.arange(i, min(i + batch, len(pool))))
            out.append(model(xb).reshape(-1).numpy())
    return np.concatenate(out) * SPEED_SCALE if out else np.zeros(0)


def train(
    train_segments: list[Segment],
    val_segments: list[Segment] | None = None,
    cfg: TrainConfig = TrainConfig(),
    log=print,
    init_state: dict | None = None,
    freeze_features: bool = False,
) -> TrainResult:
    """Train a fresh (or ``init_state``-initialised) OdoNet; returns the best-validation model."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    if val_segments is None:
        tr, va = [], []
        for s in train_segments:
            a, b = block_split(s.drive, s.ends, cfg.val_block_s, cfg.val_every, offset=int(rng.integers(cfg.val_every)),
                               window=cfg.arch.window)
            tr.append(Segment(s.drive, a))
            va.append(Segment(s.drive, b))
        train_segments, val_segments = tr, va
    pool, vpool = _Pool(train_segments, cfg.arch.window), _Pool(val_segments, cfg.arch.window)  # the net's window
    model = OdoNet(cfg.arch)
    with torch.no_grad():
        model.head[-2].bias.fill_(0.1)  # start the ReLU output alive (3 m/s)
    if init_state is not None:
        model.load_state_dict(init_state)
    if freeze_features:  # fine-tuning the fully connected head only
        for p in model.features.parameters():
            p.requires_grad_(False)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr / 20) if cfg.cosine_lr else None
    loss_fn = nn.MSELoss()
    ema = _WeightAverage(model, cfg.ema_decay) if cfg.ema_decay > 0 else None
    best = (math.inf, -1, None)
    history: list[dict] = []
    t0 = time.perf_counter()
    vy = vpool.y.numpy() * SPEED_SCALE
    n = len(pool)
    if n == 0:
        raise ValueError("train: no training windows")
    for epoch in range(cfg.epochs):
        model.train()
        if freeze_features:
            model.features.eval()  # keep the batch-norm statistics of the base model
        perm = rng.permutation(n)
        tot, cnt = 0.0, 0
        for i in range(0, n, cfg.batch):
            sel = perm[i : i + cfg.batch]
            xb, yb = pool.batch(sel)
            xb = augment(xb, cfg.aug, gen)
            opt.zero_grad()
            loss = loss_fn(model(xb).reshape(-1), yb)
            loss.backward()
            opt.step()
            if ema is not None:
                ema.update(model)
            tot += float(loss.detach()) * len(sel)
            cnt += len(sel)
        if sched is not None:
            sched.step()
        train_rmse = math.sqrt(tot / cnt) * SPEED_SCALE
        live = None
        if ema is not None:  # judge (and keep) the averaged weights; training goes on from the live ones
            live = {k: v.clone() for k, v in model.state_dict().items()}
            model.load_state_dict(ema.state)
        if len(vpool):
            vp = predict_pool(model, vpool)
            val_rmse = float(np.sqrt(np.mean((vp - vy) ** 2)))
        else:
            val_rmse = train_rmse
        history.append({"epoch": epoch + 1, "train_rmse": train_rmse, "val_rmse": val_rmse})
        mark = ""
        if val_rmse < best[0] - 1e-6:
            best = (val_rmse, epoch + 1, {k: v.clone() for k, v in model.state_dict().items()})
            mark = " *"
        if live is not None:
            model.load_state_dict(live)
        bar = "#" * int(20 * (epoch + 1) / cfg.epochs)
        log(f"[{bar:<20}] epoch {epoch + 1:3d}/{cfg.epochs} train {train_rmse:.3f} val {val_rmse:.3f} m/s "
            f"({time.perf_counter() - t0:.0f} s){mark}")
        if epoch + 1 - best[1] >= cfg.patience:
            log(f"early stop: no better validation for {cfg.patience} epochs (best {best[0]:.3f} at epoch {best[1]})")
            break
    model.load_state_dict(best[2])
    model.eval()
    log(f"trained {param_count(model)} parameters on {n} windows, validated on {len(vpool)}")
    return TrainResult(model, history, best[1], best[0], time.perf_counter() - t0, cfg, n, len(vpool))


def save_loss_curve(history: list[dict], path, title: str = "OdoNet training") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ep, [h["train_rmse"] for h in history], label="train (augmented, dropout)")
    ax.plot(ep, [h["val_rmse"] for h in history], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("speed RMSE (m/s)")
    ax.set_title(title)
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
