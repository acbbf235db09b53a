"""Types of the generated protocol tables (messages.py)."""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from functools import cached_property

#: struct codes of the wire types (f32 travels as its bits)
WIRE = {"u8": "B", "u16": "H", "u32": "I", "i8": "b", "i16": "h", "i32": "i", "f32": "I"}


@dataclass(frozen=True)
class FieldDef:
    # (frozen, yet cached_property works: it writes the instance's __dict__ directly;
    # the properties are read per field of every frame decoded)
    name: str
    type: str
    map: str | None = None      # the member of the C struct it mirrors
    scale: float | None = None  # fixed point: value = raw * scale
    unit: str = ""

    @cached_property
    def text_max(self) -> int | None:
        m = re.fullmatch(r"char\[(\d+)\]", self.type)
        return int(m.group(1)) if m else None


@dataclass(frozen=True)
class MessageDef:
    name: str
    id: int
    klass: str                  # "command", "stream" or "reply"
    seed: int                   # CRC-32C seed: CRC-32C of the signature
    doc: str
    fields: tuple[FieldDef, ...]

    @cached_property
    def fixed_format(self) -> str:
        return "<" + "".join(WIRE[f.type] for f in self.fields if f.text_max is None)

    @cached_property
    def size(self) -> int:
        """Payload bytes (the maximum when the message ends in text)."""
        return struct.calcsize(self.fixed_format) + sum(f.text_max or 0 for f in self.fields)

    @cached_property
    def fixed_size(self) -> int:
        return struct.calcsize(self.fixed_format)
