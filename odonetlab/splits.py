"""The drive splits (``odonetlab/splits.yaml``): the vehicle of each drive, and which drives (or
which part of a drive) train, validate and test.

Choose on validation, report on test: a threshold, sigma, seed or recipe is chosen on the
``validation`` entries; the ``test`` entries are scored once with what was chosen.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

SPLITS_FILE = Path(__file__).with_name("splits.yaml")
ROLES = ("train", "validation", "test")


class SplitError(ValueError):
    """The splits file is not usable; the message names the file, the vehicle and the entry."""


@dataclass(frozen=True)
class SplitEntry:
    """A drive, or the part of it between ``before_end_s[0]`` and ``before_end_s[1]`` seconds before its end."""

    drive: str
    vehicle: str
    role: str
    before_end_s: tuple[float, float] = (math.inf, 0.0)

    @property
    def whole(self) -> bool:
        return self.before_end_s == (math.inf, 0.0)

    def time_range(self, t_end_s: float) -> tuple[float, float]:
        """The entry's span in the drive's own time, given its last IMU time."""
        return t_end_s - self.before_end_s[0], t_end_s - self.before_end_s[1]


@dataclass(frozen=True)
class Splits:
    entries: tuple[SplitEntry, ...]
    sha256: str  # of the file, for a model card
    path: Path

    def vehicle_of(self, drive: str) -> str:
        for e in self.entries:
            if e.drive == drive:
                return e.vehicle
        raise SplitError(f"{self.path}: drive {drive!r} is in no vehicle")

    @property
    def vehicles(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(e.vehicle for e in self.entries))

    def drives(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(e.drive for e in self.entries))

    def role(self, role: str, vehicle: str | None = None) -> tuple[SplitEntry, ...]:
        if role not in ROLES:
            raise SplitError(f"{self.path}: role {role!r} is not one of {', '.join(ROLES)}")
        return tuple(e for e in self.entries if e.role == role and (vehicle is None or e.vehicle == vehicle))


def _entry(path: Path, vehicle: str, role: str, raw) -> SplitEntry:
    where = f"{path}: vehicles.{vehicle}.{role}"
    if isinstance(raw, str):
        return SplitEntry(raw, vehicle, role)
    if not isinstance(raw, dict) or set(raw) != {"drive", "before_end_s"}:
        raise SplitError(f"{where}: entry {raw!r} is not a drive name or {{drive, before_end_s}}")
    span = raw["before_end_s"]
    if not (isinstance(span, list) and len(span) == 2 and all(isinstance(x, (int, float)) for x in span) and span[0] > span[1] >= 0):
        raise SplitError(f"{where}: before_end_s {span!r} must be [from, to] with from > to >= 0")
    return SplitEntry(str(raw["drive"]), vehicle, role, (float(span[0]), float(span[1])))


def load_splits(path: Path = SPLITS_FILE) -> Splits:
    """Read and check the splits file: every entry named, a whole drive in one role only, the
    parts of one drive not overlapping, no drive in two vehicles."""
    path = Path(path)
    raw_bytes = path.read_bytes()
    doc = yaml.safe_load(raw_bytes)
    if not isinstance(doc, dict) or doc.get("format") != "odonet-splits/1" or not isinstance(doc.get("vehicles"), dict):
        raise SplitError(f"{path}: not an odonet-splits/1 file (format, vehicles)")
    entries: list[SplitEntry] = []
    for vehicle, block in doc["vehicles"].items():
        if not isinstance(block, dict):
            raise SplitError(f"{path}: vehicles.{vehicle} is not a mapping")
        unknown = set(block) - set(ROLES) - {"description"}
        if unknown:
            raise SplitError(f"{path}: vehicles.{vehicle}: unknown key(s) {sorted(unknown)}")
        for role in ROLES:
            for raw in block.get(role) or []:
                entries.append(_entry(path, vehicle, role, raw))
    by_drive: dict[str, list[SplitEntry]] = {}
    for e in entries:
        by_drive.setdefault(e.drive, []).append(e)
    for drive, es in by_drive.items():
        if len({e.vehicle for e in es}) > 1:
            raise SplitError(f"{path}: drive {drive} is listed under vehicles {sorted({e.vehicle for e in es})}")
        if len(es) > 1:
            if any(e.whole for e in es):
                raise SplitError(f"{path}: drive {drive} is listed {len(es)} times, once as a whole drive")
            spans = sorted((e.before_end_s for e in es), reverse=True)
            for (a0, a1), (b0, _) in zip(spans, spans[1:]):
                if b0 >= a1:
                    raise SplitError(f"{path}: drive {drive}: the parts {list(spans)} overlap")
    return Splits(tuple(entries), hashlib.sha256(raw_bytes).hexdigest(), path)


def select_split(drives: list, role: str | None, command: str) -> tuple[list, dict[str, tuple[float, float]], list[str]]:
    """(the drives of ``role`` in odonetlab/splits.yaml, drive -> scored span for a part of a drive,
    notes on what was left out). ``role`` None: every drive, whole."""
    if role is None:
        return drives, {}, []
    splits = load_splits()
    entries = {e.drive: e for e in splits.role(role)}
    chosen, spans, notes = [], {}, []
    for d in drives:
        e = entries.get(d.name)
        if e is None:
            continue
        if not e.whole:
            if command == "outages":
                notes.append(f"{d.name}: only a part of it is in the {role} split, and outages need the whole drive: left out")
                continue
            spans[d.name] = e.time_range(float(d.imu.t_s[-1]))
        chosen.append(d)
    missing = sorted(set(entries) - {d.name for d in drives})
    if missing:
        notes.append(f"{role} drives not among the folders given: {', '.join(missing)}")
    if not chosen:
        raise SplitError(f"no drive of the {role} split among the folders given ({splits.path})")
    return chosen, spans, notes
