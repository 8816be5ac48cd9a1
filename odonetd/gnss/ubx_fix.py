"""UBX navigation messages to :class:`odonetd.gnss.fix.GnssFix`, and back (for simulators).

Reading (the daemon)::

    asm = UbxFixAssembler()
    for msg in UbxStream().feed(chunk):     # pyubx2.UBXMessage objects
        fix = asm.push(msg)                 # GnssFix | None
    asm.flush()                             # GnssFix | None, the fix held back at the end
    asm.counters                            # FixCounters: fixes made and refused, by reason

Writing (drive-to-recording converter, simulator)::

    encode_nav_pvt(fix, leap_s=18) -> bytes        # one UBX NAV-PVT frame
    encode_nav_hpposllh(fix) -> bytes              # one UBX NAV-HPPOSLLH frame (same iTOW)
    gps_time_of(fix.t_s) -> (week, itow_ms)

Decisions:

- Time: ``GnssFix.t_s`` is GPS time in seconds since the GPS epoch (1980-01-06 00:00 UTC),
  ``week * 604800 + iTOW / 1000``. NAV-PVT carries iTOW but no week: the week comes from the
  message's own UTC date/time when ``validDate`` and ``validTime`` are set (UTC + leap seconds,
  the week picked as the one that puts iTOW nearest to that instant, so a wrong leap-second
  count cannot shift it), else from the latest NAV-TIMEGPS with ``weekValid``, else from the
  previous fix (nearest week to it). With none of these the fix is refused (``no_time``).
  The leap second count is taken from NAV-TIMEGPS when it is valid, otherwise 18 s.
- Standard deviations: u-blox does not define hAcc precisely (it is a horizontal accuracy
  estimate, not a per-axis sigma); odonetd uses hAcc as the 1-sigma of EACH horizontal axis
  (the conservative reading, also PX4's and ArduPilot's use) and vAcc for down.
  ``sd_v_mps`` is sAcc (nan when the receiver reports 0).
- NAV-HPPOSLLH: when one with the same iTOW arrives, its position (1e-9 deg, 0.1 mm) and
  hAcc/vAcc (0.1 mm) replace NAV-PVT's. Once NAV-HPPOSLLH has been seen in the stream, a NAV-PVT
  is held until its NAV-HPPOSLLH arrives, or NAV-EOE / the next epoch's message ends the epoch
  (then it goes out without); the first epoch of a stream, before any NAV-HPPOSLLH has been
  seen, goes out from NAV-PVT alone. An HPPOSLLH that disagrees with the PVT by more than 1e-6 deg or
  1 m in height is not used (``hp_mismatch``).
- Fix type: fixType 1 = DEAD_RECKONING; 2/3/4 = SINGLE, DGNSS with diffSoln,
  RTK_FLOAT/RTK_FIXED with carrSoln 1/2. Refused: gnssFixOK false, fixType 0 or 5 (no
  position), invalidLlh, and absurd values (latitude/longitude out of range, height outside
  -1000..20000 m, speed above 600 m/s, hAcc or vAcc of 0). Then the vehicle plausibility screen
  (:class:`odonetd.gnss.fix.FixScreen`: speed, height, standard deviations, lat/lon 0/0, a jump
  the car cannot have made since the last fix taken) refuses and counts by reason
  (``implausible`` in all).
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, fields

import numpy as np
from pyubx2 import GET, UBXMessage

from odonetd.gnss.fix import FixScreen, FixType, GnssFix

__all__ = [
    "GPS_EPOCH",
    "SECONDS_PER_WEEK",
    "DEFAULT_LEAP_S",
    "FixCounters",
    "UbxFixAssembler",
    "fix_from_pvt",
    "gps_time_of",
    "encode_nav_pvt",
    "encode_nav_hpposllh",
]

GPS_EPOCH = _dt.datetime(1980, 1, 6, tzinfo=_dt.timezone.utc)
SECONDS_PER_WEEK = 604800
DEFAULT_LEAP_S = 18  # GPS - UTC since 2017-01-01
_HALF_WEEK = SECONDS_PER_WEEK / 2
_HP_MAX_DEG = 1e-6
# NAV-PVT is 92 bytes (84 before protocol 15, without headVeh/magDec/magAcc, unused here)
_MIN_PAYLOAD = {"NAV-PVT": 84, "NAV-HPPOSLLH": 36, "NAV-TIMEGPS": 16}
_HP_MAX_H_M = 1.0


@dataclass
class FixCounters:
    pvt: int = 0  # NAV-PVT messages seen
    hppos: int = 0  # NAV-HPPOSLLH messages seen
    fixes: int = 0  # GnssFix returned
    bad_length: int = 0  # NAV-PVT / NAV-HPPOSLLH with a payload too short (pyubx2 fills zeros)
    hp_combined: int = 0  # fixes whose position came from NAV-HPPOSLLH
    hp_mismatch: int = 0  # HPPOSLLH not used: disagreed with its PVT, or invalidLlh
    not_fix_ok: int = 0  # refused: gnssFixOK false
    no_position: int = 0  # refused: fixType 0 (no fix) or 5 (time only)
    invalid_llh: int = 0  # refused: invalidLlh set
    no_time: int = 0  # refused: no GPS week known
    absurd: int = 0  # refused: values out of physical range
    # refused by the vehicle plausibility screen (odonetd.gnss.fix.FixScreen), in all and by reason
    implausible: int = 0
    implausible_speed: int = 0
    implausible_height: int = 0
    implausible_sd: int = 0
    implausible_jump: int = 0
    null_island: int = 0
    jumps_followed: int = 0  # a new position confirmed by the fixes after it (not a refusal)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _nearest_week(tow_s: float, t_approx_s: float) -> int:
    """The week W for which W*604800 + tow is nearest to t_approx (GPS seconds)."""
    return round((t_approx_s - tow_s) / SECONDS_PER_WEEK)


def _utc_to_gps_seconds(msg, leap_s: int) -> float | None:
    try:
        utc = _dt.datetime(msg.year, msg.month, msg.day, msg.hour, msg.min, min(msg.second, 59),
                           tzinfo=_dt.timezone.utc)
    except (ValueError, TypeError):
        return None
    return (utc - GPS_EPOCH).total_seconds() + leap_s


def _fix_type(msg) -> FixType | None:
    if msg.fixType == 1:
        return FixType.DEAD_RECKONING
    if msg.fixType not in (2, 3, 4):
        return None
    if msg.carrSoln == 2:
        return FixType.RTK_FIXED
    if msg.carrSoln == 1:
        return FixType.RTK_FLOAT
    return FixType.DGNSS if msg.diffSoln else FixType.SINGLE


class UbxFixAssembler:
    """Turn parsed NAV-PVT (+ NAV-HPPOSLLH, NAV-TIMEGPS, NAV-EOE) into GnssFix, one at a time."""

    def __init__(self) -> None:
        self.counters = FixCounters()
        self._pending = None  # NAV-PVT waiting for its NAV-HPPOSLLH
        self._hp = None  # latest NAV-HPPOSLLH
        self._hp_in_stream = False
        self._leap_s = DEFAULT_LEAP_S
        self._ref_t: float | None = None  # GPS seconds of the latest known-week instant
        self.screen = FixScreen()

    @property
    def leap_s(self) -> int:
        """GPS - UTC in seconds: the receiver's (NAV-TIMEGPS) once it has said, else the default."""
        return self._leap_s

    def push(self, msg) -> GnssFix | None:
        """Take one parsed UBX message; return a GnssFix when an epoch's fix is complete."""
        ident = getattr(msg, "identity", None)
        if ident in _MIN_PAYLOAD and len(getattr(msg, "payload", b"") or b"") < _MIN_PAYLOAD[ident]:
            self.counters.bad_length += 1  # pyubx2 parses a short payload as zeros: never use it
            return None
        if ident == "NAV-PVT":
            self.counters.pvt += 1
            out = self.flush()  # a PVT still held: its HPPOSLLH did not come
            hp = self._hp if self._hp is not None and self._hp.iTOW == msg.iTOW else None
            if out is None and (hp is not None or not self._hp_in_stream):
                return self._emit(msg, hp)
            self._pending = (msg, hp)
            return out
        if ident == "NAV-HPPOSLLH":
            self.counters.hppos += 1
            self._hp_in_stream = True
            self._hp = msg
            if self._pending is not None:
                pvt, hp = self._pending
                if pvt.iTOW == msg.iTOW:
                    hp = msg
                self._pending = None
                return self._emit(pvt, hp)
            return None
        if ident == "NAV-TIMEGPS":
            if msg.leapSValid:
                self._leap_s = msg.leapS
            if msg.weekValid and msg.towValid:
                self._ref_t = msg.week * SECONDS_PER_WEEK + msg.iTOW / 1000.0
            return self._flush_if_other_epoch(msg)
        if ident == "NAV-EOE":
            return self.flush()
        return self._flush_if_other_epoch(msg)

    def flush(self) -> GnssFix | None:
        """Emit the NAV-PVT held for its NAV-HPPOSLLH, if any (end of epoch or of stream)."""
        if self._pending is None:
            return None
        (pvt, hp), self._pending = self._pending, None
        return self._emit(pvt, hp)

    def _flush_if_other_epoch(self, msg) -> GnssFix | None:
        itow = getattr(msg, "iTOW", None)
        if self._pending is not None and itow is not None and itow != self._pending[0].iTOW:
            return self.flush()
        return None

    def _emit(self, pvt, hp) -> GnssFix | None:
        fix = fix_from_pvt(pvt, hp, leap_s=self._leap_s, ref_t=self._ref_t, counters=self.counters)
        if fix is not None:
            self._ref_t = fix.t_s
            why = self.screen.check(fix)
            self.counters.jumps_followed = self.screen.jumps_followed
            if why is not None:
                self.counters.implausible += 1
                setattr(self.counters, why, getattr(self.counters, why) + 1)
                return None
            self.counters.fixes += 1
        return fix


