"""The sensor-to-vehicle rotation ``C_bv``: given, restored, or found from nothing, then refined.

- given (``mounting.euler_deg`` or the installer's words in ``mounting.axes``, a prior that is
  checked against the rotation found), restored from the saved state, or set by
  :meth:`Navigator.set_mounting`;
- from nothing (status none, nothing saved): the forward axis is the direction of the GNSS-aided
  velocity in the body while driving straight (:class:`odonetd.nav.mount_search.ForwardAxisSearch`),
  the down axis from the level; status coarse once found. NHC and the odometers wait for it (when
  the fixes stop, the search concludes with what it has where that is good enough for coarse);
- online: pitch and yaw of the mounting are filter states (``ekf.MOUNT``) observed through NHC and
  the odometers; the status is fine once their stds are below ``mounting.fine_below_deg``.
"""

from __future__ import annotations

import math

import numpy as np

from odonetd.nav import alignment, ekf
from odonetd.nav.config import NavConfig
from odonetd.nav.mount_search import ForwardAxisSearch, FoundMounting, axes_to_dcm
from odonetd.nav.persisted import PersistedNavState
from odonetd.nav.rotation import euler_to_dcm
from odonetd.nav.solution import MountingStatus

Array = np.ndarray
DEG = math.pi / 180.0


class MountingEstimation:
    """The mounting of :class:`odonetd.nav.navigator.Navigator`: its source, status and search (a mixin)."""

    def _init_mounting(self, cfg: NavConfig, initial: PersistedNavState | None) -> None:
        m = cfg.mounting
        self._C_bv = axes_to_dcm(m.axes) if m.axes else euler_to_dcm(np.radians(m.euler_deg))
        self._C_bv_prior = self._C_bv.copy() if m.axes else None  # checked against the rotation found
        self._mount_src_status: MountingStatus = m.status
        self._mount_sd0 = tuple(float(v) * DEG for v in m.sd_deg) if min(m.sd_deg) > 0.0 else None
        if initial is not None:
            self._C_bv = euler_to_dcm(np.array(initial.mounting_euler_rad))
            self._mount_src_status = initial.mounting_status
            self._mount_sd0 = tuple(max(s, 1e-4) for s in initial.mounting_sd_rad)
        # the mounting from nothing (odonetd.nav.mount_search): while it runs, NHC and the odometers wait
        self._search: ForwardAxisSearch | None = None
        self._in_motion: alignment.InMotionAligner | None = None
        self._vm_pairs: list[tuple[Array, Array]] = []  # (INS, GNSS) horizontal velocity while coasting to the heading
        self._vm_last: float | None = None  # the previous velocity-matching heading estimate
        self._mount_found = False

    def _mount_init_sd(self) -> tuple[float, float]:
        if self._mount_sd0 is not None:
            return self._mount_sd0
        m = self.cfg.mounting
        s = {"none": m.init_sd_none_deg, "coarse": m.init_sd_coarse_deg, "fine": m.init_sd_fine_deg}[self._mount_src_status]
        return (s * DEG, s * DEG)

    def _mounting_status(self, sd: Array) -> MountingStatus:
        m = self.cfg.mounting
        if self._search is not None:
            return "none"
        if not m.online:
            return self._mount_src_status
        worst = max(sd[ekf.MOUNT_PITCH], sd[ekf.MOUNT_YAW])
        if worst < m.fine_below_deg * DEG:
            return "fine"
        if worst < m.coarse_below_deg * DEG or self._mount_found:
            return "coarse"
        return "none"

    def _start_search(self) -> None:
        m, c = self.cfg.mounting, self.cfg.init
        self._search = ForwardAxisSearch(m.search_min_speed_mps, m.search_max_turn_deg_per_s * DEG, m.search_time_s,
                                         m.search_max_spread_deg * DEG)  # fmt: skip
        self._in_motion = alignment.InMotionAligner(c.in_motion_dv_mps, c.in_motion_window_s)
        self._vm_pairs.clear()
        self._vm_last = None

    def _search_step(self) -> None:
        """GNSS-aided, mounting unknown: one epoch of the forward-axis search (after a fix is used)."""
        st = self._state
        turn = float(self._C_bn[2] @ self._omega_corr)  # rate about the local vertical
        found = self._search.add(st.t_s, st.v_n, self._C_bn, turn)
        if found is not None:
            self._search_found(found)

    def _search_at_gnss_loss(self) -> None:
        """The fixes have stopped (dead reckoning) with the mounting still searched: the search
        concludes with the epochs it has if they span ``mounting.search_min_time_at_loss_s`` and pass
        the search's checks, with their own std (the directions' spread over root n) within
        ``mounting.coarse_below_deg`` (the heading's std adds to it, as when the search concludes by
        itself), so that NHC and the odometers can work in the outage instead of waiting for the fixes."""
        m = self.cfg.mounting
        if m.search_min_time_at_loss_s <= 0.0:
            return
        found = self._search.conclude(m.search_min_time_at_loss_s)
        if found is not None and max(found.sd_rad) < m.coarse_below_deg * DEG:
            self._health.count("mounting_found_at_gnss_loss")
            self._search_found(found)

    def _found_sd(self, found: FoundMounting) -> tuple[float, float]:
        """Pitch and yaw std of a rotation found: the velocity direction is taken in the body through
        ``C_bn``, so its pitch and heading errors are the mounting's too."""
        P = self._ekf.P
        return (math.hypot(found.sd_rad[0], math.sqrt(max(P[ekf.PHI_E, ekf.PHI_E], 0.0))),
                math.hypot(found.sd_rad[1], math.sqrt(max(P[ekf.HEADING, ekf.HEADING], 0.0))))  # fmt: skip

    def _search_found(self, found: FoundMounting) -> None:
        sd = self._found_sd(found)
        prior = self._C_bv_prior
        if prior is not None:
            ang = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(found.C_bv @ prior.T)) - 1.0) / 2.0))))
            if ang > self.cfg.mounting.prior_tolerance_deg:
                self._health.count("mounting_prior_disagrees")
        self._health.count("mounting_found")
        self.set_mounting(found.C_bv, "coarse", sd)
        self._mount_found = True
        self._milestone("mounting_coarse")
