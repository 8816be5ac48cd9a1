"""Non-holonomic constraint: a land vehicle's wheel point does not move sideways or vertically
(paper eq. 10; Shin 2001, 4.4).

Applied every ``nhc.interval_s`` once the heading and the mounting are known (not while aligning,
not while the forward axis is searched), never at a standstill (ZUPT holds the velocity there);
its NIS feeds the consistency monitor (:mod:`odonetd.nav.integrity`).
"""

from __future__ import annotations

import math

from odonetd.nav import updates
from odonetd.nav.solution import FusionMode


class NhcAiding:
    """The NHC update of :class:`odonetd.nav.navigator.Navigator` (a mixin)."""

    def _init_nhc(self) -> None:
        self._t_last_nhc = -math.inf

    def _nhc_due(self, t: float) -> bool:
        c = self.cfg.nhc
        return (c.enabled and self._mode is not FusionMode.ALIGNING and self._search is None
                and t - self._t_last_nhc >= c.interval_s - 1e-9)  # fmt: skip

    def _nhc_update(self, t: float) -> None:
        self._t_last_nhc = t
        st = self._state
        v_v, Hv = updates.wheel_velocity_v(st.v_n, self._C_bn, self._C_bv, self._omega_corr, self._lever_wheel)
        y, H, r = updates.nhc(v_v, Hv, self.cfg.nhc.sigma_mps)
        self._update("nhc", y, H, r)
        if self._integrity is not None:
            self._integrity.add_nhc(t, self._last_nis)
            self._integrity_check(t)