def fix_from_pvt(pvt, hp=None, *, leap_s: int = DEFAULT_LEAP_S, ref_t: float | None = None,
                 counters: FixCounters | None = None) -> GnssFix | None:
    """One GnssFix from a parsed NAV-PVT (and optionally the NAV-HPPOSLLH of the same epoch);
    None when refused (the reason is counted in ``counters``)."""
    c = counters if counters is not None else FixCounters()
    if not pvt.gnssFixOk:
        c.not_fix_ok += 1
        return None
    fix_type = _fix_type(pvt)
    if fix_type is None:
        c.no_position += 1
        return None
    if getattr(pvt, "invalidLlh", 0):
        c.invalid_llh += 1
        return None
    tow_s = pvt.iTOW / 1000.0
    t_approx = _utc_to_gps_seconds(pvt, leap_s) if pvt.validDate and pvt.validTime else None
    if t_approx is None:
        t_approx = ref_t
    if t_approx is None:
        c.no_time += 1
        return None
    t_s = _nearest_week(tow_s, t_approx) * SECONDS_PER_WEEK + tow_s

    lat, lon, h_m = pvt.lat, pvt.lon, pvt.height / 1000.0
    h_acc, v_acc = pvt.hAcc / 1000.0, pvt.vAcc / 1000.0
    if hp is not None:
        hp_ok = (
            not hp.invalidLlh
            and abs(hp.lat - lat) <= _HP_MAX_DEG
            and abs(hp.lon - lon) <= _HP_MAX_DEG
            and abs(hp.height / 1000.0 - h_m) <= _HP_MAX_H_M
        )
        if hp_ok:
            lat, lon, h_m = hp.lat, hp.lon, hp.height / 1000.0
            h_acc, v_acc = hp.hAcc / 1000.0, hp.vAcc / 1000.0
            c.hp_combined += 1
        else:
            c.hp_mismatch += 1
    v_n = np.array([pvt.velN, pvt.velE, pvt.velD], dtype=float) / 1000.0
    if (
        not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0)
        or not -1000.0 <= h_m <= 20000.0
        or not float(np.linalg.norm(v_n)) <= 600.0
        or h_acc <= 0.0
        or v_acc <= 0.0
    ):
        c.absurd += 1
        return None
    s_acc = pvt.sAcc / 1000.0
    return GnssFix(
        t_s=t_s,
        lat_rad=math.radians(lat),
        lon_rad=math.radians(lon),
        h_m=h_m,
        sd_ned_m=np.array([h_acc, h_acc, v_acc]),
        v_n=v_n,
        sd_v_mps=s_acc if s_acc > 0 else float("nan"),
        fix_type=fix_type,
        num_sv=int(pvt.numSV),
    )


