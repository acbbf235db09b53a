"""cffi builds of the host-only C extensions (out of line), one builder each:

- ``wmrtrack._plant``, the simulator's float64 plant (host/csrc/wmr_plant.c, with libm),
  and the closed loop on it, exact measurements or raw sensors (wmr_loop.c), which calls
  the C core's wmr_step through the address the host passes in (the core is ``wmrtrack._wmr``);
- ``wmrtrack._hil``, the virtual HIL's native CPU part (host/csrc/hil_cpu.c: the
  instruction clock, coverage marks, exception entry and return, the MMIO callbacks;
  hil_scs.c: the NVIC, SysTick's and DWT's counters; hil_usart.c: the USARTs),
  which calls libunicorn through function pointers the host passes in, so it builds
  without unicorn installed; the MMIO callbacks call the register models back through
  two cffi ``extern "Python+C"`` functions (host/wmrtrack/hil/cpu.py defines them).

Host-only code (double and libm allowed, unlike the firmware's core: bindings/build_wmr.py).
Sources are found relative to this file; each extension embeds a hash of its inputs and
its Python side (wmrtrack.native) refuses a stale build.

    python bindings/build_host.py       # builds both into host/wmrtrack/ (pip install -e . does too)
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from cffi import FFI

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "host" / "csrc"
# separate roundings (no fused multiply-add); the sources' functions hidden from the
# dynamic linker (only the module's init is exported), so that their calls to one
# another are direct, not through the PLT (the HIL's hook runs once an instruction);
# the strict warnings apply to the sources alone (tests compile them with these), not
# to cffi's generated wrapper
FLAGS = ["-O2", "-ffp-contract=off", "-fvisibility=hidden"]
STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion", "-Werror"]


class Extension:
    """One extension: its module name ("wmrtrack._plant"), header, sources, the function
    that returns the hash it was built from, cdef additions, libraries. (A plain class:
    cffi's setuptools integration runs this file without importing it, where a
    dataclass cannot find its module.)"""

    def __init__(self, module: str, header: Path, sources: tuple[Path, ...], hash_function: str,
                 extra_cdef: str = "", libraries: tuple[str, ...] = (), include_dirs: tuple[Path, ...] = (),
                 hashed: tuple[Path, ...] = ()):
        self.module, self.header, self.sources = module, header, sources
        self.hash_function, self.extra_cdef, self.libraries = hash_function, extra_cdef, libraries
        self.include_dirs, self.hashed = include_dirs, hashed      # other headers the sources include

    def source_hash(self) -> str:
        h = hashlib.sha256()
        for p in (self.header, *self.sources, *self.hashed, Path(__file__).resolve()):
            h.update(p.name.encode())
            h.update(p.read_bytes())
        return h.hexdigest()

    def cdef(self) -> str:
        """The header's declarations without comments and preprocessor lines."""
        text = re.sub(r"/\*.*?\*/", "", self.header.read_text(), flags=re.S)
        return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))

    def builder(self, relative_to: Path | None = None) -> FFI:
        def path(p: Path) -> str:
            return os.path.relpath(p, relative_to) if relative_to is not None else str(p)

        ffi = FFI()
        ffi.cdef(self.cdef() + f"\nconst char *{self.hash_function}(void);\n{self.extra_cdef}\n")
        ffi.set_source(self.module,
                       f'#include "{self.header.name}"\n'
                       f'static const char build_hash[] = "{self.source_hash()}";\n'
                       f"const char *{self.hash_function}(void) {{ return build_hash; }}\n",
                       sources=[path(p) for p in self.sources],
                       include_dirs=[path(self.header.parent)] + [path(d) for d in self.include_dirs],
                       extra_compile_args=FLAGS, libraries=list(self.libraries))
        return ffi


CORE = ROOT / "firmware" / "core"
# the plant, and the closed loop on it with the C core's step
# (wmr_loop.c: the core's structs from its headers, which the build hash covers too)
PLANT = Extension("wmrtrack._plant", SRC / "wmr_plant.h", (SRC / "wmr_plant.c", SRC / "wmr_loop.c"),
                  "wmr_plant_build_hash",
                  "#define WMR_SIM_MAX_SUBSTEPS ...\n#define WMR_SIM_MAX_DISTURBANCES ...", ("m",),
                  include_dirs=(CORE,), hashed=(CORE / "wmr.h", CORE / "wmr_params.h"))
HIL = Extension("wmrtrack._hil", SRC / "hil_cpu.h", (SRC / "hil_cpu.c", SRC / "hil_scs.c", SRC / "hil_usart.c", SRC / "hil_i2c.c",
                                                   SRC / "hil_dma.c"),
                "hil_cpu_build_hash",
                'extern "Python+C" {\n'
                "    uint64_t hil_host_mmio_read(uint32_t machine, uint32_t address, uint32_t size);\n"
                "    void hil_host_mmio_write(uint32_t machine, uint32_t address, uint32_t size, uint64_t value);\n"
                "}", ("m",))
EXTENSIONS = {"plant": PLANT, "hil": HIL}

# setup.py's cffi_modules: "bindings/build_host.py:plant_ffibuilder" and ":hil_ffibuilder",
# functions cffi calls (as build_wmr.ffibuilder: importing this file stays cheap)
def plant_ffibuilder() -> FFI:
    return PLANT.builder(relative_to=ROOT)


def hil_ffibuilder() -> FFI:
    return HIL.builder(relative_to=ROOT)

if __name__ == "__main__":
    for name, ext in EXTENSIONS.items():
        out = ext.builder().compile(tmpdir=str(ROOT / "build" / f"cffi-{name}"))
        target = ROOT / "host" / "wmrtrack" / Path(out).name
        os.replace(out, target)
        print(f"built {target.relative_to(ROOT)}")
