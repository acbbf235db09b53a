"""cffi build of the virtual HIL's native CPU part (host/csrc/hil_cpu.c: the instruction
clock, coverage, exception entry and return) as ``wmrtrack._hil``. It calls libunicorn
through function pointers the host passes in (from the library the unicorn package
loaded), so it builds without unicorn installed. ``wmrtrack.hil.cpu`` refuses a stale
build.

    python bindings/build_hil.py        # builds into host/wmrtrack/ (pip install -e . does too)
"""

from __future__ import annotations

import sys
from pathlib import Path

from cffi import FFI

sys.path.insert(0, str(Path(__file__).resolve().parent))       # cffi_modules runs this file as a script
from host_extension import FLAGS, ROOT, SRC, STRICT_FLAGS, build_in_place, make_builder as _make_builder  # noqa: E402
from host_extension import source_hash as _hash  # noqa: E402

HEADER = SRC / "hil_cpu.h"
SOURCES = (SRC / "hil_cpu.c",)
__all__ = ["FLAGS", "HEADER", "SOURCES", "STRICT_FLAGS", "make_builder", "source_hash"]


def source_hash() -> str:
    return _hash(HEADER, *SOURCES, Path(__file__).resolve(), Path(__file__).resolve().parent / "host_extension.py")


def make_builder(relative_to: Path | None = None) -> FFI:
    return _make_builder("wmrtrack._hil", HEADER, SOURCES, source_hash(), "hil_cpu_build_hash",
                         relative_to=relative_to)


ffibuilder = make_builder(relative_to=ROOT)

if __name__ == "__main__":
    print(f"built {build_in_place(make_builder(), 'hil').relative_to(ROOT)}")