# --------------------------------------------------------------------------------------------
# Encoding (via pyubx2's UBXMessage; see the pitfalls in the field notes)


def gps_time_of(t_s: float) -> tuple[int, int]:
    """(week, iTOW in ms) of a GPS time in seconds since the GPS epoch (iTOW rounded to 1 ms)."""
    ms = round(t_s * 1000)
    week, itow = divmod(ms, SECONDS_PER_WEEK * 1000)
    return int(week), int(itow)


def _exact(k: int, lsb: float) -> float:
    """A float that pyubx2 turns into raw ``k`` (it truncates ``value / lsb`` toward zero)."""
    return 0.0 if k == 0 else (k + (0.5 if k > 0 else -0.5)) * lsb


def _message(cls_name: str, msg_name: str, **kwargs) -> bytes:
    msg = UBXMessage(cls_name, msg_name, GET, **kwargs)
    # pyubx2 silently ignores unknown keywords (a misspelt field would be 0); it stores a
    # high-precision part "_HPx" by adding it to "x"
    missing = [k for k in kwargs if not hasattr(msg, k[3:] if k.startswith("_HP") else k)]
    if missing:
        raise TypeError(f"{msg_name}: pyubx2 does not know the fields {missing}")
    return msg.serialize()


def _require_finite(fix: GnssFix) -> None:
    if not (fix.has_sd and fix.has_velocity):
        raise ValueError("encode_nav_pvt: the fix needs finite sd_ned_m and v_n (supply defaults)")


