"""odonetlab.studies.network_phase: the network's runs shifted by p samples, and put back."""

from __future__ import annotations

import numpy as np

from odonetd.speed.config import SpeedConfig
from odonetd.speed.pseudo_odometer import PseudoOdometer
from odonetlab.studies.network_phase import network_phase


class _Const:
    def predict(self, window: np.ndarray) -> float:
        return 3.0


def _runs(po: PseudoOdometer, n: int, t0: float = 0.0) -> list[int]:
    f = np.array([0.0, 0.0, -9.8])
    return [k for k in range(n) if po.push(t0 + k * 0.02, np.zeros(3), f) is not None]


def test_the_phase_shifts_every_run_and_is_undone_after():
    cfg = SpeedConfig()
    L, s = cfg.model.window, cfg.network_stride
    assert _runs(PseudoOdometer(_Const(), cfg), L + 3 * s) == [L - 1 + s * k for k in range(4)]
    with network_phase(2):
        po = PseudoOdometer(_Const(), cfg)
        assert _runs(po, L + 3 * s) == [L - 1 + 2 + s * k for k in range(3)]
        po.reset()  # a restart of the window: shifted again
        assert _runs(po, L + 3 * s, t0=100.0) == [L - 1 + 2 + s * k for k in range(3)]
    assert _runs(PseudoOdometer(_Const(), cfg), L + 3 * s) == [L - 1 + s * k for k in range(4)]
