"""The mimic GNSS outages of the paper (sec. IV.E): GNSS removed for ``outage_s`` every ``period_s``.

One *sequence* per offset (the paper's Seq. 1-3): outage ``k`` of the sequence with offset ``o``
covers ``[t_first_fix + o + k * period_s, t_first_fix + o + k * period_s + outage_s)``, for
``k = 0, 1, ...`` while the outage ends no later than the drive does (``end <= t_end_s``); an outage
that would run past the end of the drive is not used (its error could not be measured to its end).

Times are on the drive's own time base (the ``t`` column of its files). The drive's first fix is the
first GNSS fix with a finite position inside the IMU's time span; its end is the last instant
covered by both the IMU and the GNSS (:attr:`odonetd.data.drive.Drive.t_span_s`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from odonetd.data.drive import Drive, DriveError


@dataclass(frozen=True)
class Outage:
    """One GNSS outage ``[start_s, end_s)`` of sequence ``sequence`` (1-based), ``index`` within it (0-based)."""

    sequence: int
    index: int
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def contains(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        return (t >= self.start_s) & (t < self.end_s)


def check_schedule_args(outage_s: float, period_s: float, offsets_s: Sequence[float]) -> None:
    """Refuse a schedule that cannot mean what it says (ValueError naming the argument)."""
    if not np.isfinite(outage_s) or outage_s <= 0:
        raise ValueError(f"--outage-s {outage_s!r}: must be a positive number of seconds")
    if not np.isfinite(period_s) or period_s < outage_s:
        raise ValueError(f"--period-s {period_s!r}: must be at least the outage duration {outage_s!r} s (outages would overlap)")
    if not offsets_s:
        raise ValueError("--offsets-s: need at least one offset")
    for o in offsets_s:
        if not np.isfinite(o) or o < 0:
            raise ValueError(f"--offsets-s: offset {o!r} must be a non-negative number of seconds")


def outage_schedule(
    first_fix_s: float, end_s: float, outage_s: float, period_s: float, offsets_s: Iterable[float]
) -> list[Outage]:
    """All outages of all sequences (sequence ``i + 1`` for ``offsets_s[i]``), in sequence then time order."""
    offsets = [float(o) for o in offsets_s]
    check_schedule_args(outage_s, period_s, offsets)
    out: list[Outage] = []
    for seq, off in enumerate(offsets, start=1):
        k = 0
        while True:
            start = first_fix_s + off + k * period_s
            end = start + outage_s
            if end > end_s + 1e-9:
                break
            out.append(Outage(seq, k, start, end))
            k += 1
    return out


def sequence_outages(outages: Sequence[Outage], sequence: int) -> list[Outage]:
    return [o for o in outages if o.sequence == sequence]


def gnss_keep_mask(t_fix_s: np.ndarray, outages: Sequence[Outage]) -> np.ndarray:
    """True for the fixes that stay in (outside every outage of ``outages``)."""
    t = np.asarray(t_fix_s, dtype=float)
    keep = np.ones(t.shape, dtype=bool)
    for o in outages:
        keep &= ~o.contains(t)
    return keep


def drive_first_fix_s(drive: Drive) -> float:
    """Time of the drive's first GNSS fix with a finite position inside the IMU's span."""
    g = drive.gnss
    ok = np.isfinite(g.lat_deg) & np.isfinite(g.lon_deg) & np.isfinite(g.h_m)
    ok &= (g.t_s >= drive.imu.t_s[0]) & (g.t_s <= drive.imu.t_s[-1])
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        raise DriveError(f"{drive.path / 'gnss.csv'}: no fix with a finite position inside the IMU's time span")
    return float(g.t_s[idx[0]])


def drive_outages(drive: Drive, outage_s: float, period_s: float, offsets_s: Iterable[float]) -> list[Outage]:
    """The schedule for ``drive``: from its first fix, ending no later than its end."""
    return outage_schedule(drive_first_fix_s(drive), drive.t_span_s[1], outage_s, period_s, offsets_s)