_FIX_FIELDS = {
    FixType.NONE: (0, 0, 0, 0),  # fixType, gnssFixOk, diffSoln, carrSoln
    FixType.DEAD_RECKONING: (1, 1, 0, 0),
    FixType.SINGLE: (3, 1, 0, 0),
    FixType.DGNSS: (3, 1, 1, 0),
    FixType.RTK_FLOAT: (3, 1, 1, 1),
    FixType.RTK_FIXED: (3, 1, 1, 2),
}


def encode_nav_pvt(fix: GnssFix, *, leap_s: int = DEFAULT_LEAP_S, **overrides) -> bytes:
    """One UBX NAV-PVT frame for ``fix`` (hAcc = the larger horizontal sd, vAcc = sd down).

    ``overrides`` replace pyubx2 field values (e.g. ``gnssFixOk=0``, ``validDate=0``) to
    simulate a receiver's flags; scaled fields take physical values as pyubx2 documents them."""
    _require_finite(fix)
    week, itow = gps_time_of(fix.t_s)
    utc = GPS_EPOCH + _dt.timedelta(milliseconds=week * SECONDS_PER_WEEK * 1000 + itow - leap_s * 1000)
    nano = utc.microsecond * 1000
    fix_type, fix_ok, diff, carr = _FIX_FIELDS[FixType(fix.fix_type)]
    v = [round(x * 1000) for x in fix.v_n]
    lat_k = round(math.degrees(fix.lat_rad) * 1e7)
    lon_k = round(math.degrees(fix.lon_rad) * 1e7)
    g_speed = round(math.hypot(fix.v_n[0], fix.v_n[1]) * 1000)
    head_k = round((math.degrees(math.atan2(fix.v_n[1], fix.v_n[0])) % 360.0) * 1e5) % 36000000
    s_acc = round(fix.sd_v_mps * 1000) if math.isfinite(fix.sd_v_mps) else 0
    kwargs = dict(
        iTOW=itow, year=utc.year, month=utc.month, day=utc.day, hour=utc.hour, min=utc.minute,
        second=utc.second, validDate=1, validTime=1, fullyResolved=1, tAcc=20, nano=nano,
        fixType=fix_type, gnssFixOk=fix_ok, diffSoln=diff, carrSoln=carr,
        confirmedAvai=1, confirmedDate=1, confirmedTime=1,
        numSV=int(fix.num_sv), lon=_exact(lon_k, 1e-7), lat=_exact(lat_k, 1e-7),
        height=round(fix.h_m * 1000), hMSL=round(fix.h_m * 1000),  # no geoid model: hMSL = height
        hAcc=round(max(fix.sd_ned_m[0], fix.sd_ned_m[1]) * 1000), vAcc=round(fix.sd_ned_m[2] * 1000),
        velN=v[0], velE=v[1], velD=v[2], gSpeed=g_speed, headMot=_exact(head_k, 1e-5),
        sAcc=s_acc, headAcc=_exact(18000000, 1e-5), pDOP=_exact(100, 1e-2),
    )
    kwargs.update(overrides)
    return _message("NAV", "NAV-PVT", **kwargs)


def _split_hp(k: int, per: int) -> tuple[int, int]:
    """Split ``k`` fine units into (coarse, fine remainder) with |remainder| < per, same sign."""
    main = abs(k) // per * (1 if k >= 0 else -1)
    return main, k - main * per


def encode_nav_hpposllh(fix: GnssFix, **overrides) -> bytes:
    """One UBX NAV-HPPOSLLH frame for ``fix``: position to 1e-9 deg and 0.1 mm."""
    _require_finite(fix)
    _, itow = gps_time_of(fix.t_s)
    lat_main, lat_hp = _split_hp(round(math.degrees(fix.lat_rad) * 1e9), 100)
    lon_main, lon_hp = _split_hp(round(math.degrees(fix.lon_rad) * 1e9), 100)
    h_main, h_hp = _split_hp(round(fix.h_m * 1e4), 10)
    kwargs = dict(
        version=0, iTOW=itow,
        lon=_exact(lon_main, 1e-7), lat=_exact(lat_main, 1e-7), height=h_main, hMSL=h_main,
        _HPlon=_exact(lon_hp, 1e-9), _HPlat=_exact(lat_hp, 1e-9),
        _HPheight=_exact(h_hp, 0.1), _HPhMSL=_exact(h_hp, 0.1),
        hAcc=_exact(round(max(fix.sd_ned_m[0], fix.sd_ned_m[1]) * 1e4), 0.1),
        vAcc=_exact(round(fix.sd_ned_m[2] * 1e4), 0.1),
    )
    kwargs.update(overrides)
    return _message("NAV", "NAV-HPPOSLLH", **kwargs)
