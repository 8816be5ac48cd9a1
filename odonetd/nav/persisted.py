"""The navigation state worth keeping across restarts, and its checked reading from a file's dict.

The file itself (atomic writes, its directory) is :mod:`odonetd.persist`'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from odonetd.nav.solution import MountingStatus


@dataclass(frozen=True)
class PersistedNavState:
    """What is worth keeping across restarts: biases, mounting, pseudo-odometer calibration."""

    gyro_bias_rad_s: tuple[float, float, float]
    accel_bias_mps2: tuple[float, float, float]
    gyro_bias_sd_rad_s: float
    accel_bias_sd_mps2: float
    mounting_euler_rad: tuple[float, float, float]
    mounting_status: MountingStatus
    mounting_sd_rad: tuple[float, float]
    odo_scale: float
    odo_scale_sd: float
    odo_offset_mps: float
    odo_offset_sd_mps: float
    # the wheel line's k (odonetd.speed.wheel_line; kept by the core, not used by the navigator); 0 = not learned.
    # Optional in the file: a state saved before it existed loads with 0
    wheel_line_k_hz_per_mps: float = 0.0
    # and its weights of gx gy gz ax ay az (sum 1); () = not learned. Optional in the file too
    wheel_line_channel_weights: tuple[float, ...] = ()

    VERSION = 1

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"version": self.VERSION}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            d[k] = list(v) if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: Any, source: str = "<persisted>") -> "PersistedNavState":
        if not isinstance(d, dict):
            raise ValueError(f"{source}: persisted navigation state is not a mapping")
        if d.get("version") != cls.VERSION:
            raise ValueError(f"{source}: field 'version' is {d.get('version')!r}, expected {cls.VERSION}")
        kw: dict[str, Any] = {}
        for k, f in cls.__dataclass_fields__.items():
            if k not in d:
                if f.default is not dataclasses.MISSING:
                    continue
                raise ValueError(f"{source}: field '{k}' is missing")
            v = d[k]
            if k == "mounting_status":
                if v not in ("none", "coarse", "fine"):
                    raise ValueError(f"{source}: field '{k}' is {v!r}, not none/coarse/fine")
                kw[k] = v
                continue
            n = {"gyro_bias_rad_s": 3, "accel_bias_mps2": 3, "mounting_euler_rad": 3, "mounting_sd_rad": 2,
                 "wheel_line_channel_weights": 6}.get(k)  # fmt: skip
            vals = v if n else [v]
            if k == "wheel_line_channel_weights" and isinstance(v, (list, tuple)) and len(v) == 0:
                kw[k] = ()
                continue
            if not isinstance(vals, (list, tuple)) or len(vals) != (n or 1):
                raise ValueError(f"{source}: field '{k}' is {v!r}, expected {n or 1} number(s)")
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise ValueError(f"{source}: field '{k}' is {v!r}, not finite numbers")
            if k.endswith("_sd") or "_sd_" in k or k.startswith("wheel_line_"):
                if any(x < 0 for x in vals):
                    raise ValueError(f"{source}: field '{k}' is {v!r}, it cannot be negative")
            if k == "wheel_line_channel_weights" and sum(vals) <= 0:
                raise ValueError(f"{source}: field '{k}' is {v!r}, its sum must be positive")
            kw[k] = tuple(float(x) for x in vals) if n else float(v)
        return cls(**kw)
