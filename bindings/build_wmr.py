"""cffi build of the C core (API mode, out of line) as the extension ``wmrtrack._wmr``.

Sources are found relative to this file, never the working directory. The extension
embeds a hash of every file it is built from; ``wmrtrack.core`` compares it with the
sources at import and refuses a stale build. ``make_builder`` also builds variants of
the core from another source folder or with other flags (the lockstep self-test).

    python bindings/build_wmr.py        # builds into host/wmrtrack/ (pip install -e . does too)
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from cffi import FFI

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CORE = ROOT / "firmware" / "core"
CDEF = HERE / "wmr_cdef.h"
CORE_SOURCES = ("wmr.c", "wmr_math.c", "wmr_frontend.c")
CORE_HEADERS = ("wmr.h", "wmr_math.h", "wmr_constants.h", "wmr_frontend.h")
PROTO = ROOT / "firmware" / "proto"
PROTO_FILES = ("wmr_link.c", "wmr_msgs.c", "wmr_blake2s.c", "wmr_auth.c", "wmr_link.h", "wmr_msgs.h", "wmr_blake2s.h",
               "wmr_auth.h")
# the portable application on the host board: the firmware's logic, testable on the PC
APP_FILES = (ROOT / "firmware" / "app" / "wmr_app.c", ROOT / "firmware" / "app" / "uwb_dwm.c",
             ROOT / "firmware" / "boards" / "host" / "board_host.c", ROOT / "firmware" / "app" / "wmr_app.h",
             ROOT / "firmware" / "app" / "uwb_dwm.h", ROOT / "firmware" / "app" / "wmr_version.h",
             ROOT / "firmware" / "boards" / "board.h",
             ROOT / "firmware" / "boards" / "host" / "board_host.h")



def _make_variable(name: str, makefile: Path = CORE / "core.mk") -> list[str]:
    """The words of ``name := ...`` in firmware/core/core.mk (continuation lines joined)."""
    text = makefile.read_text().replace("\\\n", " ")
    for line in text.splitlines():
        if line.startswith(name) and ":=" in line:
            return line.split(":=", 1)[1].split()
    raise KeyError(f"{makefile}: no {name}")


# The arithmetic flags of the core on every target (single definition in core.mk).
ARITHMETIC_FLAGS = _make_variable("CORE_ARITH_FLAGS")


def source_hash(core_dir: Path = CORE, extra_flags: tuple[str, ...] = ()) -> str:
    """Hash of what the extension is built from: the core sources, the cdef, this script."""
    h = hashlib.sha256()
    for p in ([core_dir / n for n in CORE_SOURCES + CORE_HEADERS] + [PROTO / n for n in PROTO_FILES]
              + list(APP_FILES) + [CDEF, CORE / "core.mk", Path(__file__).resolve()]):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    h.update(" ".join(ARITHMETIC_FLAGS + list(extra_flags)).encode())
    return h.hexdigest()


def make_builder(module: str = "wmrtrack._wmr", core_dir: Path = CORE,
                 extra_flags: tuple[str, ...] = (), relative_to: Path | None = None) -> FFI:
    """The FFI builder of the core in ``core_dir``; source paths relative to
    ``relative_to`` when given (setuptools refuses absolute ones)."""
    def path(p: Path) -> str:
        return os.path.relpath(p, relative_to) if relative_to is not None else str(p)

    ffi = FFI()
    ffi.cdef(CDEF.read_text())
    ffi.cdef("const char *wmr_bindings_build_hash(void);\n"
             "#define WMR_LINK_MAX_ENCODED ...\n#define WMR_LINK_TAG ...\n#define WMR_AUTH_KEY ...\n#define WMR_PROTO_MAX_PAYLOAD ...\n#define WMR_PROTO_VERSION ...\n")
    ffi.set_source(
        module,
        '#include "wmr.h"\n#include "wmr_link.h"\n#include "wmr_blake2s.h"\n#include "wmr_auth.h"\n#include "wmr_app.h"\n#include "board.h"\n#include "board_host.h"\n'
        f'static const char build_hash[] = "{source_hash(core_dir, extra_flags)}";\n'
        "const char *wmr_bindings_build_hash(void) { return build_hash; }\n",
        sources=([path(core_dir / n) for n in CORE_SOURCES] + [path(PROTO / n) for n in PROTO_FILES if n.endswith(".c")]
                 + [path(p) for p in APP_FILES if p.suffix == ".c"]),
        include_dirs=[path(core_dir), path(PROTO)] + [path(ROOT / "firmware" / d) for d in ("app", "boards", "boards/host")],
        extra_compile_args=ARITHMETIC_FLAGS + list(extra_flags),
    )
    return ffi


# setuptools (setup.py's cffi_modules) builds from the repository root
ffibuilder = make_builder(relative_to=ROOT)

if __name__ == "__main__":
    # absolute source paths: cffi compiles inside its tmpdir, where relative ones break
    out = make_builder().compile(tmpdir=str(ROOT / "build" / "cffi"))
    target = ROOT / "host" / "wmrtrack" / Path(out).name
    os.replace(out, target)
    print(f"built {target.relative_to(ROOT)}")
