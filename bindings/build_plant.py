"""cffi build of the simulator's C plant (host/csrc/wmr_plant.c) as ``wmrtrack._plant``:
host-only float64 code with libm, kept apart from the core's extension and its
freestanding flags. Sources are found relative to this file; the extension embeds a
hash of them, and ``wmrtrack.sim.cplant`` refuses a stale build.

    python bindings/build_plant.py      # builds into host/wmrtrack/ (pip install -e . does too)
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from cffi import FFI

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SRC = ROOT / "host" / "csrc"
HEADER = SRC / "wmr_plant.h"
SOURCES = (SRC / "wmr_plant.c",)
# separate roundings as numpy does them (no fused multiply-add); the strict warnings
# apply to wmr_plant.c alone (tests/test_plant_c.py), not to cffi's generated wrapper
FLAGS = ["-O2", "-ffp-contract=off"]
STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion", "-Werror"]


def source_hash() -> str:
    h = hashlib.sha256()
    for p in (HEADER, *SOURCES, Path(__file__).resolve()):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _cdef() -> str:
    """The header's declarations without comments and preprocessor lines."""
    import re
    text = re.sub(r"/\*.*?\*/", "", HEADER.read_text(), flags=re.S)
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))


def make_builder(relative_to: Path | None = None) -> FFI:
    def path(p: Path) -> str:
        return os.path.relpath(p, relative_to) if relative_to is not None else str(p)

    ffi = FFI()
    ffi.cdef(_cdef() + "\nconst char *wmr_plant_build_hash(void);\n#define WMR_SIM_MAX_SUBSTEPS ...\n")
    ffi.set_source("wmrtrack._plant",
                   '#include "wmr_plant.h"\n'
                   f'static const char build_hash[] = "{source_hash()}";\n'
                   "const char *wmr_plant_build_hash(void) { return build_hash; }\n",
                   sources=[path(p) for p in SOURCES], include_dirs=[path(SRC)],
                   extra_compile_args=FLAGS, libraries=["m"])
    return ffi


ffibuilder = make_builder(relative_to=ROOT)

if __name__ == "__main__":
    out = make_builder().compile(tmpdir=str(ROOT / "build" / "cffi-plant"))
    target = ROOT / "host" / "wmrtrack" / Path(out).name
    os.replace(out, target)
    print(f"built {target.relative_to(ROOT)}")
