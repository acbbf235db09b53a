"""What the builders of the host-only C extensions share (build_plant.py: the simulator's
float64 plant; build_hil.py: the virtual HIL's native CPU part): a cdef read from the
header, a hash of every input embedded in the extension (its Python side refuses a
stale build), and the out-of-line cffi builder. Host-only code: double and libm are
allowed there, unlike the firmware's core (bindings/build_wmr.py)."""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from cffi import FFI

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "host" / "csrc"
# separate roundings (no fused multiply-add); the strict warnings apply to the sources
# alone (the tests compile them with these), not to cffi's generated wrapper
FLAGS = ["-O2", "-ffp-contract=off"]
STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion", "-Werror"]


def source_hash(*inputs: Path) -> str:
    h = hashlib.sha256()
    for p in inputs:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def header_cdef(header: Path) -> str:
    """The header's declarations without comments and preprocessor lines."""
    text = re.sub(r"/\*.*?\*/", "", header.read_text(), flags=re.S)
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))


def make_builder(module: str, header: Path, sources: tuple[Path, ...], build_hash: str, hash_function: str,
                 extra_cdef: str = "", libraries: tuple[str, ...] = (), relative_to: Path | None = None) -> FFI:
    """An out-of-line builder of ``module`` (e.g. "wmrtrack._plant") from ``sources``,
    declaring ``header`` and ``const char *hash_function(void)`` (returns ``build_hash``)."""
    def path(p: Path) -> str:
        return os.path.relpath(p, relative_to) if relative_to is not None else str(p)

    ffi = FFI()
    ffi.cdef(header_cdef(header) + f"\nconst char *{hash_function}(void);\n{extra_cdef}\n")
    ffi.set_source(module,
                   f'#include "{header.name}"\n'
                   f'static const char build_hash[] = "{build_hash}";\n'
                   f"const char *{hash_function}(void) {{ return build_hash; }}\n",
                   sources=[path(p) for p in sources], include_dirs=[path(header.parent)],
                   extra_compile_args=FLAGS, libraries=list(libraries))
    return ffi


def build_in_place(ffi: FFI, name: str) -> Path:
    """Compile into build/cffi-NAME and move the extension into host/wmrtrack/."""
    out = ffi.compile(tmpdir=str(ROOT / "build" / f"cffi-{name}"))
    target = ROOT / "host" / "wmrtrack" / Path(out).name
    os.replace(out, target)
    return target
