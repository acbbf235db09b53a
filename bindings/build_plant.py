"""cffi build of the simulator's C plant (host/csrc/wmr_plant.c) as ``wmrtrack._plant``:
host-only float64 code with libm, kept apart from the core's extension and its
freestanding flags. Sources are found relative to this file; the extension embeds a
hash of them, and ``wmrtrack.sim.cplant`` refuses a stale build.

    python bindings/build_plant.py      # builds into host/wmrtrack/ (pip install -e . does too)
"""

from __future__ import annotations

import sys
from pathlib import Path

from cffi import FFI

sys.path.insert(0, str(Path(__file__).resolve().parent))       # cffi_modules runs this file as a script
from host_extension import FLAGS, ROOT, SRC, STRICT_FLAGS, build_in_place, make_builder as _make_builder  # noqa: E402
from host_extension import source_hash as _hash  # noqa: E402

HEADER = SRC / "wmr_plant.h"
SOURCES = (SRC / "wmr_plant.c",)
__all__ = ["FLAGS", "HEADER", "SOURCES", "STRICT_FLAGS", "make_builder", "source_hash"]


def source_hash() -> str:
    return _hash(HEADER, *SOURCES, Path(__file__).resolve(), Path(__file__).resolve().parent / "host_extension.py")


def make_builder(relative_to: Path | None = None) -> FFI:
    return _make_builder("wmrtrack._plant", HEADER, SOURCES, source_hash(), "wmr_plant_build_hash",
                         "#define WMR_SIM_MAX_SUBSTEPS ...", libraries=("m",), relative_to=relative_to)


ffibuilder = make_builder(relative_to=ROOT)

if __name__ == "__main__":
    print(f"built {build_in_place(make_builder(), 'plant').relative_to(ROOT)}")
