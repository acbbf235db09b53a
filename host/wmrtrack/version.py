"""The one version of wmrtrack: the Python package's, and the firmware's in HELLO.

The firmware is built from the same tree as the package, so it carries the same
version. HELLO has 16 bits for it: major, minor and patch packed 6/5/5 bits
(``tools/gen`` writes ``WMR_FW_VERSION`` into ``firmware/app/wmr_version.h`` from
here; ``make check-gen`` fails when they differ).
"""

from __future__ import annotations

__version__ = "0.1.0"

_BITS = (6, 5, 5)      # major, minor, patch


def firmware_code(version: str = __version__) -> int:
    """``"1.2.3"`` as HELLO's ``fw_version``: major << 10 | minor << 5 | patch."""
    parts = version.split(".")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        raise ValueError(f"version {version!r} is not MAJOR.MINOR.PATCH")
    code = 0
    for value, bits, name in zip(map(int, parts), _BITS, ("major", "minor", "patch")):
        if value >= 1 << bits:
            raise ValueError(f"version {version!r}: {name} {value} does not fit HELLO's {bits} bits")
        code = code << bits | value
    return code


def firmware_text(code: int) -> str:
    """HELLO's ``fw_version`` as ``MAJOR.MINOR.PATCH``."""
    return f"{code >> 10}.{(code >> 5) & 31}.{code & 31}"
