"""The UBX messages the core reads every epoch, decoded with one ``struct`` call from pyubx2's own tables.

pyubx2 builds a message attribute by attribute; that costs more than the whole navigation step of
the samples it arrives with. NAV-PVT, NAV-HPPOSLLH, NAV-TIMEGPS and NAV-EOE have a fixed layout:
their payload definitions in pyubx2 (``UBX_PAYLOADS_GET``, the layout written once) are compiled
here, at import, into one ``struct`` format and the list of what each value becomes: a plain or
scaled attribute, the bits of a bit field, or the high-precision part added to an earlier one. A
frame of exactly that payload length is decoded into the same attribute values pyubx2 gives (the
same scaling, rounding to ``SCALROUND`` decimals, reserved bits left out, ``_HP`` parts added and
rounded as pyubx2 adds them); any other message, or another length, goes to pyubx2
(:func:`odonetd.gnss.ubx_stream.parse_frame`). ``tests/gnss/test_ubx_decode.py`` compares the two
on every such frame of the recorded logs and on random payloads.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from pyubx2.ubxtypes_core import SCALROUND, UBX_MSGIDS
from pyubx2.ubxtypes_get import UBX_PAYLOADS_GET

FAST_IDENTITIES = ("NAV-PVT", "NAV-HPPOSLLH", "NAV-TIMEGPS", "NAV-EOE")

# pyubx2 attribute type (kind letter, size in bytes) -> struct code
_STRUCT_CODES = {("U", 1): "B", ("U", 2): "H", ("U", 4): "I", ("U", 8): "Q", ("I", 1): "b", ("I", 2): "h",
                 ("I", 4): "i", ("I", 8): "q", ("X", 1): "B", ("X", 2): "H", ("X", 4): "I", ("R", 4): "f",
                 ("R", 8): "d", ("E", 1): "B", ("E", 2): "H", ("E", 4): "I"}  # fmt: skip


class UbxMessage:
    """A decoded fixed-layout UBX message: ``identity``, ``payload``, :meth:`serialize` and the
    fields as attributes, named and valued as pyubx2's ``UBXMessage`` has them."""

    __slots__ = ("identity", "payload", "_frame", "__dict__")

    def __init__(self, identity: str, frame: bytes, fields: dict[str, Any]) -> None:
        self.identity = identity
        self.payload = frame[6:-2]
        self._frame = frame
        self.__dict__.update(fields)

    def serialize(self) -> bytes:
        """The whole frame, as received."""
        return self._frame

    def __repr__(self) -> str:
        return f"<UBX({self.identity}, {', '.join(f'{k}={v}' for k, v in self.__dict__.items())})>"


@dataclass(frozen=True)
class _Field:
    name: str
    scale: float  # 1 = not scaled
    bits: tuple[tuple[str, int, int, float], ...] = ()  # a bit field: (name, offset, width, scale)


@dataclass(frozen=True)
class _Layout:
    identity: str
    struct: struct.Struct
    fields: tuple[_Field, ...]


def _type(att: str) -> tuple[str, int]:
    """('U', 4) from pyubx2's 'U004'."""
    return att[0], int(att[1:4])


def compile_layout(identity: str, table: dict[str, Any] | None = None) -> _Layout:
    """The struct format and field list of a fixed-layout message from its pyubx2 payload table.

    Raises ValueError for a definition this cannot decode in one call (a repeating group, a
    variable-length or unknown type)."""
    table = UBX_PAYLOADS_GET[identity] if table is None else table
    fmt, fields = "<", []
    for name, adef in table.items():
        if isinstance(adef, tuple) and isinstance(adef[1], dict):
            if adef[0][:1] != "X":  # (count field or None, fields): repeated per satellite, signal, ...
                raise ValueError(f"{identity}: field {name!r} is a repeating group, not a fixed layout")
            kind, size = _type(adef[0])  # a bit field
            bits, offset = [], 0
            for key, kdef in adef[1].items():
                katt, kscale = (kdef[0], kdef[1]) if isinstance(kdef, tuple) else (kdef, 1)
                width = _type(katt)[1]
                if not key.startswith("reserved"):  # pyubx2 does not set reserved bits
                    bits.append((key, offset, width, kscale))
                offset += width
            fmt += _STRUCT_CODES[(kind, size)]
            fields.append(_Field(name, 1, tuple(bits)))
            continue
        att, scale = (adef[0], adef[1]) if isinstance(adef, tuple) else (adef, 1)
        code = _STRUCT_CODES.get(_type(att))
        if code is None or att[0] == "X":  # an X field outside a bit field is bytes in pyubx2
            raise ValueError(f"{identity}: field {name!r} has type {att!r}, not a fixed-size number")
        fmt += code
        fields.append(_Field(name, scale))
    return _Layout(identity, struct.Struct(fmt), tuple(fields))


def decode(layout: _Layout, frame: bytes) -> UbxMessage:
    """The fields of a whole UBX ``frame`` (a payload of exactly ``layout.struct.size`` bytes) as
    pyubx2 sets them."""
    out: dict[str, Any] = {}
    for f, raw in zip(layout.fields, layout.struct.unpack_from(frame, 6)):
        if f.bits:
            for key, offset, width, scale in f.bits:
                v = (raw >> offset) & ((1 << width) - 1)
                out[key] = v if scale == 1 else round(v * scale, SCALROUND)
            continue
        v = raw if f.scale == 1 else round(raw * f.scale, SCALROUND)
        if f.name.startswith("_HP"):  # the high-precision part of an earlier attribute
            out[f.name[3:]] = round(out[f.name[3:]] + v, SCALROUND)
        else:
            out[f.name] = v
    return UbxMessage(layout.identity, frame, out)


# (class, id) bytes -> layout, for the messages decoded here
LAYOUTS: dict[bytes, _Layout] = {
    key: compile_layout(name) for key, name in UBX_MSGIDS.items() if name in FAST_IDENTITIES
}
