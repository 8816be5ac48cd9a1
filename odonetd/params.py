"""Declaring and validating configuration sections.

Every subsystem declares its configuration as a frozen dataclass in its own module, with each
field made by :func:`param` (a scalar with an optional range) or :func:`section` (a nested
dataclass). :func:`build` turns a plain mapping (parsed YAML) into that dataclass and refuses,
with one line naming the file, the dotted key and the value, anything that is not exactly right:
an unknown key, a wrong type, a value out of range or not among the choices, a missing file.

    @dataclass(frozen=True)
    class GnssUpdateConfig:
        max_sd_m: float = param(1.0, lo=0.0, hi=100.0, unit="m",
                                doc="use a fix only when its reported std is below this")
        fix_types: tuple[str, ...] = param(("rtk_fixed", "rtk_float"), doc="...")

The root configuration composing all sections is :class:`odonetd.config.Config`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, Mapping, TypeVar, get_args, get_origin, get_type_hints

T = TypeVar("T")

_MISSING = dataclasses.MISSING


class ConfigError(ValueError):
    """A configuration value was refused. The message is one line: file, key, value, reason."""


def param(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    unit: str = "",
    doc: str = "",
    must_exist: bool = False,
    user: bool = False,
) -> Any:
    """A configuration field with a default, an optional closed range [lo, hi] and documentation.

    ``must_exist`` (for ``Path`` fields) refuses a path that does not exist at load time.
    ``user`` marks a key an installer sets for the box at hand (ports, CAN output, lever arms,
    mounting, model, recorder); the shipped configuration file shows those, the reference
    (docs/configuration.md) every key.
    Mutable defaults are not allowed: use tuples.
    """
    if isinstance(default, (list, dict, set)):
        raise TypeError("param(): use a tuple, not a mutable default")
    meta = {"lo": lo, "hi": hi, "unit": unit, "doc": doc, "must_exist": must_exist, "user": user}
    return dataclasses.field(default=default, metadata=meta)


def section(cls: type, doc: str = "") -> Any:
    """A nested configuration section (a frozen dataclass whose fields all have defaults)."""
    return dataclasses.field(default_factory=cls, metadata={"doc": doc})


def _type_name(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


def _show(value: Any) -> str:
    """A short one-line repr (a huge integer's repr raises ValueError in Python >= 3.11)."""
    try:
        shown = repr(value)
    except ValueError:
        shown = f"<integer of {value.bit_length()} bits>" if isinstance(value, int) else f"<{type(value).__name__}>"
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return shown


def _one_line(text: str) -> str:
    """``text`` with control characters escaped, so that an error message stays one line."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


def _refuse(source: str, key: str, value: Any, reason: str) -> ConfigError:
    return ConfigError(f"{source}: key '{_one_line(key)}': value {_show(value)} {reason}")


def _convert(tp: Any, value: Any, meta: Mapping[str, Any], source: str, key: str) -> Any:
    """Check ``value`` against the annotated type ``tp`` and return it in that type."""
    origin = get_origin(tp)
    args = get_args(tp)

    # Optional[X] / X | None
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _convert(inner[0], value, meta, source, key)
        raise TypeError(f"config field {key}: unions other than Optional are not supported")

    if origin is Literal:
        # compare the type too: True == 1 and 1.0 == 1, but neither is the choice 1
        if not any(type(value) is type(a) and value == a for a in args):
            raise _refuse(source, key, value, f"is not {_type_name(tp)}")
        return value

    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _refuse(source, key, value, "is not a list")
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise _refuse(source, key, value, f"must have exactly {len(args)} elements")
            elem_types = list(args)
        return tuple(
            _convert(et, v, meta, source, f"{key}[{i}]") for i, (et, v) in enumerate(zip(elem_types, value))
        )

    if dataclasses.is_dataclass(tp):
        if value is None:  # an empty section in YAML ("imu:" with every key commented out)
            value = {}
        if not isinstance(value, Mapping):
            raise _refuse(source, key, value, "is not a mapping (a section)")
        return build(tp, value, source=source, prefix=key)

    if tp is bool:
        if not isinstance(value, bool):
            raise _refuse(source, key, value, "is not a boolean (true/false)")
        return value

    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _refuse(source, key, value, "is not an integer")
        _check_range(value, meta, source, key)
        return value

    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _refuse(source, key, value, "is not a number")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range
            raise _refuse(source, key, value, "is not a finite number") from None
        if not math.isfinite(value):
            raise _refuse(source, key, value, "is not a finite number")
        _check_range(value, meta, source, key)
        return value

    if tp is str:
        if not isinstance(value, str):
            raise _refuse(source, key, value, "is not a string")
        return value

    if tp is Path:
        if not isinstance(value, (str, Path)) or str(value) == "" or "\0" in str(value):
            raise _refuse(source, key, value, "is not a path")
        path = Path(value)
        if meta.get("must_exist"):
            try:
                exists = path.exists()
            except (OSError, ValueError):  # a NUL byte, a name too long for the file system
                exists = False
            if not exists:
                raise _refuse(source, key, str(value), "names a file that does not exist")
        return path

    raise TypeError(f"config field {key}: unsupported type {tp!r}")


def _check_range(value: float, meta: Mapping[str, Any], source: str, key: str) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if lo is not None and value < lo:
        raise _refuse(source, key, value, f"is below the minimum {lo}{unit}")
    if hi is not None and value > hi:
        raise _refuse(source, key, value, f"is above the maximum {hi}{unit}")


def build(cls: type[T], mapping: Mapping[str, Any] | None, *, source: str = "<config>", prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``mapping``, validating every key.

    Keys absent from ``mapping`` take their defaults; a key that ``cls`` does not declare is refused.
    ``source`` names the file in error messages; ``prefix`` is the dotted path of this section.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise _refuse(source, prefix or "<top>", mapping, "is not a mapping")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in mapping:
        if k not in fields:
            known = ", ".join(sorted(fields))
            name = k if isinstance(k, str) else _show(k)
            raise ConfigError(f"{source}: unknown key '{_one_line(_join(prefix, name))}' (known here: {known})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in mapping:
            kwargs[name] = _convert(hints[name], mapping[name], f.metadata, source, _join(prefix, name))
        elif f.default is not _MISSING and f.metadata.get("must_exist"):
            kwargs[name] = _convert(hints[name], f.default, f.metadata, source, _join(prefix, name))
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as err:  # a cross-field check in the section's __post_init__
        raise ConfigError(f"{source}: section '{prefix or '<top>'}': {_one_line(str(err))}") from None


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def to_mapping(obj: Any) -> Any:
    """The inverse of :func:`build`: a plain, YAML-serialisable mapping of a config dataclass."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, Any, str]]:
    """(dotted key, type, default, doc) for every leaf field of ``cls``: used to document the config."""
    rows: list[tuple[str, str, Any, str]] = []
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            rows.extend(describe(tp, key))
            continue
        default = f.default if f.default is not _MISSING else None
        doc = f.metadata.get("doc", "")
        unit = f.metadata.get("unit", "")
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        extra = []
        if unit:
            extra.append(unit)
        if lo is not None or hi is not None:
            extra.append(f"range [{lo}, {hi}]")
        rows.append((key, _type_name(tp), default, doc + (f" ({'; '.join(extra)})" if extra else "")))
    return rows
