"""cffi build of the C core (API mode, out of line) as the extension ``wmrtrack._wmr``.

Sources are found relative to this file, never the working directory. The extension
embeds a hash of every file it is built from; ``wmrtrack.sil`` compares it with the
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
CORE_MK = CORE / "core.mk"
HOST_BOARD_MK = ROOT / "firmware" / "boards" / "host" / "board.mk"
CDEF = HERE / "wmr_cdef.h"


def _make_variable(name: str, makefile: Path = CORE_MK) -> list[str]:
    """The words of ``name := ...`` in a make file (continuation lines joined): the lists
    the Makefile reads too, so they are plain words (a make function here is refused)."""
    text = makefile.read_text().replace("\\\n", " ")
    for line in text.splitlines():
        if line.startswith(name) and ":=" in line:
            words = line.split(":=", 1)[1].split()
            if any("$" in w for w in words):
                raise ValueError(f"{makefile}: {name} must be plain words for bindings/build_wmr.py: {words}")
            return words
    raise KeyError(f"{makefile}: no {name}")


# The arithmetic flags of the core on every target, and the sources of the core (names in
# its folder, which a variant of the core replaces), of the protocol, the application and
# the host board, all from core.mk and the host board's board.mk (their single definition).
ARITHMETIC_FLAGS = _make_variable("CORE_ARITH_FLAGS")
CORE_SOURCES = tuple(Path(p).name for p in _make_variable("CORE_SOURCES"))
PORTABLE_SOURCES = tuple(ROOT / p for p in _make_variable("PROTO_SOURCES") + _make_variable("APP_SOURCES")
                         + _make_variable("HOST_BOARD_SOURCES", HOST_BOARD_MK))
INCLUDE_DIRS = tuple(ROOT / d for d in _make_variable("CORE_INCLUDES") + _make_variable("APP_INCLUDES")
                     + _make_variable("HOST_BOARD_INCLUDES", HOST_BOARD_MK))
MAKE_FILES = (CORE_MK, HOST_BOARD_MK)


def _headers(core_dir: Path) -> list[Path]:
    """Every header of the include folders, the core's from ``core_dir``."""
    dirs = [core_dir if d == CORE else d for d in INCLUDE_DIRS]
    return sorted((h for d in dirs for h in d.glob("*.h")), key=lambda h: (h.parent.name, h.name))


def source_hash(core_dir: Path = CORE, extra_flags: tuple[str, ...] = (), extra_sources: tuple[Path, ...] = ()) -> str:
    """Hash of what the extension is built from: its sources and headers, the cdef, the make
    files that list them, this script."""
    h = hashlib.sha256()
    for p in ([core_dir / n for n in CORE_SOURCES] + list(extra_sources) + list(PORTABLE_SOURCES) + _headers(core_dir)
              + [CDEF, *MAKE_FILES, Path(__file__).resolve()]):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    h.update(" ".join(ARITHMETIC_FLAGS + list(extra_flags)).encode())
    return h.hexdigest()


def make_builder(module: str = "wmrtrack._wmr", core_dir: Path = CORE,
                 extra_flags: tuple[str, ...] = (), relative_to: Path | None = None,
                 extra_sources: tuple[Path, ...] = ()) -> FFI:
    """The FFI builder of the core in ``core_dir``, with ``extra_sources`` compiled beside
    it (a velocity law under test: WMR_EXTRA_LAW); source paths relative to
    ``relative_to`` when given (setuptools refuses absolute ones)."""
    def path(p: Path) -> str:
        return os.path.relpath(p, relative_to) if relative_to is not None else str(p)

    ffi = FFI()
    ffi.cdef(CDEF.read_text())
    ffi.cdef("const char *wmr_bindings_build_hash(void);\n"
             "#define WMR_LINK_MAX_ENCODED ...\n#define WMR_LINK_TAG ...\n#define WMR_AUTH_KEY ...\n#define WMR_PROTO_MAX_PAYLOAD ...\n#define WMR_PROTO_VERSION ...\n")
    ffi.set_source(
        module,
        '#include "wmr.h"\n#include "wmr_link.h"\n#include "wmr_wire.h"\n#include "wmr_blake2s.h"\n#include "wmr_auth.h"\n'
        '#include "wmr_app.h"\n#include "board.h"\n#include "board_host.h"\n'
        f'static const char build_hash[] = "{source_hash(core_dir, extra_flags, extra_sources)}";\n'
        "const char *wmr_bindings_build_hash(void) { return build_hash; }\n",
        sources=[path(core_dir / n) for n in CORE_SOURCES] + [path(p) for p in extra_sources + PORTABLE_SOURCES],
        include_dirs=[path(core_dir if d == CORE else d) for d in INCLUDE_DIRS],
        extra_compile_args=ARITHMETIC_FLAGS + list(extra_flags),
    )
    return ffi


def ffibuilder() -> FFI:
    """setup.py's cffi_modules (cffi calls it): the builder, sources relative to the
    repository root. A function, not a module-level FFI: every start of wmrtrack imports
    this file to check its extension is fresh, and parsing the cdef cost 0.3 s of it."""
    return make_builder(relative_to=ROOT)

if __name__ == "__main__":
    # absolute source paths: cffi compiles inside its tmpdir, where relative ones break
    out = make_builder().compile(tmpdir=str(ROOT / "build" / "cffi"))
    target = ROOT / "host" / "wmrtrack" / Path(out).name
    os.replace(out, target)
    print(f"built {target.relative_to(ROOT)}")
