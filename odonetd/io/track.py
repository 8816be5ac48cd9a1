"""The fused trajectory of a replay: ``odonetd replay REC --track FILE`` (GPX 1.1, or CSV).

:class:`TrackRecorder` is the processing core's ``on_sample`` hook: from the IMU samples after
the filter has aligned (heading known) it keeps one point every ``every_s`` seconds (0: all): the
filter's position of the IMU (latitude, longitude, WGS-84 ellipsoidal height), navigation time
(GPS seconds; UTC through the receiver's leap seconds), the forward speed the CAN speed frame
carries and its std, the course over ground, the fusion mode and the horizontal position std.
A new segment starts where the navigator was not running (a filter restart, a new session in
the recording) or time jumped.

GPX: one ``trk`` with one ``trkseg`` per segment; ``ele`` is the ellipsoidal height (the box has
no geoid model); the speed (m/s) and course (degrees from north) go in Garmin's
TrackPointExtension v2, the usual place for them in GPX 1.1, which has no speed element. CSV:
one row per point with every field.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable
from xml.sax.saxutils import escape, quoteattr

from odonetd import __version__
from odonetd.core import CoreSample
from odonetd.gnss.ubx_fix import DEFAULT_LEAP_S, GPS_EPOCH

GPX_NS = "http://www.topografix.com/GPX/1/1"
TPX_NS = "http://www.garmin.com/xmlschemas/TrackPointExtension/v2"
CSV_FIELDS = ("segment", "t_gps_s", "utc", "lat_deg", "lon_deg", "height_m", "speed_mps", "speed_sd_mps",
              "course_deg", "fusion_mode", "horizontal_sd_m")


@dataclass(frozen=True)
class TrackPoint:
    segment: int
    t_gps_s: float
    utc: _dt.datetime
    lat_deg: float
    lon_deg: float
    height_m: float
    speed_mps: float
    speed_sd_mps: float
    course_deg: float
    fusion_mode: str
    horizontal_sd_m: float


@dataclass
class TrackRecorder:
    """Collects :class:`TrackPoint` s from the core's samples (pass it as ``on_sample``)."""

    every_s: float = 0.2
    max_gap_s: float = 1.0  # a longer step between two solutions starts a new segment
    leap_s: Callable[[], int] = lambda: DEFAULT_LEAP_S
    points: list[TrackPoint] = field(default_factory=list)
    _segment: int = 0
    _last_t: float | None = None
    _broken: bool = False

    def __call__(self, s: CoreSample) -> None:
        sol = s.solution
        if sol is None or not sol.initialised:
            self._broken = self._broken or self._last_t is not None
            return
        t = float(s.t_s)
        if self._last_t is not None:
            if self._broken or t <= self._last_t or t - self._last_t > self.max_gap_s:
                self._segment += 1
            elif t - self._last_t < self.every_s - 1e-6:
                return
        self._broken = False
        lat, lon, h = (float(x) for x in sol.llh)
        vn, ve = float(sol.v_n[0]), float(sol.v_n[1])
        self.points.append(TrackPoint(
            segment=self._segment, t_gps_s=t,
            utc=GPS_EPOCH + _dt.timedelta(milliseconds=round((t - self.leap_s()) * 1000.0)),
            lat_deg=math.degrees(lat), lon_deg=math.degrees(lon), height_m=h,
            speed_mps=float(sol.speed_mps), speed_sd_mps=float(sol.speed_sd_mps),
            course_deg=math.degrees(math.atan2(ve, vn)) % 360.0,
            fusion_mode=sol.mode.name.lower(),
            horizontal_sd_m=float(math.hypot(sol.position_sd_m[0], sol.position_sd_m[1])),
        ))
        self._last_t = t

    @property
    def segments(self) -> int:
        return len({p.segment for p in self.points})


def _utc(p: TrackPoint) -> str:
    return p.utc.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def gpx_text(points: list[TrackPoint], name: str) -> str:
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<gpx version="1.1" creator={quoteattr(f"odonetd {__version__}")} xmlns="{GPX_NS}" xmlns:gpxtpx="{TPX_NS}"'
        ' xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"'
        f' xsi:schemaLocation="{GPX_NS} http://www.topografix.com/GPX/1/1/gpx.xsd">',
        f"  <metadata><name>{escape(name)}</name></metadata>",
        f"  <trk><name>{escape(name)}</name><desc>the odonetd filter's position of the IMU, ellipsoidal height</desc>",
    ]
    seg = None
    for p in points:
        if p.segment != seg:
            if seg is not None:
                lines.append("    </trkseg>")
            lines.append("    <trkseg>")
            seg = p.segment
        lines.append(
            f'      <trkpt lat="{p.lat_deg:.9f}" lon="{p.lon_deg:.9f}"><ele>{p.height_m:.3f}</ele>'
            f"<time>{_utc(p)}</time><extensions><gpxtpx:TrackPointExtension>"
            f"<gpxtpx:speed>{max(p.speed_mps, 0.0):.3f}</gpxtpx:speed><gpxtpx:course>{p.course_deg:.2f}</gpxtpx:course>"
            "</gpxtpx:TrackPointExtension></extensions></trkpt>"
        )
    if seg is not None:
        lines.append("    </trkseg>")
    lines += ["  </trk>", "</gpx>", ""]
    return "\n".join(lines)


def write_track(path: str | Path, points: list[TrackPoint], name: str = "odonetd track") -> None:
    """GPX 1.1, or CSV when the name ends in ``.csv``; written to a temporary file, then renamed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        if path.suffix.lower() == ".csv":
            w = csv.writer(fh)
            w.writerow(CSV_FIELDS)
            for p in points:
                w.writerow([p.segment, f"{p.t_gps_s:.3f}", _utc(p), f"{p.lat_deg:.9f}", f"{p.lon_deg:.9f}",
                            f"{p.height_m:.3f}", f"{p.speed_mps:.3f}", f"{p.speed_sd_mps:.3f}", f"{p.course_deg:.2f}",
                            p.fusion_mode, f"{p.horizontal_sd_m:.3f}"])
        else:
            fh.write(gpx_text(points, name))
    os.replace(tmp, path)
